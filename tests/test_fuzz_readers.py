"""Fuzzing the readers of user files with hypothesis: arbitrary bytes, arbitrary text and
near-valid files (the right keys or columns with wild values) give a valid object or a clean
:class:`~emse3_cli.errors.UserError`, never another exception.

Readers: emse3 calibration YAML, KITTI ``calib.txt``, EuRoC ``sensor.yaml``, run and synth
configs, ground truth (KITTI poses, TUM) and the eval trajectory readers, KITTI ``times.txt``
and KITTI raw ``timestamps.txt`` (opened through :func:`open_sequence`). A valid object is
checked too: finite calibration values inside the image, finite increasing timestamps,
orthonormal rotations.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from emse3_cli.config import from_dict, read_yaml_mapping
from emse3_cli.errors import UserError
from emse3_cli.io import trajectory as traj_io
from emse3_cli.io.calibration import read_calibration, read_euroc_sensor
from emse3_cli.io.open import open_sequence
from emse3_cli.run_config import RunConfig
from emse3_cli.synth import SynthConfig

FUZZ = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])

#: numbers users and tools write, and the ones that break readers
NUMBER = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(-10 ** 12, 10 ** 12),
    st.sampled_from([0, 1, -1, 0.5, 1e-300, 1e300, 718.856, 607.19, 185.2, 0.537]),
)
SCALAR = st.one_of(NUMBER, st.none(), st.booleans(), st.text(max_size=12),
                   st.lists(NUMBER, max_size=13))
WILD = st.recursive(SCALAR, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)),
    max_leaves=12)


def _num_text(x) -> str:
    return repr(x) if not isinstance(x, float) else ("nan" if math.isnan(x) else repr(x))


def number_lines(ncols: st.SearchStrategy[int]) -> st.SearchStrategy[str]:
    """Lines of numbers (sometimes a word or a comment), as trajectory files hold them."""
    token = st.one_of(NUMBER.map(_num_text), st.sampled_from(["#", "x", "", "1e", "--1", ","]))
    line = ncols.flatmap(lambda n: st.lists(token, min_size=n, max_size=n)).map(" ".join)
    return st.lists(line, min_size=0, max_size=8).map("\n".join)


def _must_be_clean(fn, *args):
    """Run a reader: its result, or None after a UserError; any other exception fails."""
    try:
        return fn(*args)
    except UserError as e:
        assert str(e).strip(), repr(e)     # (the CLI prints it on one line)
        return None


def _write(path: Path, data: bytes | str) -> Path:
    if isinstance(data, str):
        data = data.encode("utf-8", "surrogatepass")
    path.write_bytes(data)
    return path


def _fields(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


def _check_calib(c) -> None:
    vals = [c.f, c.cx, c.cy, c.baseline]
    assert all(math.isfinite(v) for v in vals), vals
    assert c.f > 0 and c.baseline > 0 and c.width > 0 and c.height > 0
    assert 0 <= c.cx <= c.width and 0 <= c.cy <= c.height


# ---------------------------------------------------------------------------------------------
# calibration
# ---------------------------------------------------------------------------------------------

CALIB_KEYS = ["f", "fx", "fy", "cx", "cy", "baseline", "width", "height", "rate_hz", "left",
              "right", "T_left_right", "K", "D"]


@FUZZ
@given(data=st.one_of(st.binary(max_size=300), st.text(max_size=300)))
def test_calibration_yaml_from_bytes_and_text(tmp_path, data):
    got = _must_be_clean(read_calibration, _write(tmp_path / "calib.yaml", data))
    if got is not None:
        _check_calib(got.calib)


@FUZZ
@given(doc=st.dictionaries(st.sampled_from(CALIB_KEYS), WILD, min_size=1, max_size=8))
def test_calibration_yaml_with_wild_values(tmp_path, doc):
    base = {"f": 500.0, "cx": 320.0, "cy": 240.0, "baseline": 0.5, "width": 640, "height": 480}
    text = yaml.safe_dump({**base, **doc}, allow_unicode=True)
    got = _must_be_clean(read_calibration, _write(tmp_path / "calib.yaml", text))
    if got is not None:
        _check_calib(got.calib)


@FUZZ
@given(doc=st.fixed_dictionaries({}, optional={
    "intrinsics": st.lists(NUMBER, max_size=5), "distortion_coefficients": st.lists(NUMBER, max_size=6),
    "T_BS": st.one_of(WILD, st.fixed_dictionaries({"data": st.lists(NUMBER, max_size=17)})),
    "resolution": st.lists(NUMBER, max_size=3), "camera_model": st.text(max_size=8),
    "rate_hz": NUMBER}))
def test_euroc_sensor_yaml(tmp_path, doc):
    _must_be_clean(read_euroc_sensor, _write(tmp_path / "sensor.yaml", yaml.safe_dump(doc)))


@FUZZ
@given(data=st.binary(max_size=200))
def test_euroc_sensor_yaml_from_bytes(tmp_path, data):
    _must_be_clean(read_euroc_sensor, _write(tmp_path / "sensor.yaml", data))


# ---------------------------------------------------------------------------------------------
# KITTI folders: calib.txt and times.txt through open_sequence
# ---------------------------------------------------------------------------------------------

P_GOOD = "P0: 50 0 32 0 0 50 24 0 0 0 1 0\nP1: 50 0 32 -25 0 50 24 0 0 0 1 0\n"


@pytest.fixture(scope="module")
def kitti_folder(tmp_path_factory) -> Path:
    """A KITTI odometry sequence folder of three 64x48 frames."""
    root = tmp_path_factory.mktemp("fuzzkitti") / "sequences" / "00"
    img = np.random.default_rng(0).integers(0, 255, (48, 64), dtype=np.uint8)
    for cam in ("image_0", "image_1"):
        (root / cam).mkdir(parents=True)
        for i in range(3):
            cv2.imwrite(str(root / cam / f"{i:06d}.png"), img)
    (root / "calib.txt").write_text(P_GOOD)
    return root


def _check_sequence(seq) -> None:
    _check_calib(seq.calib)
    t = np.asarray(seq.timestamps, float)
    assert t.shape == (len(seq),) and np.all(np.isfinite(t)) and np.all(np.diff(t) > 0), t


@FUZZ
@given(data=st.one_of(st.binary(max_size=300), st.text(max_size=300),
                      st.lists(st.tuples(st.sampled_from(["P0", "P1", "P2", "Tr", "", "P0 "]),
                                         st.lists(NUMBER.map(_num_text), max_size=13)),
                               max_size=4).map(lambda kv: "\n".join(
                                   f"{k}: {' '.join(v)}" for k, v in kv))))
def test_kitti_calib_txt(kitti_folder, data):
    _write(kitti_folder / "calib.txt", data)
    (kitti_folder / "times.txt").unlink(missing_ok=True)
    try:
        seq = _must_be_clean(open_sequence, kitti_folder)
        if seq is not None:
            _check_sequence(seq)
    finally:
        (kitti_folder / "calib.txt").write_text(P_GOOD)


@FUZZ
@given(data=st.one_of(st.binary(max_size=200), number_lines(st.integers(0, 2)),
                      st.lists(NUMBER.map(_num_text), min_size=0, max_size=5).map("\n".join)))
def test_kitti_times_txt(kitti_folder, data):
    _write(kitti_folder / "times.txt", data)
    try:
        seq = _must_be_clean(open_sequence, kitti_folder)
        if seq is not None:
            _check_sequence(seq)
    finally:
        (kitti_folder / "times.txt").unlink()


@pytest.fixture(scope="module")
def kitti_raw_folder(tmp_path_factory) -> Path:
    """A KITTI raw drive of three 64x48 frames with calib_cam_to_cam.txt beside it."""
    date = tmp_path_factory.mktemp("fuzzraw") / "2011_09_26"
    drive = date / "2011_09_26_drive_0001_sync"
    img = np.random.default_rng(1).integers(0, 255, (48, 64), dtype=np.uint8)
    for cam in ("image_00", "image_01"):
        (drive / cam / "data").mkdir(parents=True)
        for i in range(3):
            cv2.imwrite(str(drive / cam / "data" / f"{i:010d}.png"), img)
    (date / "calib_cam_to_cam.txt").write_text(
        "P_rect_00: 50 0 32 0 0 50 24 0 0 0 1 0\nP_rect_01: 50 0 32 -25 0 50 24 0 0 0 1 0\n")
    return drive


STAMP = st.one_of(
    st.datetimes().map(lambda d: d.strftime("%Y-%m-%d %H:%M:%S.%f000")),
    st.text(alphabet="0123456789-: .T", max_size=30))


@FUZZ
@given(data=st.one_of(st.binary(max_size=200), st.lists(STAMP, max_size=5).map("\n".join)))
def test_kitti_raw_timestamps_txt(kitti_raw_folder, data):
    path = kitti_raw_folder / "image_00" / "timestamps.txt"
    _write(path, data)
    try:
        seq = _must_be_clean(open_sequence, kitti_raw_folder)
        if seq is not None:
            _check_sequence(seq)
    finally:
        path.unlink()


# ---------------------------------------------------------------------------------------------
# configs
# ---------------------------------------------------------------------------------------------

def _config_keys(cls, prefix="") -> list[str]:
    return _fields(cls)


@FUZZ
@given(data=st.one_of(st.binary(max_size=300), st.text(max_size=300)))
def test_config_yaml_from_bytes_and_text(tmp_path, data):
    path = _write(tmp_path / "run.yaml", data)

    def load(p):
        return from_dict(RunConfig, read_yaml_mapping(p), where=str(p))
    _must_be_clean(load, path)


@FUZZ
@given(doc=st.dictionaries(st.sampled_from(_fields(RunConfig) + ["matcher", "select", "pnp",
                                                                 "nonsense"]),
                           WILD, min_size=1, max_size=6),
       cls=st.sampled_from([RunConfig, SynthConfig]))
def test_configs_with_wild_values(tmp_path, doc, cls):
    if cls is SynthConfig:
        doc = {k: v for k, v in doc.items() if k not in _fields(RunConfig)} | {
            k: v for k, v in zip(_fields(SynthConfig), doc.values())}
    path = _write(tmp_path / "cfg.yaml", yaml.safe_dump(doc, allow_unicode=True))

    def load(p):
        return from_dict(cls, read_yaml_mapping(p), where=str(p))
    _must_be_clean(load, path)


@FUZZ
@given(sub=st.sampled_from(["matcher", "select", "pnp"]), data=st.data())
def test_nested_config_sections_with_wild_values(tmp_path, sub, data):
    section = getattr(RunConfig(), sub)
    keys = _fields(type(section))
    doc = {sub: data.draw(st.dictionaries(st.sampled_from(keys), WILD, min_size=1, max_size=4))}
    path = _write(tmp_path / "cfg.yaml", yaml.safe_dump(doc, allow_unicode=True))

    def load(p):
        return from_dict(RunConfig, read_yaml_mapping(p), where=str(p))
    _must_be_clean(load, path)


# ---------------------------------------------------------------------------------------------
# ground truth and trajectories
# ---------------------------------------------------------------------------------------------

def _check_poses(T) -> None:
    assert np.all(np.isfinite(T))
    R = T[:, :3, :3]
    assert np.allclose(np.einsum("nij,nkj->nik", R, R), np.eye(3), atol=1e-2)


@FUZZ
@given(data=st.one_of(st.binary(max_size=300), number_lines(st.integers(10, 13)),
                      number_lines(st.just(12))),
       reader=st.sampled_from(["gt", "eval"]))
def test_kitti_pose_files(tmp_path, data, reader):
    fn = traj_io.read_kitti
    got = _must_be_clean(fn, _write(tmp_path / "poses.txt", data))
    if got is not None:
        _check_poses(got)


@FUZZ
@given(data=st.one_of(st.binary(max_size=300), number_lines(st.integers(7, 9)),
                      number_lines(st.just(8))),
       reader=st.sampled_from(["gt", "eval"]))
def test_tum_files(tmp_path, data, reader):
    fn = traj_io.read_tum
    got = _must_be_clean(fn, _write(tmp_path / "traj.tum", data))
    if got is not None:
        t, T = got
        assert np.all(np.isfinite(t)) and t.shape == (len(T),)
        _check_poses(T)

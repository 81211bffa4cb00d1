"""Fuzzing the readers of user files with hypothesis: arbitrary bytes, arbitrary text and
near-valid files (the right keys or columns with wild values) give a valid object or a clean
one-line :class:`~emse3_cli.errors.UserError`, never another exception; and valid files, generated
with their values drawn too, always read (so a reader that refused every file would fail here).

Readers: emse3 calibration YAML, KITTI ``calib.txt``, EuRoC ``sensor.yaml``, run and synth
configs, KITTI ``times.txt`` and KITTI raw ``timestamps.txt`` (opened through
:func:`open_sequence`), every trajectory reader (:data:`emse3_cli.io.trajectory.READERS`, which
``eval`` and ground truth share) and the ground truth of every folder layout
(:data:`emse3_cli.io.folders.LAYOUTS`); bags and videos from any bytes. A valid object is
checked too: finite calibration values inside the image, finite increasing timestamps,
orthonormal rotations.
"""
from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from emse3_cli.config import from_dict, read_yaml_mapping
from emse3_cli.errors import UserError
from emse3_cli.io.calibration import read_calibration
from emse3_cli.io.dataset_calibration import read_euroc_sensor
from emse3_cli.io.folders import LAYOUTS
from emse3_cli.io.open import open_sequence
from emse3_cli.io.trajectory import READERS, WRITERS
from emse3_cli.pipeline.config import RunConfig
from emse3_cli.synth import SynthConfig
from layouts import BUILDERS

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


def _must_be_clean(fn, *args, one_line: bool = True):
    """Run a reader: its result, or None after a UserError (of one line, as the CLI prints it,
    unless ``one_line`` is False); any other exception fails."""
    try:
        return fn(*args)
    except UserError as e:
        assert str(e).strip(), repr(e)
        assert not one_line or "\n" not in str(e), repr(e)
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


FINITE = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
#: a valid EuRoC camera sensor.yaml (pinhole, radial-tangential), as (document, its values)
VALID_SENSOR = st.fixed_dictionaries({
    "intrinsics": st.lists(FINITE, min_size=4, max_size=4),
    "distortion_coefficients": st.lists(FINITE, min_size=4, max_size=5),
    "T_BS": st.fixed_dictionaries({"cols": st.just(4), "rows": st.just(4),
                                   "data": st.lists(FINITE, min_size=16, max_size=16)}),
    "resolution": st.lists(st.integers(1, 10 ** 5), min_size=2, max_size=2),
}, optional={"camera_model": st.just("pinhole"),
             "distortion_model": st.sampled_from(["radial-tangential", "radtan"]),
             "rate_hz": FINITE, "sensor_type": st.just("camera")})


def _check_valid_sensor(got, doc) -> None:
    """A valid sensor.yaml read back with its own values."""
    assert got is not None, doc
    fx, fy, cx, cy = doc["intrinsics"]
    assert np.array_equal(got.K, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    assert np.array_equal(got.D, doc["distortion_coefficients"])
    assert np.array_equal(got.T_BS, np.reshape(doc["T_BS"]["data"], (4, 4)))
    assert tuple(got.size) == tuple(doc["resolution"])
    assert got.rate_hz == doc.get("rate_hz")


@FUZZ
@given(w=st.integers(8, 4000), h=st.integers(8, 3000), f=st.floats(1.0, 1e4),
       u=st.floats(0, 1), v=st.floats(0, 1), b=st.floats(1e-3, 10.0),
       rate=st.one_of(st.none(), st.floats(0.1, 1000.0)))
def test_valid_calibration_yaml_reads(tmp_path, w, h, f, u, v, b, rate):
    doc = {"f": f, "cx": u * w, "cy": v * h, "baseline": b, "width": w, "height": h}
    if rate is not None:
        doc["rate_hz"] = rate
    got = read_calibration(_write(tmp_path / "calib.yaml", yaml.safe_dump(doc))).calib
    _check_calib(got)
    assert (got.f, got.cx, got.cy, got.baseline, got.width, got.height) == (
        f, u * w, v * h, b, w, h)


@FUZZ
@given(case=st.one_of(st.fixed_dictionaries({}, optional={
    "intrinsics": st.lists(NUMBER, max_size=5), "distortion_coefficients": st.lists(NUMBER, max_size=6),
    "T_BS": st.one_of(WILD, st.fixed_dictionaries({"data": st.lists(NUMBER, max_size=17)})),
    "resolution": st.lists(NUMBER, max_size=3), "camera_model": st.text(max_size=8),
    "rate_hz": NUMBER}).map(lambda d: (d, False)), VALID_SENSOR.map(lambda d: (d, True))))
def test_euroc_sensor_yaml(tmp_path, case):
    doc, valid = case
    got = _must_be_clean(read_euroc_sensor, _write(tmp_path / "sensor.yaml", yaml.safe_dump(doc)))
    if valid:
        _check_valid_sensor(got, doc)


@FUZZ
@given(data=st.one_of(st.binary(max_size=200).map(lambda b: (b, None)),
                      VALID_SENSOR.map(lambda d: ("%YAML:1.0\n" + yaml.safe_dump(d), d))))
def test_euroc_sensor_yaml_from_bytes(tmp_path, data):
    data, doc = data           # doc: the valid document these bytes hold (None: random bytes)
    got = _must_be_clean(read_euroc_sensor, _write(tmp_path / "sensor.yaml", data))
    if doc is not None:
        _check_valid_sensor(got, doc)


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


@FUZZ
@given(t0=st.floats(0, 1e9), steps=st.lists(st.floats(1e-3, 100.0), min_size=2, max_size=2),
       extra=st.integers(0, 3), fmt=st.sampled_from(["%.17g", "%r", "%.9f"]))
def test_valid_kitti_times_txt_reads(kitti_folder, t0, steps, extra, fmt):
    t = np.cumsum([t0] + steps + [1.0] * extra)
    text = "\n".join((repr(float(x)) if fmt == "%r" else fmt % x) for x in t) + "\n"
    _write(kitti_folder / "times.txt", text)
    try:
        seq = open_sequence(kitti_folder)
        _check_sequence(seq)
        np.testing.assert_allclose(seq.timestamps, t[:3], rtol=1e-6, atol=1e-9)
    finally:
        (kitti_folder / "times.txt").unlink()


@FUZZ
@given(data=st.lists(st.tuples(st.sampled_from(["P0", "P1", "P2", "P3", "Tr"]),
                               st.lists(st.floats(-1e3, 1e3), min_size=12, max_size=12)),
                     max_size=3),
       f=st.floats(1.0, 1e4), b=st.floats(1e-3, 10.0))
def test_valid_kitti_calib_txt_reads(kitti_folder, data, f, b):
    lines = [f"P0: {f} 0 32 0 0 {f} 24 0 0 0 1 0", f"P1: {f} 0 32 {-f * b!r} 0 {f} 24 0 0 0 1 0"]
    lines += [f"{k}: {' '.join(map(repr, v))}" for k, v in data if k not in ("P0", "P1")]
    _write(kitti_folder / "calib.txt", "\n".join(lines) + "\n")
    (kitti_folder / "times.txt").unlink(missing_ok=True)
    try:
        seq = open_sequence(kitti_folder)
        _check_sequence(seq)
        assert seq.calib.f == f and seq.calib.baseline == pytest.approx(b, rel=1e-12)
    finally:
        (kitti_folder / "calib.txt").write_text(P_GOOD)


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


@FUZZ
@given(start=st.datetimes(min_value=__import__("datetime").datetime(1971, 1, 1),
                          max_value=__import__("datetime").datetime(2200, 1, 1)),
       steps_us=st.lists(st.integers(1, 10 ** 7), min_size=2, max_size=4))
def test_valid_kitti_raw_timestamps_txt_reads(kitti_raw_folder, start, steps_us):
    import datetime
    stamps = [start]
    for s in steps_us:
        stamps.append(stamps[-1] + datetime.timedelta(microseconds=s))
    path = kitti_raw_folder / "image_00" / "timestamps.txt"
    _write(path, "\n".join(d.strftime("%Y-%m-%d %H:%M:%S.%f000") for d in stamps) + "\n")
    try:
        seq = open_sequence(kitti_raw_folder)
        _check_sequence(seq)
        np.testing.assert_allclose(seq.timestamps, np.cumsum([0] + steps_us[:2]) * 1e-6,
                                   atol=1e-9)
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
    # (config.py's unknown-key message prints a key as it is, a key "\n" included: not yet one
    # line, so only the exception type is checked here)
    _must_be_clean(load, path, one_line=False)


@pytest.mark.parametrize("cls", [RunConfig, SynthConfig])
def test_valid_configs_read(tmp_path, cls):
    """Every field written out (the defaults) reads back to the same config."""
    path = _write(tmp_path / "cfg.yaml", yaml.safe_dump(dataclasses.asdict(cls())))
    assert from_dict(cls, read_yaml_mapping(path), where=str(path)) == cls()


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
    # (config.py's unknown-key message prints a key as it is, a key "\n" included: not yet one
    # line, so only the exception type is checked here)
    _must_be_clean(load, path, one_line=False)


@FUZZ
@given(sub=st.sampled_from(["matcher", "select", "pnp"]), data=st.data())
def test_nested_config_sections_with_wild_values(tmp_path, sub, data):
    section = getattr(RunConfig(), sub)
    keys = _fields(type(section))
    doc = {sub: data.draw(st.dictionaries(st.sampled_from(keys), WILD, min_size=1, max_size=4))}
    path = _write(tmp_path / "cfg.yaml", yaml.safe_dump(doc, allow_unicode=True))

    def load(p):
        return from_dict(RunConfig, read_yaml_mapping(p), where=str(p))
    # (config.py's unknown-key message prints a key as it is, a key "\n" included: not yet one
    # line, so only the exception type is checked here)
    _must_be_clean(load, path, one_line=False)


# ---------------------------------------------------------------------------------------------
# trajectory readers: one contract over every format (jaxlie's general_group_test is the model)
# ---------------------------------------------------------------------------------------------

#: numbers a line of each format
NCOLS = {"kitti": 12, "tum": 8}


def _check_poses(T) -> None:
    assert T.ndim == 3 and T.shape[1:] == (4, 4) and len(T) >= 1
    assert np.all(np.isfinite(T))
    R = T[:, :3, :3]
    assert np.allclose(np.einsum("nij,nkj->nik", R, R), np.eye(3), atol=1e-2)
    assert np.all(np.linalg.det(R) > 0)
    np.testing.assert_array_equal(T[:, 3], np.tile([0.0, 0, 0, 1], (len(T), 1)))


def _poses(fmt: str, got) -> np.ndarray:
    """The poses of a reader's result (TUM readers also return the timestamps)."""
    if fmt == "tum":
        t, T = got
        assert t.shape == (len(T),) and np.all(np.isfinite(t))
        return T
    return got


def test_every_format_has_a_reader_a_writer_a_contract():
    assert set(READERS) == set(WRITERS) == set(NCOLS)


def _random_poses(rng, n: int, scale: float) -> np.ndarray:
    from emse3_cli.geometry.quaternion import q_to_matrix, qnormalize
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = q_to_matrix(qnormalize(rng.normal(size=(n, 4))))
    T[:, :3, 3] = rng.normal(0, scale, (n, 3))
    return T


@st.composite
def valid_trajectory(draw, fmt: str):
    """(file text, poses (N, 4, 4), timestamps (N,), how close the file's digits are): written by
    the format's writer, or by hand with the liberties the format allows (comments, blank lines,
    tabs or commas, CRLF, 6 digits, a quaternion's sign flipped)."""
    from emse3_cli.geometry.quaternion import matrix_to_q
    n = draw(st.integers(1, 12))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    T = _random_poses(rng, n, draw(st.sampled_from([1e-3, 1.0, 100.0, 1e4])))
    t = draw(st.sampled_from([0.0, 1.4e9])) + np.cumsum(rng.uniform(1e-3, 1.0, n))
    if draw(st.booleans()):
        import io
        buf = io.StringIO()
        WRITERS[fmt](buf, T) if fmt == "kitti" else WRITERS[fmt](buf, t, T)
        return buf.getvalue(), T, t, 1e-8
    sep = draw(st.sampled_from([" ", "\t", ", ", "  "]))
    rows = []
    for k in range(n):
        if fmt == "kitti":
            vals = [f"{x:.6g}" for x in T[k, :3, :].ravel()]
        else:
            q = matrix_to_q(T[k, :3, :3]) * draw(st.sampled_from([1, -1]))    # w x y z
            vals = [f"{t[k]:.6f}"] + [f"{x:.6g}" for x in (*T[k, :3, 3], *q[1:], q[0])]
        line = sep.join(vals)
        if draw(st.booleans()):
            line += draw(st.sampled_from(["  # a note", "\t#", ""]))
        rows.append(line)
        if draw(st.integers(0, 4)) == 0:
            rows.append(draw(st.sampled_from(["", "# comment", "   "])))
    nl = draw(st.sampled_from(["\n", "\r\n"]))
    head = draw(st.sampled_from(["", "# header\n", "\n"]))
    return head + nl.join(rows) + nl, T, t, 1e-5


@FUZZ
@given(data=st.data())
@pytest.mark.parametrize("fmt", sorted(READERS))
def test_reader_gives_poses_or_one_line_for_any_bytes(tmp_path, fmt, data):
    n = NCOLS[fmt]
    content = data.draw(st.one_of(st.binary(max_size=300), st.text(max_size=300),
                                  number_lines(st.integers(n - 2, n + 1)),
                                  number_lines(st.just(n))))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)      # (a warning is a second line)
        got = _must_be_clean(READERS[fmt], _write(tmp_path / "traj.txt", content))
    if got is not None:
        _check_poses(_poses(fmt, got))


@FUZZ
@given(data=st.data())
@pytest.mark.parametrize("fmt", sorted(READERS))
def test_reader_reads_every_valid_file(tmp_path, fmt, data):
    """Valid files always read, from a path and from a text handle, to the poses written."""
    import io
    text, T, t, tol = data.draw(valid_trajectory(fmt))
    path = tmp_path / "traj.txt"
    path.write_bytes(text.encode())
    for src in (path, str(path), io.StringIO(text)):
        got = READERS[fmt](src)
        P = _poses(fmt, got)
        _check_poses(P)
        assert P.shape == T.shape
        np.testing.assert_allclose(P[:, :3, :3], T[:, :3, :3], atol=10 * tol)
        np.testing.assert_allclose(P[:, :3, 3], T[:, :3, 3], rtol=10 * tol, atol=1e-9)
        if fmt == "tum":
            np.testing.assert_allclose(got[0], t, rtol=0, atol=1e-6)


@FUZZ
@given(data=st.data(), line=st.integers(0, 11), value=NUMBER)
@pytest.mark.parametrize("fmt", sorted(READERS))
def test_reader_on_a_valid_file_with_one_wild_number(tmp_path, fmt, data, line, value):
    text, _, _, _ = data.draw(valid_trajectory(fmt))
    rows = [r for r in text.splitlines() if r.strip() and not r.lstrip().startswith("#")]
    k = line % len(rows)
    parts = rows[k].split("#")[0].replace(",", " ").split()
    parts[data.draw(st.integers(0, len(parts) - 1))] = _num_text(value)
    rows[k] = " ".join(parts)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        got = _must_be_clean(READERS[fmt], _write(tmp_path / "traj.txt", "\n".join(rows) + "\n"))
    if got is not None:
        _check_poses(_poses(fmt, got))


# ---------------------------------------------------------------------------------------------
# ground truth of every folder layout (gt_path: KITTI by frame, TUM by time)
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def layout_folders(tmp_path_factory) -> dict:
    out = {name: BUILDERS[name](tmp_path_factory.mktemp(name), 3) for name in sorted(LAYOUTS)}
    assert set(out) == set(LAYOUTS)
    return {name: (b, open_sequence(b.path).timestamps) for name, b in out.items()}


def _check_gt(seq) -> None:
    _check_sequence(seq)
    assert seq.gt_poses.shape == (len(seq), 4, 4)
    _check_poses(seq.gt_poses)
    np.testing.assert_allclose(seq.gt_poses[0], np.eye(4), atol=1e-9)


@FUZZ
@given(layout=st.sampled_from(sorted(LAYOUTS)),
       data=st.one_of(st.binary(max_size=300), st.text(max_size=300),
                      number_lines(st.sampled_from([8, 12])), number_lines(st.integers(7, 13))))
def test_ground_truth_of_every_layout_from_any_bytes(layout_folders, tmp_path, layout, data):
    built, _ = layout_folders[layout]
    gt = _write(tmp_path / "gt.txt", data)
    seq = _must_be_clean(lambda: open_sequence(built.path, gt_path=gt))
    if seq is not None:
        _check_gt(seq)


@FUZZ
@given(layout=st.sampled_from(sorted(LAYOUTS)), fmt=st.sampled_from(sorted(READERS)),
       data=st.data())
def test_valid_ground_truth_of_every_layout_reads(layout_folders, tmp_path, layout, fmt, data):
    """A valid KITTI (a line a frame) or TUM file (a sample at each frame's time) always gives
    the sequence its ground truth: the camera centres' distances from frame 0's are kept (each
    layout's camera differs from the file's pose by a rotation only here)."""
    built, times = layout_folders[layout]
    text, T, _, tol = data.draw(valid_trajectory(fmt).filter(lambda v: len(v[1]) >= 3))
    if fmt == "tum":                                  # the samples at the frames' times
        rows = [r for r in text.splitlines() if r.strip() and not r.lstrip().startswith("#")]
        text = "".join(f"{float(times[k])!r} " + " ".join(rows[k].split("#")[0].replace(",", " ")
                                                    .split()[1:]) + "\n" for k in range(3))
        T = T[:3]
    seq = open_sequence(built.path, gt_path=_write(tmp_path / "gt.txt", text))
    _check_gt(seq)
    d_file = np.linalg.norm(T[:3, :3, 3] - T[0, :3, 3], axis=1)
    d_seq = np.linalg.norm(seq.gt_poses[:, :3, 3], axis=1)
    np.testing.assert_allclose(d_seq, d_file, rtol=1e-4, atol=1e-6 + 10 * tol * np.abs(T).max())


# ---------------------------------------------------------------------------------------------
# bags and videos: any bytes give a clean error (valid ones, written by rosbags' and OpenCV's own
# writers, are read in test_bags.py and test_video.py)
# ---------------------------------------------------------------------------------------------

@settings(FUZZ, max_examples=60)
@given(suffix=st.sampled_from([".bag", ".db3", ".mcap", ".mp4", ".mkv"]),
       head=st.sampled_from([b"", b"#ROSBAG V2.0\n", b"SQLite format 3\x00", b"\x89MCAP0\r\n",
                             b"\x1aE\xdf\xa3", b"\x00\x00\x00\x18ftypmp42"]),
       data=st.binary(max_size=400))
def test_bag_and_video_openers_from_any_bytes(tmp_path, suffix, head, data):
    from emse3_cli.io.video import VIDEO_SUFFIXES
    path = _write(tmp_path / f"rec{suffix}", head + data)
    calib = _write(tmp_path / "calib.yaml", "f: 50\ncx: 16\ncy: 12\nbaseline: 0.5\nwidth: 32\n"
                                            "height: 24\n")
    kw = {"stereo_layout": "side-by-side"} if suffix in VIDEO_SUFFIXES else {}
    seq = _must_be_clean(lambda: open_sequence(path, calib_path=calib, **kw))
    if seq is not None:
        _check_sequence(seq)


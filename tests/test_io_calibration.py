"""emse3 calibration YAML, KITTI calib parsing and the stereo rectifier."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from emse3_cli.errors import UserError
from emse3_cli.io import load_calibration, open_sequence, stereo_rectify
from emse3_cli.io.calibration import calib_from_projections
from emse3_cli.io.dataset_calibration import kitti_calib_matrix, read_kitti_calib_file

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"

# (file, f, cx, cy, baseline from -P1[0,3]/P1[0,0] of the official calib.txt, width, height)
KITTI_GROUPS = [
    ("calib_kitti_00-02.yaml", 718.856, 607.1928, 185.2157, 386.1448 / 718.856, 1241, 376),
    ("calib_kitti_03.yaml", 721.5377, 609.5593, 172.854, 387.5744 / 721.5377, 1242, 375),
    ("calib_kitti_04-12.yaml", 707.0912, 601.8873, 183.1104, 0.53716, 1226, 370),
]


@pytest.mark.parametrize("name,f,cx,cy,b,w,h", KITTI_GROUPS)
def test_kitti_config_files(name, f, cx, cy, b, w, h):
    calib, rect = load_calibration(CONFIGS / name)
    assert rect is None
    assert (calib.f, calib.cx, calib.cy, calib.width, calib.height) == (f, cx, cy, w, h)
    assert calib.baseline == pytest.approx(b, abs=2e-5)


def test_euroc_config_matches_sensor_yaml(shared_data):
    calib, rect = load_calibration(CONFIGS / "calib_euroc.yaml")
    assert rect is not None and rect.size == (752, 480)
    assert (calib.width, calib.height) == (752, 480)
    # T_cam1_cam0 translation in the PROVENANCE: about (-0.110, 0.0004, -0.0009) m
    assert calib.baseline == pytest.approx(0.110, abs=1e-3)
    seq = open_sequence(shared_data / "euroc" / "V1_01_easy_first95")
    assert calib.f == pytest.approx(seq.calib.f, rel=1e-6)
    assert calib.baseline == pytest.approx(seq.calib.baseline, rel=1e-6)
    assert (calib.cx, calib.cy) == pytest.approx((seq.calib.cx, seq.calib.cy), abs=1e-6)


def _write(tmp_path: Path, text: str, name: str = "calib.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


RECT = "cx: 10\ncy: 8\nbaseline: 0.5\nwidth: 20\nheight: 16\n"


def test_fx_fy_form(tmp_path):
    calib, _ = load_calibration(_write(tmp_path, "fx: 100\nfy: 100\n" + RECT))
    assert calib.f == 100.0


@pytest.mark.parametrize("text,needle", [
    ("f: 100\nfoo: 1\n" + RECT, "foo"),
    ("fx: 100\nfy: 101\n" + RECT, "fy"),
    ("f: 100\nfx: 100\n" + RECT, "fx"),
    ("f: 100\ncx: 10\ncy: 8\nwidth: 20\nheight: 16\n", "baseline"),
    ("f: 100\ncx: 10\ncy: 8\nbaseline: -0.5\nwidth: 20\nheight: 16\n", "baseline"),
    ("f: 100\n" + RECT + "left: {intrinsics: [1, 1, 1, 1]}\n", "unrectified"),
    ("width: 20\nheight: 16\nleft: {intrinsics: [100, 100, 10, 8]}\n", "right"),
    ("f: [1, 2\n", "YAML"),
    ("f: abc\n" + RECT, "f"),
    ("f: 100\ncx: 10\ncy: 8\nbaseline: 0.5\nheight: 16\n", "width"),
])
def test_bad_yaml_names_file_and_key(tmp_path, text, needle):
    p = _write(tmp_path, text)
    with pytest.raises(UserError) as e:
        load_calibration(p)
    msg = str(e.value)
    assert str(p) in msg and needle in msg and "\n" not in msg


def test_missing_calibration_file(tmp_path):
    with pytest.raises(UserError, match="nothere.yaml"):
        load_calibration(tmp_path / "nothere.yaml")


def test_kitti_calib_parsing(tmp_path):
    p = _write(tmp_path, "P0: 700 0 600 0 0 700 180 0 0 0 1 0\n"
                         "P1: 700 0 600 -350 0 700 180 0 0 0 1 0\nTr: x\n", "calib.txt")
    e = read_kitti_calib_file(p)
    c = calib_from_projections(kitti_calib_matrix(e, "P0", (3, 4), str(p)),
                               kitti_calib_matrix(e, "P1", (3, 4), str(p)), 1200, 360, str(p))
    assert (c.f, c.cx, c.cy, c.baseline) == (700.0, 600.0, 180.0, 0.5)
    with pytest.raises(UserError, match="Tr is not numeric"):
        kitti_calib_matrix(e, "Tr", (3, 4), str(p))
    with pytest.raises(UserError, match="missing P2"):
        kitti_calib_matrix(e, "P2", (3, 4), str(p))


def _rig(rng):
    K0 = np.array([[450.0, 0, 330], [0, 452, 245], [0, 0, 1]])
    K1 = np.array([[455.0, 0, 320], [0, 451, 250], [0, 0, 1]])
    D0 = np.array([-0.28, 0.07, 2e-4, 1e-5])
    D1 = np.array([-0.27, 0.075, -1e-4, -3e-5])
    R = cv2.Rodrigues(np.array([0.01, -0.02, 0.005]))[0]
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [0.12, 0.002, -0.001]        # right camera at +x in the left frame
    return K0, D0, K1, D1, T


def test_rectifier_maps_agree_with_raw_projection():
    """Independent check of the maps: a point placed in the rectified pair (same row, disparity
    f b / Z) must map back to where the raw cameras (K, distortion, extrinsics) project it."""
    K0, D0, K1, D1, T_lr = _rig(np.random.default_rng(0))
    w, h = 640, 480
    calib, rect = stereo_rectify(K0, D0, K1, D1, T_lr, (w, h))
    assert calib.baseline == pytest.approx(np.linalg.norm(T_lr[:3, 3]), rel=1e-9)
    rng = np.random.default_rng(1)
    u = rng.integers(150, 490, 200)
    v = rng.integers(120, 360, 200)
    d = rng.integers(5, 40, 200)
    b, f = calib.baseline, calib.f
    X_rect = np.stack([(u - calib.cx) * b / d, (v - calib.cy) * b / d, f * b / d], 1)
    X_left = X_rect @ rect.R1                       # R1^T p_rect, row vectors
    T_rl = np.linalg.inv(T_lr)
    X_right = X_left @ T_rl[:3, :3].T + T_rl[:3, 3]
    pl = cv2.projectPoints(X_left, np.zeros(3), np.zeros(3), K0, D0)[0][:, 0]
    pr = cv2.projectPoints(X_right, np.zeros(3), np.zeros(3), K1, D1)[0][:, 0]
    m = rect.maps
    np.testing.assert_allclose(np.stack([m[0][v, u], m[1][v, u]], 1), pl, atol=0.02)
    np.testing.assert_allclose(np.stack([m[2][v, u - d], m[3][v, u - d]], 1), pr, atol=0.02)


def test_rectifier_rejects_vertical_rig_and_swapped_cameras():
    K0, D0, K1, D1, T = _rig(None)
    T_v = T.copy()
    T_v[:3, 3] = [0.0, 0.12, 0.0]
    with pytest.raises(UserError, match="side by side"):
        stereo_rectify(K0, D0, K1, D1, T_v, (640, 480), "rig.yaml")
    T_s = T.copy()
    T_s[:3, 3] = [-0.12, 0.0, 0.0]
    with pytest.raises(UserError, match="swap"):
        stereo_rectify(K0, D0, K1, D1, T_s, (640, 480), "rig.yaml")


def _yaml_files() -> list[Path]:
    root = Path(__file__).resolve().parents[1]
    return sorted((root / "configs").glob("*.yaml"))


@pytest.mark.parametrize("path", _yaml_files(), ids=lambda p: p.name)
def test_fast_yaml_loader_reads_what_pyyaml_reads(path):
    """The libyaml-backed loader returns exactly the objects of PyYAML's pure-Python safe loader
    (an independent implementation of the same spec) for every shipped config and calibration."""
    import yaml

    from emse3_cli.config import safe_load_yaml
    text = path.read_text(encoding="utf-8")
    assert safe_load_yaml(text) == yaml.load(text, Loader=yaml.SafeLoader)


@pytest.mark.parametrize("text", ["a: 1\nb: [1, 2\nc: 3\n", "a: 1\nb:\n  c: 1\n d: 2\n",
                                  "a: 1\n\tb: 2\n"])
def test_fast_yaml_loader_reports_the_line_pyyaml_reports(tmp_path, text):
    """Malformed YAML: the error names the file and the same line as the pure-Python loader."""
    import yaml

    from emse3_cli.config import read_yaml_mapping
    with pytest.raises(yaml.YAMLError) as pure:
        yaml.load(text, Loader=yaml.SafeLoader)
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(UserError) as e:
        read_yaml_mapping(p)
    assert str(p) in str(e.value) and f"(line {pure.value.problem_mark.line + 1})" in str(e.value)


@pytest.mark.parametrize("fast", [False, True])
def test_fast_yaml_dumper_writes_what_pyyaml_writes(fast):
    """config_resolved.yaml's text by the libyaml emitter equals yaml.safe_dump's, byte for byte,
    for the resolved default configuration of both modes."""
    import yaml

    from emse3_cli import __version__
    from emse3_cli.config import safe_dump_yaml, to_dict
    from emse3_cli.pipeline.config import load_run_config
    d = {"emse3_version": __version__, **to_dict(load_run_config(None, None, fast))}
    assert safe_dump_yaml(d, sort_keys=False) == yaml.safe_dump(d, sort_keys=False)


def test_exponent_floats_without_a_dot_are_numbers(tmp_path):
    """``1e-7`` is a float in YAML 1.2 but a string to PyYAML's YAML 1.1 resolver; emse3 reads
    it as the number: in a run config and in a calibration file."""
    from emse3_cli.config import load_yaml
    from emse3_cli.pipeline.config import RunConfig
    p = tmp_path / "run.yaml"
    p.write_text("select:\n  em:\n    tol: 1e-7\nmax_trans_m: 5E0\n")
    cfg = load_yaml(RunConfig, p)
    assert cfg.select.em.tol == 1e-7 and cfg.max_trans_m == 5.0
    cal = _write(tmp_path, "f: 7.070912e2\ncx: 601.8873\ncy: 183.1104\nbaseline: 5.37151e-1\n"
                 "width: 1226\nheight: 370\n")
    c, _ = load_calibration(cal)
    assert c.f == 707.0912 and c.baseline == 0.537151
    p.write_text("select:\n  em:\n    tol: 1e-7x\n")       # not a number: still refused
    with pytest.raises(UserError, match="tol"):
        load_yaml(RunConfig, p)

"""`emse3 run` / `emse3 demo` end to end on real frames, the output formats and bad input."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from emse3_cli.cli import main
from emse3_cli.io.results import FRAME_COLUMNS

N_FRAMES = 6
REPORT_KEYS = ("frames", "distance_m", "loop_closure_error_m", "loop_closure_error_pct", "fps",
               "selector", "gt")
GT_KEYS = ("end_point_error_m", "end_point_error_pct", "rpe_trans_rmse_m", "rpe_rot_rmse_deg",
           "ate_rmse_m", "kitti_t_err_pct", "kitti_r_err_deg_per_100m")


@pytest.fixture(scope="module")
def kitti_clip(shared_data, tmp_path_factory) -> Path:
    """The first N_FRAMES of KITTI 06 in the KITTI odometry layout (images symlinked)."""
    src = shared_data / "kitti_odometry"
    root = tmp_path_factory.mktemp("kitti") / "dataset"
    seq = root / "sequences" / "06"
    for cam in ("image_0", "image_1"):
        (seq / cam).mkdir(parents=True)
        for i in range(N_FRAMES):
            name = f"{i:06d}.png"
            (seq / cam / name).symlink_to(src / "sequences" / "06" / cam / name)
    shutil.copy(src / "sequences" / "06" / "calib.txt", seq / "calib.txt")
    times = (src / "sequences" / "06" / "times.txt")
    if times.is_file():
        (seq / "times.txt").write_text("".join(times.read_text().splitlines(True)[:N_FRAMES]))
    (root / "poses").mkdir()
    lines = (src / "poses" / "06.txt").read_text().splitlines(True)[:N_FRAMES]
    (root / "poses" / "06.txt").write_text("".join(lines))
    return seq


@pytest.fixture(scope="module")
def run_out(kitti_clip, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "out"
    res = CliRunner().invoke(main, ["run", str(kitti_clip), "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out, res.output


def test_run_writes_the_folder(run_out):
    out, output = run_out
    for name in ("poses.txt", "trajectory_tum.txt", "covariances.npz", "frames.csv",
                 "report.json", "config_resolved.yaml", "trajectory_top.png", "README.md"):
        assert (out / name).is_file(), name
    assert not (out / "poses_partial.txt").exists()
    assert "calibration: f 707.0912" in output and "baseline 0.537151" in output
    assert "end-point error" in output


def test_poses_one_line_per_frame_identity_first(run_out):
    out, _ = run_out
    rows = np.loadtxt(out / "poses.txt")
    assert rows.shape == (N_FRAMES, 12)
    np.testing.assert_allclose(rows[0], np.eye(4)[:3].ravel())
    assert np.all(np.isfinite(rows))


def test_evo_reads_poses_and_tum(run_out, kitti_clip):
    from evo.tools import file_interface
    out, _ = run_out
    kt = file_interface.read_kitti_poses_file(str(out / "poses.txt"))
    tum = file_interface.read_tum_trajectory_file(str(out / "trajectory_tum.txt"))
    assert kt.num_poses == tum.num_poses == N_FRAMES
    np.testing.assert_allclose(kt.positions_xyz, tum.positions_xyz, atol=1e-6)
    assert np.all(np.diff(tum.timestamps) > 0)
    assert (out / "trajectory_tum.txt").read_text().startswith("#")
    evo_ape = Path(sys.executable).with_name("evo_ape")
    if evo_ape.exists():   # the evo CLI as a user would call it
        gt = kitti_clip.parents[1] / "poses" / "06.txt"
        r = subprocess.run([str(evo_ape), "kitti", str(gt), str(out / "poses.txt")],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        assert "rmse" in r.stdout


def test_report_and_frames_csv(run_out):
    out, _ = run_out
    rep = json.loads((out / "report.json").read_text())
    for k in REPORT_KEYS:
        assert k in rep
    for k in GT_KEYS:
        assert k in rep["gt"]
    assert rep["frames"] == N_FRAMES and rep["selector"] == "em-refine"
    assert rep["gt"]["kitti_t_err_pct"] is None          # path < 100 m
    assert rep["gt"]["end_point_error_pct"] < 3.0
    assert "NaN" not in (out / "report.json").read_text()
    lines = (out / "frames.csv").read_text().splitlines()
    assert lines[0].split(",") == list(FRAME_COLUMNS)
    assert len(lines) == N_FRAMES + 1
    assert lines[1].split(",")[2] == "first"
    assert all(ln.split(",")[2] == "ok" for ln in lines[2:])


def test_covariances_npz(run_out):
    out, _ = run_out
    z = np.load(out / "covariances.npz")
    assert z["motion_covs"].shape == z["pose_covs"].shape == (N_FRAMES, 6, 6)
    assert "rotation vector in radians" in str(z["convention"])
    assert str(z["convention"]).startswith("6x6, order (tx, ty, tz")
    assert np.all(np.isfinite(z["pose_covs"]))
    assert np.all(np.linalg.eigvalsh(z["pose_covs"][1:]) > 0)


def _generic_with_black(shared_data, tmp_path, n=5, black=2) -> Path:
    src = shared_data / "kitti_odometry" / "sequences" / "06"
    root = tmp_path / "generic"
    for side, cam in (("left", "image_0"), ("right", "image_1")):
        (root / side).mkdir(parents=True)
        for i in range(n):
            img = cv2.imread(str(src / cam / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE)
            if i == black:
                img = np.zeros_like(img)
            cv2.imwrite(str(root / side / f"{i:04d}.png"), img)
    repo = Path(__file__).resolve().parents[1]
    shutil.copy(repo / "configs" / "calib_kitti_04-12.yaml", root / "calib.yaml")
    return root


def test_black_frame_generic_layout_is_bridged(shared_data, tmp_path):
    seq = _generic_with_black(shared_data, tmp_path)
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["run", str(seq), "--out", str(out)])
    assert res.exit_code == 0, res.output
    status = [ln.split(",")[2] for ln in (out / "frames.csv").read_text().splitlines()[1:]]
    assert status[2] == "bridged" and status[0] == "first" and status[-1] == "ok"
    rep = json.loads((out / "report.json").read_text())
    assert rep["bridged_frames"] >= 1 and rep["gt"] is None
    assert np.all(np.isfinite(np.loadtxt(out / "poses.txt")))
    for key in ("motion_covs", "pose_covs"):
        assert np.all(np.isfinite(np.load(out / "covariances.npz")[key]))
    assert "nan" not in (out / "poses.txt").read_text().lower()
    assert "bridged" in res.output


@pytest.mark.parametrize("args, needle", [
    (["run", "/nonexistent/seq"], "sequence folder not found"),
    (["run", "{clip}", "--selector", "nope"], "--selector 'nope' unknown"),
    (["run", "{clip}", "--calib", "{badcalib}"], "badcalib.yaml"),
    (["run", "{clip}", "--config", "{badcfg}"], "unknown key"),
])
def test_bad_input_one_line_error(args, needle, kitti_clip, tmp_path):
    bad = tmp_path / "badcalib.yaml"
    bad.write_text("f: 700\ncx: 600\n")
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("hypothesis: 10\n")
    args = [a.format(clip=kitti_clip, badcalib=bad, badcfg=cfg) for a in args]
    res = CliRunner().invoke(main, args + ["--out", str(tmp_path / "o")])
    assert res.exit_code == 2, res.output        # an input error (an unexpected one exits 1)
    # a clean error exits through SystemExit (click's usage errors and emse3's own one-line
    # errors alike); any other exception escaping the command is a crash, whatever it printed
    assert isinstance(res.exception, SystemExit), res.exc_info
    assert "Traceback" not in res.output, res.output
    msg = [ln for ln in res.output.splitlines() if ln.startswith("emse3: error:")]
    assert len(msg) == 1 and needle in msg[0], res.output


def test_demo_kitti_missing_clip_is_a_clear_error(monkeypatch, tmp_path):
    from emse3_cli.commands import demo
    monkeypatch.setattr(demo, "REPO_ROOT", tmp_path / "repo")
    res = CliRunner().invoke(main, ["demo", "--kitti", "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "KITTI demo clip (KITTI odometry 06) is not there" in res.output


def test_help_texts():
    for cmd in ("run", "demo"):
        res = CliRunner().invoke(main, [cmd, "--help"])
        assert res.exit_code == 0 and "Usage" in res.output


@pytest.mark.parametrize("flags, selector, detector", [
    (["--fast"], "em-refine", "klt"),
    (["--selector", "pnp"], "pnp", "sift"),
])
def test_run_flags(flags, selector, detector, kitti_clip, tmp_path):
    out = tmp_path / "o"
    res = CliRunner().invoke(main, ["run", str(kitti_clip), "--out", str(out), *flags])
    assert res.exit_code == 0, res.output
    rep = json.loads((out / "report.json").read_text())
    assert rep["selector"] == selector and rep["detector"] == detector
    assert rep["bridged_frames"] == 0
    cfg = (out / "config_resolved.yaml").read_text()
    assert f"detector: {detector}" in cfg


def test_gt_option_on_generic_layout(shared_data, tmp_path):
    seq = _generic_with_black(shared_data, tmp_path, n=4, black=-1)
    gt = tmp_path / "gt.txt"
    lines = (shared_data / "kitti_odometry" / "poses" / "06.txt").read_text().splitlines(True)
    gt.write_text("".join(lines[:4]))
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["run", str(seq), "--gt", str(gt), "--out", str(out)])
    assert res.exit_code == 0, res.output
    rep = json.loads((out / "report.json").read_text())
    assert rep["gt"] is not None and rep["gt"]["end_point_error_m"] < 0.2

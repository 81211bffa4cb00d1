"""`emse3 compare` on the first frames of KITTI 06 (generic layout + --gt), its files and bad input."""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest
from click.testing import CliRunner

from emse3_cli.cli import main
from conftest import KITTI_04_12_CALIB_YAML

N_FRAMES = 5
SELECTORS = ("em-refine", "pnp")
CALIB_YAML = KITTI_04_12_CALIB_YAML


@pytest.fixture(scope="module")
def clip(shared_data, tmp_path_factory) -> tuple[Path, Path]:
    """A generic-layout copy (symlinks) of the first N_FRAMES of KITTI 06 and its ground truth."""
    src = shared_data / "kitti_odometry"
    root = tmp_path_factory.mktemp("cmp") / "kitti06_clip"
    for side, cam in (("left", "image_0"), ("right", "image_1")):
        (root / side).mkdir(parents=True)
        for i in range(N_FRAMES):
            (root / side / f"{i:06d}.png").symlink_to(src / "sequences" / "06" / cam / f"{i:06d}.png")
    (root / "calib.yaml").write_text(CALIB_YAML)
    gt = root.parent / "gt06.txt"
    gt.write_text("".join((src / "poses" / "06.txt").read_text().splitlines(True)[:N_FRAMES]))
    return root, gt


@pytest.fixture(scope="module")
def compared(clip, tmp_path_factory):
    root, gt = clip
    out = tmp_path_factory.mktemp("cmpout") / "out"
    res = CliRunner().invoke(main, ["compare", str(root), "--selectors", ",".join(SELECTORS),
                                    "--gt", str(gt), "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out, res.output


def test_compare_folder_contents(compared):
    out, output = compared
    for name in ("compare.csv", "compare.json", "compare_top.png"):
        assert (out / name).is_file(), name
    assert (out / "compare_top.png").stat().st_size > 1000
    for sel in SELECTORS:
        for name in ("poses.txt", "trajectory_tum.txt", "covariances.npz", "frames.csv",
                     "report.json", "config_resolved.yaml", "trajectory_top.png"):
            assert (out / sel / name).is_file(), f"{sel}/{name}"
    assert "emse3 compare" in output and "end pt m" in output
    assert all(sel in output for sel in SELECTORS)


def test_compare_rows_match_run_reports(compared):
    out, _ = compared
    with (out / "compare.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["selector"] for r in rows] == list(SELECTORS)
    js = json.loads((out / "compare.json").read_text())
    assert [r["selector"] for r in js["rows"]] == list(SELECTORS) and js["has_gt"]
    for r, jr in zip(rows, js["rows"]):
        rep = json.loads((out / r["selector"] / "report.json").read_text())
        assert int(r["frames"]) == rep["frames"] == N_FRAMES
        assert int(r["bridged_frames"]) == rep["bridged_frames"]
        assert int(r["fallback_frames"]) == len(rep["fallback_frames"])
        for key in ("end_point_error_m", "end_point_error_pct", "ate_rmse_m", "rpe_trans_rmse_m"):
            v = float(r[key])
            assert math.isfinite(v)
            assert v == rep["gt"][key] == jr[key]
        assert float(r["distance_m"]) == rep["distance_m"]
        assert rep["gt"]["end_point_error_m"] < 0.3
        assert r["kitti_t_err_pct"] == "" and jr["kitti_t_err_pct"] is None   # path < 100 m


@pytest.mark.parametrize("args, needle", [
    (["--selectors", "em-refine,nope"], "'nope' unknown"),
    (["--selectors", ","], "--selectors is empty"),
    (["--missing"], "sequence folder not found"),
])
def test_compare_bad_input_one_line(args, needle, clip, tmp_path):
    root, _ = clip
    seq = str(tmp_path / "nonexistent") if args == ["--missing"] else str(root)
    extra = [] if args == ["--missing"] else args
    res = CliRunner().invoke(main, ["compare", seq, *extra, "--out", str(tmp_path / "o")])
    assert res.exit_code != 0
    assert "Traceback" not in res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)
    msg = [ln for ln in res.output.splitlines() if ln.startswith("emse3: error:")]
    assert len(msg) == 1 and needle in msg[0], res.output
    assert not (tmp_path / "o" / "compare.csv").exists()


def test_compare_help():
    res = CliRunner().invoke(main, ["compare", "--help"])
    assert res.exit_code == 0 and "Usage" in res.output
    for opt in ("--selectors", "--calib", "--config", "--gt", "--out", "--fast"):
        assert opt in res.output

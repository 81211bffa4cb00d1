"""`emse3 compare` on the first frames of KITTI 06 (generic layout + --gt), on a short rendered
clip (with and without ground truth) and on synth folders: its files, that the tables equal the
per-selector reports, that a selector of the shared pass equals `emse3 run --selector`, and bad
input."""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest
from click.testing import CliRunner

from emse3_cli.cli import main
from emse3_cli.metrics.segments import LABELS
from conftest import KITTI_04_12_CALIB_YAML

N_FRAMES = 5
SELECTORS = ("em-refine", "pnp")
CALIB_YAML = KITTI_04_12_CALIB_YAML
FIGURES = ("trajectories.png", "errors_per_frame.png", "timing.png", "so3_ellipsoid.png",
           "covariance_vs_error.png")
GT_FIGURES = ("errors_per_frame.png", "covariance_vs_error.png")
TABLES = ("table_std.csv", "table_std.md", "summary.csv", "summary.md", "README.md")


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
    for name in ("compare.csv", "compare.json", "compare_top.png", *FIGURES, *TABLES):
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
    for opt in ("--selectors", "--calib", "--config", "--gt", "--out", "--fast", "--frame"):
        assert opt in res.output


# --- a short rendered clip: exact ground truth, seconds -------------------------------------------
R_FRAMES = 16
R_SELECTORS = ("em-refine", "em", "pnp")


@pytest.fixture(scope="module")
def rendered(tmp_path_factory) -> Path:
    """The first R_FRAMES frames of the demo loop, the folder `emse3 run` reads (with its GT)."""
    from dataclasses import replace
    from emse3_cli.render import preset, render_sequence
    out = tmp_path_factory.mktemp("rcmp") / "clip"
    render_sequence(replace(preset("demo"), frames=R_FRAMES), out, workers=2)
    return out


@pytest.fixture(scope="module")
def fixed_config(tmp_path_factory) -> Path:
    """A run config with the disparity offset fixed (not self-calibrated)."""
    p = tmp_path_factory.mktemp("cfg") / "fixed.yaml"
    p.write_text("estimate_disparity_offset: false\n")
    return p


@pytest.fixture(scope="module")
def r_compared(rendered, fixed_config, tmp_path_factory):
    out = tmp_path_factory.mktemp("rcmpout") / "out"
    res = CliRunner().invoke(main, ["compare", str(rendered), "--selectors", ",".join(R_SELECTORS),
                                    "--config", str(fixed_config), "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out, res.output


def _csv_rows(p: Path) -> list[dict]:
    with p.open() as fh:
        return list(csv.DictReader(fh))


def test_rendered_compare_writes_every_figure_and_table(r_compared):
    out, output = r_compared
    for name in FIGURES + TABLES + ("so3_frame.npz", "compare.csv", "compare.json"):
        assert (out / name).is_file(), name
    for name in FIGURES:
        assert (out / name).stat().st_size > 10_000, name
    man = json.loads((out / ".emse3.json").read_text())
    assert man["command"] == "compare" and set(FIGURES + TABLES) <= set(man["files"])
    assert "Table I" in output and "median ms" in output


def test_summary_and_table_std_equal_the_reports(r_compared):
    out, _ = r_compared
    rows = _csv_rows(out / "summary.csv")
    assert [r["selector"] for r in rows] == list(R_SELECTORS)
    md = (out / "summary.md").read_text()
    for r in rows:
        rep = json.loads((out / r["selector"] / "report.json").read_text())
        assert int(r["frames"]) == rep["frames"] == R_FRAMES
        assert int(r["bridged_frames"]) == rep["bridged_frames"]
        assert int(r["fallback_frames"]) == len(rep["fallback_frames"])
        for key in ("distance_m", "loop_closure_error_m", "loop_closure_error_pct"):
            assert float(r[key]) == rep[key], key
        assert float(r["median_ms_per_frame"]) == rep["median_stage_ms"]["total"]
        assert float(r["mean_ms_per_frame"]) == pytest.approx(1e3 * rep["wall_s"] / rep["frames"],
                                                              rel=1e-12)
        for key in ("end_point_error_m", "rpe_trans_rmse_m", "rpe_rot_rmse_deg", "ate_rmse_m"):
            assert float(r[key]) == rep["gt"][key], key
        assert f"{rep['gt']['end_point_error_m']:.3f}" in md
    std = _csv_rows(out / "table_std.csv")
    segs = [r for r in std if r["kind"] == "segment"]
    labels = [r for r in std if r["kind"] == "label"]
    assert segs and labels and {r["label"] for r in std} <= set(LABELS)
    assert sum(int(r["frames"]) for r in segs) == R_FRAMES - 1       # frames 1..N-1, once each
    assert int(segs[0]["first_frame"]) == 1 and int(segs[-1]["last_frame"]) == R_FRAMES - 1
    # the sigmas come from em's covariances.npz (Σ_m): the first segment's, recomputed
    import numpy as np
    with np.load(out / "em" / "covariances.npz") as z:
        C, st = z["motion_covs"], z["status"].astype(str)
    a, b = int(segs[0]["first_frame"]), int(segs[0]["last_frame"]) + 1
    use = st[a:b] == "ok"
    v = np.diagonal(C[a:b][use], axis1=1, axis2=2).mean(0)
    assert float(segs[0]["z_mm"]) == pytest.approx(1e3 * np.sqrt(v[2]), rel=1e-9)
    assert float(segs[0]["heading_deg"]) == pytest.approx(np.degrees(np.sqrt(v[4])), rel=1e-9)
    assert "em" in (out / "table_std.md").read_text().split("Segments:")[1][:80]


def test_a_selector_of_the_shared_pass_equals_run_selector(r_compared, rendered, fixed_config,
                                                           tmp_path):
    """With the disparity offset fixed, `compare`'s em folder holds the poses `run --selector em`
    writes, to the last digit."""
    out, _ = r_compared
    run = tmp_path / "run"
    res = CliRunner().invoke(main, ["run", str(rendered), "--selector", "em", "--config",
                                    str(fixed_config), "--out", str(run)])
    assert res.exit_code == 0, res.output
    assert (run / "poses.txt").read_text() == (out / "em" / "poses.txt").read_text()
    import numpy as np
    with np.load(run / "covariances.npz") as a, np.load(out / "em" / "covariances.npz") as b:
        assert np.array_equal(a["motion_covs"], b["motion_covs"])


def test_so3_frame_is_the_largest_rotation_by_default(r_compared):
    import numpy as np
    from emse3_cli.metrics.trajectory import relative_poses, rotation_angle
    from emse3_cli.io.trajectory import read_kitti
    out, _ = r_compared
    with np.load(out / "so3_frame.npz") as z:
        k, w, q = int(z["frame"]), z["weights"], z["hyp_quat_wxyz"]
        assert str(z["em_source"]) == "own" and str(z["selector"]) == "em"
    ang = rotation_angle(relative_poses(read_kitti(out / "em" / "poses.txt"))[:, :3, :3])
    assert k == 1 + int(np.argmax(ang))
    assert len(w) == len(q) > 10 and np.all((w >= 0) & (w <= 1))


@pytest.fixture(scope="module")
def no_gt(rendered, tmp_path_factory):
    """The rendered clip without its ground truth, compared with --frame 5."""
    root = tmp_path_factory.mktemp("nogt") / "clip"
    root.mkdir()
    for side in ("left", "right"):
        (root / side).symlink_to(rendered / side)
    (root / "calib.yaml").write_text((rendered / "calib.yaml").read_text())
    out = root.parent / "out"
    res = CliRunner().invoke(main, ["compare", str(root), "--selectors", "em-refine,pnp",
                                    "--frame", "5", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out, res.output


def test_without_ground_truth_the_gt_panels_are_left_out_with_a_note(no_gt):
    import numpy as np
    out, output = no_gt
    for name in GT_FIGURES:
        assert not (out / name).exists(), name
    for name in ("trajectories.png", "timing.png", "so3_ellipsoid.png", *TABLES):
        assert (out / name).is_file(), name
    assert "no ground truth" in output
    assert "no ground truth" in (out / "summary.md").read_text()
    head = (out / "summary.csv").read_text().splitlines()[0]
    assert "end_point_error_m" not in head and "loop_closure_error_m" in head
    with np.load(out / "so3_frame.npz") as z:   # em not compared: EM run on em-refine's hypotheses
        assert int(z["frame"]) == 5 and str(z["em_source"]) == "rerun"
    assert "em-refine" in (out / "table_std.md").read_text()


@pytest.fixture(scope="module")
def synth_dirs(tmp_path_factory):
    base = tmp_path_factory.mktemp("syn")
    dirs = []
    for n in ("40", "80"):
        d = base / f"h{n}"
        res = CliRunner().invoke(main, ["synth", "--out", str(d), "--trials", "2", "--ratios",
                                        "0,0.3", "--hypotheses", n, "--landmarks", "60",
                                        "--selectors", "em,ransac", "--workers", "1"])
        assert res.exit_code == 0, res.output
        dirs.append(d)
    return dirs


def test_synth_form_overlays_the_sweeps(synth_dirs, tmp_path):
    out = tmp_path / "cmp"
    res = CliRunner().invoke(main, ["compare", *map(str, synth_dirs), "--out", str(out)])
    assert res.exit_code == 0, res.output
    for stem in ("fig2_errors", "fig2_failure_nees"):
        assert (out / f"{stem}.png").stat().st_size > 10_000
        assert (out / f"{stem}.pdf").read_bytes()[:4] == b"%PDF"
    assert not (out / "fig3_timing.png").exists() and "timing.csv" in res.output
    rows = _csv_rows(out / "synth_summary.csv")
    assert len(rows) == 2 * 2 * 2                        # folders x selectors x ratios
    assert {r["source"] for r in rows} == {"hypotheses 40", "hypotheses 80"}
    src = _csv_rows(synth_dirs[0] / "summary.csv")
    mine = [r for r in rows if r["source"] == "hypotheses 40"]
    for a, b in zip(mine, src):
        assert a["selector"] == b["selector"]
        assert float(a["trans_err_mean_pct"]) == float(b["trans_err_mean_pct"])
    md = (out / "synth_summary.md").read_text()
    assert "| sweep |" in md and "hypotheses 80" in md


@pytest.mark.parametrize("extra, needle", [
    (["--frame", "0"], "--frame 0"),
    (["SYNTH"], "not an emse3 synth folder"),
])
def test_compare_bad_frame_and_mixed_sources(extra, needle, rendered, synth_dirs, tmp_path):
    args = [str(synth_dirs[0]), str(rendered)] if extra == ["SYNTH"] else [str(rendered), *extra]
    res = CliRunner().invoke(main, ["compare", *args, "--out", str(tmp_path / "o")])
    assert res.exit_code == 2, res.output
    msg = [ln for ln in res.output.splitlines() if ln.startswith("emse3: error:")]
    assert len(msg) == 1 and needle in msg[0], res.output

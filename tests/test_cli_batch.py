"""`emse3 batch` on real Dask clusters: a LocalCluster of 2 workers, and a scheduler and a
worker started here as separate processes (`dask scheduler`, `dask worker` on 127.0.0.1) that
the batch reaches by address. The batch's run folders are checked against plain `emse3 run`s
of the same sequences (poses and covariances byte for byte), the leaderboard against the
reports and an independent weighting, failures and resume against what the issue asks."""
from __future__ import annotations

import csv
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from conftest import truncated_copy
from emse3_cli.cli import main

BIN = Path(sys.executable).parent
N_FRAMES = 12


def _emse3(*args, cwd=None, timeout=300, env=None):
    return subprocess.run([str(BIN / "emse3"), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, env=env)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, demo_clip12) -> Path:
    """A folder of three rendered sequences: a (12 frames), b (its first 7), c (a broken
    calibration: negative baseline), plus a folder that is no sequence."""
    clip = demo_clip12
    root = tmp_path_factory.mktemp("batch_ds") / "ds"
    truncated_copy(clip, root / "a", N_FRAMES)
    truncated_copy(clip, root / "b", 7)
    truncated_copy(clip, root / "c", 5)
    cal = (root / "c" / "calib.yaml")
    cal.unlink()
    cal.write_text((root / "a" / "calib.yaml").read_text().replace("baseline: 0.4",
                                                                   "baseline: -0.4"))
    (root / "notes").mkdir()
    (root / "notes" / "x.txt").write_text("not a sequence\n")
    return root


@pytest.fixture(scope="module")
def plain_runs(dataset, tmp_path_factory) -> dict:
    """`emse3 run --fast` of a and b, the truth the batch is checked against."""
    out = {}
    base = tmp_path_factory.mktemp("plain")
    for name in ("a", "b"):
        o = base / name
        r = CliRunner().invoke(main, ["run", str(dataset / name), "--out", str(o), "--fast"])
        assert r.exit_code == 0, r.output
        out[name] = o
    return out


@pytest.fixture(scope="module")
def local_batch(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("batch") / "out"
    r = _emse3("batch", dataset, "--out", out, "--workers", "2", "--fast")
    return out, r


def _leaderboard(out: Path) -> dict:
    with (out / "leaderboard.csv").open() as fh:
        return {r["sequence"]: r for r in csv.DictReader(fh)}


def test_local_cluster_batch_equals_the_plain_runs(local_batch, plain_runs):
    out, r = local_batch
    assert r.returncode == 1, r.stderr          # c failed: the exit code says so
    assert "Traceback" not in r.stderr
    assert "2 workers" in r.stderr
    for name, plain in plain_runs.items():
        for f in ("poses.txt", "covariances.npz", "trajectory_tum.txt", "frames.csv"):
            a, b = (plain / f).read_bytes(), (out / name / f).read_bytes()
            if f == "frames.csv":            # the timing columns differ run to run
                a = [row[:16] for row in csv.reader(a.decode().splitlines())]
                b = [row[:16] for row in csv.reader(b.decode().splitlines())]
            assert a == b, f"{name}/{f}"
        assert (json.loads((out / name / "report.json").read_text())["config_sha256"]
                == json.loads((plain / "report.json").read_text())["config_sha256"])


def test_leaderboard_rows_are_the_reports_and_the_average_is_pooled(local_batch):
    out, _ = local_batch
    lb = _leaderboard(out)
    assert list(lb) == ["a", "b", "c", "average"]       # "notes" is no sequence: not listed
    reps = {n: json.loads((out / n / "report.json").read_text()) for n in ("a", "b")}
    for n, rep in reps.items():
        row = lb[n]
        assert row["status"] == "complete" and int(row["frames"]) == rep["frames"]
        assert float(row["end_point_m"]) == rep["gt"]["end_point_error_m"]
        assert float(row["rpe_trans_m"]) == rep["gt"]["rpe_trans_rmse_m"]
        assert float(row["ate_m"]) == rep["gt"]["ate_rmse_m"]
        assert float(row["fps"]) == rep["fps"]
    avg = lb["average"]
    fa, fb = reps["a"]["frames"], reps["b"]["frames"]
    assert int(avg["frames"]) == fa + fb
    ga, gb = reps["a"]["gt"], reps["b"]["gt"]
    # pooled over all frame pairs: sqrt((n_a rmse_a^2 + n_b rmse_b^2) / (n_a + n_b))
    want = math.sqrt(((fa - 1) * ga["rpe_trans_rmse_m"] ** 2 + (fb - 1) * gb["rpe_trans_rmse_m"] ** 2)
                     / (fa + fb - 2))
    assert float(avg["rpe_trans_m"]) == pytest.approx(want, rel=1e-12)
    want_ep = 100 * (ga["end_point_error_m"] + gb["end_point_error_m"]) / (
        ga["gt_distance_m"] + gb["gt_distance_m"])
    assert float(avg["end_point_pct"]) == pytest.approx(want_ep, rel=1e-12)
    assert "2 of 3 sequences" in avg["error"] and "1 failed" in avg["error"]
    for f in ("leaderboard.md", "errors_vs_length.png", "errors_vs_speed.png", "batch.json",
              "README.md"):
        assert (out / f).is_file(), f


def test_a_failing_sequence_is_a_row_with_its_one_line_error(local_batch):
    out, r = local_batch
    row = _leaderboard(out)["c"]
    assert row["status"] == "failed" and row["frames"] == ""
    assert "calib.yaml" in row["error"] and "baseline" in row["error"]
    assert "\n" not in row["error"]
    assert "1 of 3 sequences failed (c" in r.stderr
    assert "c" in (out / "leaderboard.md").read_text().split("## Failed")[1]
    st = json.loads((out / "batch.json").read_text())
    assert st["status"] == "complete"
    assert [s["status"] for s in st["sequences"]] == ["complete", "complete", "failed"]


def test_resume_keeps_the_finished_sequences(local_batch, dataset, tmp_path):
    out, _ = local_batch
    work = tmp_path / "out"
    shutil.copytree(out, work, symlinks=True)
    stamp = {n: (work / n / "poses.txt").stat().st_mtime_ns for n in ("a", "b")}
    # b interrupted: its report says partial, so resume runs it again; a is kept
    rep_b = json.loads((work / "b" / "report.json").read_text())
    rep_b["status"] = "partial"
    (work / "b" / "report.json").write_text(json.dumps(rep_b))
    poses_b = (work / "b" / "poses.txt").read_bytes()
    r = _emse3("batch", "--resume", work, "--workers", "2")
    assert r.returncode == 2 and "drop --workers" in r.stderr      # --resume comes alone
    r = _emse3("batch", "--resume", work)
    assert r.returncode == 1, r.stderr                             # c still fails
    lb = _leaderboard(work)
    assert [lb[n]["status"] for n in ("a", "b", "c")] == ["skipped", "complete", "failed"]
    assert (work / "a" / "poses.txt").stat().st_mtime_ns == stamp["a"]
    assert (work / "b" / "poses.txt").stat().st_mtime_ns != stamp["b"]
    assert (work / "b" / "poses.txt").read_bytes() == poses_b
    # without --resume or --overwrite an earlier batch folder is refused, one line
    r = _emse3("batch", dataset, "--out", work)
    assert r.returncode == 2 and "--overwrite" in r.stderr and len(r.stderr.splitlines()) == 1


def test_manifest_on_a_scheduler_reached_by_address(external_cluster, dataset, plain_runs,
                                                    tmp_path):
    man = tmp_path / "manifest.yaml"
    man.write_text(yaml.safe_dump({
        "emse3_batch": 1, "defaults": {"fast": True},
        "sequences": [{"path": str(dataset / "a"), "name": "first"},
                      {"path": os.path.relpath(dataset / "b", tmp_path), "name": "few_hyp",
                       "overrides": {"hypotheses": 100}}]}))
    out = tmp_path / "out"
    r = _emse3("batch", man, "--out", out, "--scheduler", external_cluster)
    assert r.returncode == 0, r.stderr
    assert external_cluster in r.stderr
    assert (out / "first" / "poses.txt").read_bytes() == (plain_runs["a"] / "poses.txt").read_bytes()
    cfg = yaml.safe_load((out / "few_hyp" / "config_resolved.yaml").read_text())
    assert cfg["hypotheses"] == 100 and cfg["matcher"]["detector"] != "sift"
    # the override is what `emse3 run --config <its config_resolved.yaml>` reproduces
    again = tmp_path / "again"
    rr = CliRunner().invoke(main, ["run", str(dataset / "b"), "--out", str(again), "--config",
                                   str(out / "few_hyp" / "config_resolved.yaml")])
    assert rr.exit_code == 0, rr.output
    assert (again / "poses.txt").read_bytes() == (out / "few_hyp" / "poses.txt").read_bytes()
    assert list(_leaderboard(out)) == ["first", "few_hyp", "average"]


def test_unreachable_scheduler_is_one_line(dataset, tmp_path):
    r = _emse3("batch", dataset, "--out", tmp_path / "o", "--scheduler", "tcp://127.0.0.1:9",
               timeout=120, env={**os.environ, "EMSE3_DASK_TIMEOUT_S": "2"})
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "tcp://127.0.0.1:9" in r.stderr.splitlines()[-1] and "dask scheduler" in r.stderr


@pytest.mark.parametrize("doc, what", [
    ({"sequences": []}, "sequences: expected a list"),
    ({"sequences": [{"name": "x"}]}, "sequences[0]: path missing"),
    ({"sequences": [{"path": "a", "colour": 1}]}, "sequences[0]: unknown key(s) colour"),
    ({"sequences": [{"path": "a"}, {"path": "a"}]}, "two sequences are named 'a'"),
    ({"sequences": [{"path": "a", "overrides": {"hypotheses": -3}}]}, "hypotheses"),
    ({"defaults": {"fast": "yes"}, "sequences": [{"path": "a"}]}, "defaults.fast"),
    ({"sequencs": []}, "unknown key(s) sequencs"),
])
def test_bad_manifest_is_one_line(doc, what, dataset, tmp_path):
    man = tmp_path / "m.yaml"
    man.write_text(yaml.safe_dump({**doc, "sequences": [
        {**e, "path": str(dataset / e["path"])} if "path" in e else e
        for e in doc.get("sequences", [])]} if "sequences" in doc else doc))
    r = CliRunner().invoke(main, ["batch", str(man), "--out", str(tmp_path / "o")])
    out = r.output.strip().splitlines()
    if "overrides" in json.dumps(doc):     # a bad override fails its sequence, not the batch
        assert r.exit_code == 1 and "hypotheses" in _leaderboard(tmp_path / "o")["a"]["error"]
        return
    assert r.exit_code == 2, r.output
    assert what in out[-1] and str(man) in out[-1] and "Traceback" not in r.output


def test_discover_finds_every_shared_sequence(shared_data):
    from emse3_cli.io.open import open_sequence
    from emse3_cli.jobs.manifest import discover
    items = discover(shared_data)
    assert [it.name for it in items] == ["V1_01_easy_first95", "00", "06",
                                         "2011_09_26_drive_0001_sync"]
    for it, seq_dir in zip(items[1:3], ("sequences/00", "sequences/06")):
        assert it.path.endswith("kitti_odometry/" + seq_dir)
        seq = open_sequence(it.path)             # each KITTI clip finds its own ground truth
        assert seq.gt_poses is not None and len(seq.gt_poses) == len(seq)
    assert len(open_sequence(items[1].path)) == 100 and len(open_sequence(items[2].path)) == 51


def test_no_sequence_in_the_source_is_one_line(tmp_path):
    (tmp_path / "empty").mkdir()
    r = CliRunner().invoke(main, ["batch", str(tmp_path / "empty"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "no stereo sequence found" in r.output
    assert not (tmp_path / "o").exists()


def test_devkit_curves_follow_the_devkit_rules():
    from emse3_cli.metrics.kitti import devkit_curves
    rng = np.random.default_rng(0)
    L = np.repeat([100.0, 200.0, 300.0], [3, 2, 4])
    t = rng.uniform(0, 0.02, L.size)
    r = rng.uniform(0, 1e-4, L.size)
    v = np.array([3.0, 3.5, 9.0, 9.5, 10.0, 10.5, 2.5, 1.0, 20.0])
    c = devkit_curves(L, t, r, v)
    x, te, re = c["length"]
    assert list(x) == [100.0, 300.0]                       # 200 m has 2 segments: no point
    assert te[0] == pytest.approx(100 * t[:3].mean())
    assert re[1] == pytest.approx(100 * np.degrees(r[5:].mean()))
    xs, ts, _ = c["speed"]
    for s, tv in zip(xs, ts):                               # brute force: within 2 m/s
        m = np.abs(v - s) < 2.0
        assert m.sum() >= 3 and tv == pytest.approx(100 * t[m].mean())
    assert set(xs) == {s for s in range(2, 25, 2) if (np.abs(v - s) < 2.0).sum() >= 3}


def test_average_weights_t_err_by_segments():
    from emse3_cli.metrics.leaderboard import LeaderRow, average
    rows = [LeaderRow("x", "complete", frames=100, t_err_pct=1.0, r_err_deg_100m=0.5,
                      segments=30, wall_s=10.0),
            LeaderRow("y", "complete", frames=50, t_err_pct=4.0, r_err_deg_100m=2.0,
                      segments=10, wall_s=5.0),
            LeaderRow("z", "failed", error="boom")]
    a = average(rows)
    assert a.t_err_pct == pytest.approx((30 * 1.0 + 10 * 4.0) / 40)
    assert a.r_err_deg_100m == pytest.approx((30 * 0.5 + 10 * 2.0) / 40)
    assert a.frames == 150 and a.fps == pytest.approx(10.0) and a.segments == 40


def test_the_example_manifest_names_the_shared_clips(shared_data):
    from emse3_cli.jobs.manifest import item_config, read_manifest
    items = read_manifest(Path(__file__).resolve().parents[1] / "configs" / "batch_example.yaml")
    assert [it.name for it in items] == ["kitti_06", "kitti_raw_0001", "euroc_v1_01"]
    for it in items:
        assert Path(it.path).is_dir(), it.path
        item_config(it)                          # every config and override is valid
    assert Path(items[2].calib).is_file() and item_config(items[2]).seed == 1


def test_help_does_not_import_dask():
    code = ("import sys; from click.testing import CliRunner; from emse3_cli.cli import main; "
            "CliRunner().invoke(main, ['--help']); CliRunner().invoke(main, ['batch', '--help']); "
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'dask', 'distributed', "
            "'numpy', 'cv2'}))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr

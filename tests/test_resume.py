"""Interrupts and ``--resume`` on real rendered frames (no shared data needed).

SIGINT and SIGTERM, sent for real (to a child process, or to this process inside the CLI), at
several points: the first frames, the middle, the last frame, the final writes; a hard stop (a
second signal, SIGKILL) after a checkpoint. Every case must leave valid files (report.json
``partial``, the final files agreeing with frames.csv) and ``--resume`` must end with the
``poses.txt`` of an uninterrupted run, byte for byte.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from emse3_cli.cli import main
from emse3_cli.io.trajectory import read_kitti
from conftest import render_demo_clip

N_FRAMES = 12


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> Path:
    return render_demo_clip(tmp_path_factory, N_FRAMES)


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture(scope="module")
def reference(clip, tmp_path_factory) -> Path:
    """An uninterrupted run of the clip."""
    out = tmp_path_factory.mktemp("resume_ref") / "run"
    res = invoke("run", clip, "--out", out)
    assert res.exit_code == 0, res.output
    return out


def assert_valid_partial(out: Path, frames: int | None = None) -> dict:
    rep = json.loads((out / "report.json").read_text())
    assert rep["status"] == "partial"
    n_rows = len((out / "frames.csv").read_text().splitlines()) - 1
    if "checkpoint_frames" in rep:          # a hard stop: files went on after the checkpoint
        assert rep["checkpoint_frames"] <= n_rows <= rep["frames_written"] + 1
    else:
        assert rep["frames_written"] == n_rows
    if frames is not None:
        assert n_rows == frames
    if (out / "poses.txt").exists():       # a clean stop: the final files of the frames done
        assert len(read_kitti(out / "poses.txt")) == n_rows
        cov = np.load(out / "covariances.npz")
        assert cov["pose_covs"].shape == (n_rows, 6, 6) and np.all(np.isfinite(cov["pose_covs"]))
        assert rep["frames"] == n_rows and " --resume " in rep["resume"]
    return rep


def assert_same_as_reference(out: Path, reference: Path) -> None:
    assert (out / "poses.txt").read_bytes() == (reference / "poses.txt").read_bytes()
    assert (out / "trajectory_tum.txt").read_bytes() == \
        (reference / "trajectory_tum.txt").read_bytes()
    a, b = np.load(out / "covariances.npz"), np.load(reference / "covariances.npz")
    for k in ("motion_covs", "pose_covs", "timestamps"):
        assert np.array_equal(a[k], b[k]), k
    rep = json.loads((out / "report.json").read_text())
    assert rep["status"] == "complete" and rep["frames_written"] == N_FRAMES
    assert len((out / "frames.csv").read_text().splitlines()) == N_FRAMES + 1
    assert not (out / "resume.pkl").exists() and not (out / "poses_partial.txt").exists()
    ref = json.loads((reference / "report.json").read_text())
    assert rep["gt"]["end_point_error_m"] == ref["gt"]["end_point_error_m"]
    assert rep["config_sha256"] == ref["config_sha256"]


def _signal_in_process_at(monkeypatch, frame: int, signum: int, times: int = 1):
    """Send ``signum`` to this process when frame ``frame`` is written (``times`` signals)."""
    from emse3_cli.io import results
    real = results.ResultWriter.frame

    sent = []

    def frame_then_signal(self, rec):
        real(self, rec)
        if rec.index == frame and not sent:     # once (compare has a writer per selector)
            sent.append(True)
            for _ in range(times):
                os.kill(os.getpid(), signum)

    monkeypatch.setattr(results.ResultWriter, "frame", frame_then_signal)


@pytest.mark.parametrize("frame", [0, 5, N_FRAMES - 1])
def test_sigint_stops_at_a_frame_boundary_and_resume_gives_the_same_poses(
        clip, reference, tmp_path, monkeypatch, frame):
    out = tmp_path / "run"
    _signal_in_process_at(monkeypatch, frame, signal.SIGINT)
    res = invoke("run", clip, "--out", out)
    assert res.exit_code == 130, res.output
    assert "Traceback" not in res.output
    assert f"after frame {frame} of {N_FRAMES}" in res.output
    assert f"resume with: emse3 run --resume {out}" in res.output
    rep = assert_valid_partial(out, frames=frame + 1)
    assert rep["interrupted_by"] == "SIGINT"
    monkeypatch.undo()
    res = invoke("run", "--resume", out)
    assert res.exit_code == 0, res.output
    assert_same_as_reference(out, reference)


def test_a_signal_during_the_final_writes_finishes_them_first(clip, reference, tmp_path,
                                                              monkeypatch):
    from emse3_cli.jobs import run as run_mod
    real = run_mod.finish_run

    def finish_with_a_signal(*a, **kw):
        os.kill(os.getpid(), signal.SIGTERM)
        return real(*a, **kw)

    monkeypatch.setattr(run_mod, "finish_run", finish_with_a_signal)
    out = tmp_path / "run"
    res = invoke("run", clip, "--out", out)
    assert res.exit_code == 143, res.output
    assert "complete" in res.output
    assert_same_as_reference(out, reference)
    monkeypatch.undo()
    res = invoke("run", "--resume", out)
    assert res.exit_code == 0 and "nothing to resume" in res.output
    assert_same_as_reference(out, reference)


def test_a_second_signal_stops_at_once_and_resume_starts_from_the_checkpoint(
        clip, reference, tmp_path, monkeypatch):
    monkeypatch.setenv("EMSE3_CHECKPOINT_INTERVAL_S", "0")       # a checkpoint every frame
    out = tmp_path / "run"
    _signal_in_process_at(monkeypatch, 6, signal.SIGINT, times=2)
    res = invoke("run", clip, "--out", out)
    assert res.exit_code == 130, res.output
    assert "second SIGINT" in res.output and "resume with" in res.output
    assert_valid_partial(out)
    assert (out / "resume.pkl").exists() and not (out / "poses.txt").exists()
    monkeypatch.undo()
    res = invoke("run", "--resume", out)
    assert res.exit_code == 0, res.output
    assert_same_as_reference(out, reference)


def _child_run(clip: Path, out: Path, env_extra: dict | None = None) -> subprocess.Popen:
    env = {**os.environ, **(env_extra or {})}
    return subprocess.Popen([sys.executable, "-m", "emse3_cli", "run", str(clip), "--out",
                             str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=env, text=True)


def _wait_rows(out: Path, rows: int, proc: subprocess.Popen, timeout_s: float = 120) -> None:
    t0 = time.monotonic()
    f = out / "frames.csv"
    while time.monotonic() - t0 < timeout_s:
        if f.exists() and len(f.read_text().splitlines()) - 1 >= rows:
            return
        if proc.poll() is not None:
            pytest.fail(f"the run ended early: {proc.communicate()}")
        time.sleep(0.02)
    proc.kill()
    pytest.fail("the run made no progress")


def test_sigterm_to_a_real_process_then_resume(clip, reference, tmp_path):
    out = tmp_path / "run"
    proc = _child_run(clip, out)
    _wait_rows(out, 4, proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "Traceback" not in err and "emse3 run --resume" in err
    rep = assert_valid_partial(out)
    assert rep["interrupted_by"] == "SIGTERM"
    res = subprocess.run([sys.executable, "-m", "emse3_cli", "run", "--resume", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert_same_as_reference(out, reference)


def test_sigkill_after_a_checkpoint_then_resume(clip, reference, tmp_path):
    out = tmp_path / "run"
    proc = _child_run(clip, out, {"EMSE3_CHECKPOINT_INTERVAL_S": "0"})
    _wait_rows(out, 7, proc)
    proc.kill()
    proc.communicate(timeout=60)
    assert (out / "resume.pkl").exists()
    assert_valid_partial(out)
    res = subprocess.run([sys.executable, "-m", "emse3_cli", "run", "--resume", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert_same_as_reference(out, reference)


def test_resume_refuses_what_it_cannot_continue(clip, reference, tmp_path, monkeypatch):
    res = invoke("run", "--resume", tmp_path / "nowhere")
    assert res.exit_code == 2 and "no such result folder" in res.output
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    res = invoke("run", "--resume", mine)
    assert res.exit_code == 2 and "not an emse3 result folder" in res.output
    res = invoke("run", clip, "--resume", reference)
    assert res.exit_code == 2 and "drop SEQUENCE" in res.output
    # a sequence that lost a frame since the interrupt
    seq = tmp_path / "seq"
    shutil.copytree(clip, seq)
    out = tmp_path / "run"
    _signal_in_process_at(monkeypatch, 3, signal.SIGINT)
    assert invoke("run", seq, "--out", out).exit_code == 130
    monkeypatch.undo()
    for side in ("left", "right"):
        sorted((seq / side).iterdir())[-1].unlink()
    gt = seq / "groundtruth_kitti.txt"
    gt.write_text("".join(gt.read_text().splitlines(keepends=True)[:-1]))
    res = invoke("run", "--resume", out)
    assert res.exit_code == 2 and "has changed since" in res.output
    # a damaged checkpoint
    (out / "resume.pkl").write_bytes(b"\x80\x05garbage")
    res = invoke("run", "--resume", out)
    assert res.exit_code == 2 and "not a readable emse3 checkpoint" in res.output
    assert "Traceback" not in res.output


def _trial_rows(path: Path) -> list[dict]:
    import csv
    with path.open() as fh:
        return [{k: v for k, v in r.items() if "time" not in k} for r in csv.DictReader(fh)]


def test_ctrl_c_on_a_synth_sweep_then_resume_keeps_the_finished_trials(tmp_path):
    """Ctrl-C to the whole process group (the parent and its worker processes), as a terminal
    sends it; the resumed sweep's trials equal an uninterrupted one's (times aside)."""
    args = ["synth", "--trials", "6", "--ratios", "0,0.3", "--workers", "2",
            "--selectors", "em,ransac", "--hypotheses", "100"]
    ref = tmp_path / "ref"
    res = subprocess.run([sys.executable, "-m", "emse3_cli", *args, "--out", str(ref)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    out = tmp_path / "sweep"
    proc = subprocess.Popen([sys.executable, "-m", "emse3_cli", *args, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    journal = out / "trials_partial.jsonl"
    t0 = time.monotonic()
    while not (journal.exists() and len(journal.read_text().splitlines()) >= 3):
        assert proc.poll() is None and time.monotonic() - t0 < 120, proc.communicate()
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and f"emse3 synth --resume {out}" in err
    status = json.loads((out / "status.json").read_text())
    assert status["status"] == "partial" and 3 <= status["trials_done"] < 12
    assert len(_trial_rows(out / "trials.csv")) == 2 * status["trials_done"]
    res = subprocess.run([sys.executable, "-m", "emse3_cli", "synth", "--resume", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert json.loads((out / "status.json").read_text())["status"] == "complete"
    assert _trial_rows(out / "trials.csv") == _trial_rows(ref / "trials.csv")
    assert _trial_rows(out / "summary.csv") == _trial_rows(ref / "summary.csv")
    assert not journal.exists()


@pytest.mark.parametrize("frame", [4])
def test_compare_interrupted_then_resumed_equals_an_uninterrupted_compare(
        clip, tmp_path, monkeypatch, frame):
    """Every selector of the shared pass continues from the checkpoint: the same poses per
    selector, the same so(3) frame, the same summary (times aside)."""
    sels = "em-refine,ransac,pnp"
    ref = tmp_path / "ref"
    assert invoke("compare", clip, "--selectors", sels, "--out", ref).exit_code == 0
    out = tmp_path / "cmp"
    _signal_in_process_at(monkeypatch, frame, signal.SIGINT)
    res = invoke("compare", clip, "--selectors", sels, "--out", out)
    assert res.exit_code == 130, res.output
    assert f"resume with: emse3 compare --resume {out}" in res.output
    assert (out / "resume.pkl").exists() and not (out / "summary.csv").exists()
    for sel in sels.split(","):
        assert_valid_partial(out / sel, frames=frame + 1)
    monkeypatch.undo()
    res = invoke("compare", "--resume", out)
    assert res.exit_code == 0, res.output
    for sel in sels.split(","):
        assert (out / sel / "poses.txt").read_bytes() == (ref / sel / "poses.txt").read_bytes()
        assert json.loads((out / sel / "report.json").read_text())["status"] == "complete"
    import csv

    def table(p):
        with p.open() as fh:
            return [{k: v for k, v in r.items() if "ms" not in k and "fps" not in k
                     and "wall" not in k} for r in csv.DictReader(fh)]
    assert table(out / "summary.csv") == table(ref / "summary.csv")
    assert (out / "so3_ellipsoid.png").exists() and not (out / "resume.pkl").exists()
    res = invoke("compare", "--resume", out)
    assert res.exit_code == 0 and "nothing to resume" in res.output


def test_resume_with_continued_klt_tracks_equals_the_uninterrupted_run(clip, tmp_path,
                                                                       monkeypatch):
    """With klt_continue_tracks the next frame matches from the carried points, which the
    checkpoint must hold: an interrupt at frame 5 and --resume end with the same poses."""
    cfg = tmp_path / "ct.yaml"
    cfg.write_text("matcher:\n  detector: klt\n  klt_continue_tracks: true\n")
    ref = tmp_path / "ref"
    assert invoke("run", clip, "--config", cfg, "--out", ref).exit_code == 0
    out = tmp_path / "run"
    _signal_in_process_at(monkeypatch, 5, signal.SIGINT)
    assert invoke("run", clip, "--config", cfg, "--out", out).exit_code == 130
    monkeypatch.undo()
    res = invoke("run", "--resume", out)
    assert res.exit_code == 0, res.output
    assert_same_as_reference(out, ref)

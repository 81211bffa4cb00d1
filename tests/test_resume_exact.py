"""``--resume`` is exact on real data: KITTI 06 (51 frames of ../shared/data) run in a child
process, stopped by a real signal at several points, resumed, and compared byte for byte with
the uninterrupted run: poses.txt, trajectory_tum.txt, covariances.npz, the top view
trajectory_top.png, frames.csv (every column but the timings) and report.json's figures (all
but the timing fields).

The disparity-offset estimate works on all 51 frames and down-weights some of them (Huber), the
case a rendered clip does not reach: before the fix its variance was rebuilt differently on
restore and the resumed poses left the uninterrupted ones from the next frame on (1e-8 with
SIFT, 4e-4 with KLT, whose tracks follow the prediction). The SIFT variant is slow.
"""
from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

N = 51
TIMING = re.compile(r"(_ms$|_s$|wall|fps|per_s|seconds|started|finished|elapsed|host|version|"
                    r"command|argv|^out$|path|created|date|timing|duration)", re.I)


def _cmd(*args) -> list[str]:
    return [sys.executable, "-m", "emse3_cli", "run", *map(str, args)]


def _strip(o):
    if isinstance(o, dict):
        return {k: _strip(v) for k, v in o.items() if not TIMING.search(k)}
    if isinstance(o, list):
        return [_strip(v) for v in o]
    return o


def _rows(path: Path) -> list[dict]:
    with path.open(newline="") as fh:
        return [{k: v for k, v in r.items() if not TIMING.search(k)} for r in csv.DictReader(fh)]


def _same_run(out: Path, ref: Path) -> None:
    for name in ("poses.txt", "trajectory_tum.txt", "covariances.npz", "trajectory_top.png"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name
    assert _rows(out / "frames.csv") == _rows(ref / "frames.csv")
    a, b = (json.loads((p / "report.json").read_text()) for p in (out, ref))
    assert a["status"] == "complete" and a["frames"] == N
    assert _strip(a) == _strip(b)
    assert not (out / "resume.pkl").exists()


@pytest.fixture(scope="module")
def k06(shared_data) -> Path:
    return shared_data / "kitti_odometry" / "sequences" / "06"


_REFS: dict = {}


def _reference(k06: Path, tmp_path_factory, mode: tuple) -> Path:
    if mode not in _REFS:
        out = tmp_path_factory.mktemp("ref") / "run"
        res = subprocess.run(_cmd(k06, "--out", out, *mode), capture_output=True, text=True,
                             timeout=900)
        assert res.returncode == 0, res.stderr
        _REFS[mode] = out
    return _REFS[mode]


def _interrupt(k06: Path, out: Path, mode: tuple, rows: int, sig: int, every_frame: bool):
    """Start a run in a child process and send ``sig`` once frames.csv holds ``rows`` rows."""
    env = dict(os.environ)
    if every_frame:
        env["EMSE3_CHECKPOINT_INTERVAL_S"] = "0"
    proc = subprocess.Popen(_cmd(k06, "--out", out, *mode), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    f = out / "frames.csv"
    t0 = time.monotonic()
    while time.monotonic() - t0 < 600:
        if f.exists() and len(f.read_text().splitlines()) - 1 >= rows:
            break
        if proc.poll() is not None:
            pytest.fail(f"the run ended before the signal: {proc.communicate()}")
        time.sleep(0.005)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=600)
    return proc.returncode, err


CASES = [  # (mode, rows before the signal, signal, a checkpoint every frame)
    (("--fast",), 3, signal.SIGINT, False),      # the offset's first frames
    (("--fast",), 19, signal.SIGINT, True),      # where the issue saw the poses part
    (("--fast",), 24, signal.SIGKILL, True),     # a hard stop: from the last checkpoint
    pytest.param(("--fast",), 33, signal.SIGINT, False, marks=pytest.mark.slow),
    pytest.param((), 19, signal.SIGINT, False, marks=pytest.mark.slow),
    pytest.param((), 30, signal.SIGKILL, True, marks=pytest.mark.slow),
]


@pytest.mark.parametrize("mode, rows, sig, every_frame", CASES)
def test_a_run_stopped_by_a_real_signal_resumes_to_the_same_bytes(k06, tmp_path,
                                                                   tmp_path_factory, mode,
                                                                   rows, sig, every_frame):
    ref = _reference(k06, tmp_path_factory, mode)
    out = tmp_path / "run"
    rc, err = _interrupt(k06, out, mode, rows, sig, every_frame)
    if sig == signal.SIGKILL:
        assert rc == -signal.SIGKILL
        assert (out / "resume.pkl").exists()
    else:
        assert rc == 130, err
        assert "Traceback" not in err and f"emse3 run --resume {out}" in err
        rep = json.loads((out / "report.json").read_text())
        assert rep["status"] == "partial" and rows <= rep["frames"] < N
    res = subprocess.run(_cmd("--resume", out), capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr
    _same_run(out, ref)


def test_a_chunked_run_stopped_by_a_real_signal_resumes_to_the_same_bytes(k06, tmp_path,
                                                                          tmp_path_factory):
    """``--chunks 3`` on one worker (the chunks one after the other): SIGINT once the first
    chunk is checkpointed cancels the rest (exit 130, report.json partial, resume.pkl kept);
    ``--resume`` runs the missing chunks only and the folder is the uninterrupted chunked
    run's. Before, a chunked run could not be resumed at all."""
    mode = ("--fast", "--chunks", "3", "--workers", "1")
    ref = _reference(k06, tmp_path_factory, mode)
    out = tmp_path / "run"
    proc = subprocess.Popen(_cmd(k06, "--out", out, *mode), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not (out / "resume.pkl").exists() and time.monotonic() - t0 < 600:
        if proc.poll() is not None:
            pytest.fail(f"the run ended before the signal: {proc.communicate()}")
        time.sleep(0.005)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and f"resume with: emse3 run --resume {out}" in err
    rep = json.loads((out / "report.json").read_text())
    assert rep["status"] == "partial" and 1 <= len(rep["chunks_done"]) < 3
    assert (out / "resume.pkl").exists()
    res = subprocess.run(_cmd("--resume", out), capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr
    assert f"{len(rep['chunks_done'])} of 3 chunks done" in res.stderr
    _same_run(out, ref)

"""``--threads N`` (issue 32, item 6): the threads of one run, and 1 strictly single-threaded.

The truths: the poses and covariances of a run do not depend on N (byte for byte against the
default run of the same frames); a ``--threads 1`` run has one thread doing work, seen from the
kernel's own accounting (each thread's CPU time in ``/proc/self/task/TID/stat``), with no
Python thread started, OpenCV at one thread and every BLAS pool at one; the same probe sees
the prefetch thread of a ``--threads 2`` run (so it can fail); ``emse3 batch --workers 2
--threads 1`` gives each sequence the poses of a plain run; N < 1 is one line, exit 2.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from click.testing import CliRunner

from conftest import truncated_copy
from emse3_cli.cli import main

BIN = Path(sys.executable).parent
FILES = ("poses.txt", "trajectory_tum.txt", "covariances.npz")


def _thread_cpu() -> dict[int, int]:
    """Thread id -> CPU time (user + system, clock ticks) of every thread of this process."""
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/stat") as fh:
                f = fh.read().rsplit(")", 1)[1].split()
        except OSError:            # the thread ended meanwhile
            continue
        out[int(tid)] = int(f[11]) + int(f[12])      # utime, stime (fields 14, 15)
    return out


class _Probe:
    """on_progress of execute_run: after each frame, in the pass's thread, what is running."""

    def __init__(self):
        import cv2
        self.cv2 = cv2
        self.baseline = threading.active_count()
        self.before = self.after = cv2.getNumThreads()
        self.active, self.cv2_threads, self.blas = [], [], []
        self.cpu0 = self.cpu1 = None

    def __call__(self, done: int) -> None:
        from threadpoolctl import threadpool_info
        self.active.append(threading.active_count())
        self.cv2_threads.append(self.cv2.getNumThreads())
        self.blas.append(sorted({p["num_threads"] for p in threadpool_info()}))
        snap = _thread_cpu()
        if self.cpu0 is None:          # after frame 0: the steady state from here
            self.cpu0 = snap
        self.cpu1 = snap

    def work(self) -> tuple[int, int]:
        """(the main thread's, every other thread's) CPU ticks between the first call and the
        last."""
        main_tid = threading.main_thread().native_id
        d = {t: self.cpu1[t] - self.cpu0.get(t, 0) for t in self.cpu1}
        return d.get(main_tid, 0), sum(v for t, v in d.items() if t != main_tid)


@pytest.fixture(scope="module")
def threaded_runs(clip8, tmp_path_factory) -> dict:
    """execute_run of clip8 (SIFT, the default config: prefetch and parallel detection on)
    with threads 1 and 2, each with a probe."""
    from emse3_cli.jobs.run import execute_run
    base = tmp_path_factory.mktemp("threads")
    out = {}
    for n in (1, 2):
        probe = _Probe()
        execute_run(str(clip8), out=str(base / f"t{n}"), threads=n, on_progress=probe)
        probe.after = probe.cv2.getNumThreads()
        out[n] = (base / f"t{n}", probe)
    return out


def test_poses_do_not_depend_on_threads(threaded_runs, clip8_run):
    for n, (folder, _) in threaded_runs.items():
        for f in FILES:
            assert (folder / f).read_bytes() == (clip8_run / f).read_bytes(), (n, f)
        a, b = (json.loads((d / "report.json").read_text()) for d in (folder, clip8_run))
        assert a["config_sha256"] == b["config_sha256"]      # threads are not the config's


def test_single_threaded_run_has_one_thread_doing_work(threaded_runs):
    _, p = threaded_runs[1]
    assert len(p.active) == 8
    assert set(p.active) == {p.baseline}       # no Python thread started by the run
    assert set(p.cv2_threads) == {1}
    assert all(b == [1] for b in p.blas)       # numpy's, OpenCV's, scipy's OpenBLAS
    main_ticks, other_ticks = p.work()
    assert main_ticks >= 20                    # >= 0.2 s of work over frames 1..7
    assert other_ticks <= max(2, 0.03 * main_ticks), (main_ticks, other_ticks)


def test_the_probe_sees_the_threads_of_a_two_thread_run(threaded_runs):
    """The same probe on ``threads=2``: the prefetch thread is there and does a share of the
    work (what the single-threaded check would catch), OpenCV and BLAS at 2."""
    import cv2
    _, p = threaded_runs[2]
    assert max(p.active) > p.baseline
    assert set(p.cv2_threads) == {2}
    main_ticks, other_ticks = p.work()
    assert other_ticks > 0.1 * main_ticks, (main_ticks, other_ticks)
    assert all(p.after == p.before for _, p in threaded_runs.values())   # set back after
    assert cv2.getNumThreads() == p.before


@pytest.mark.parametrize("cmd", [["run", "x"], ["compare", "x"], ["batch", "x", "--out", "o"]])
@pytest.mark.parametrize("n", ["0", "-3"])
def test_threads_below_one_is_one_line(cmd, n, tmp_path):
    r = subprocess.run([str(BIN / "emse3"), *cmd, "--threads", n], capture_output=True,
                       text=True, cwd=tmp_path, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip() == (f"emse3: error: --threads {n}: a run needs at least 1 thread "
                                "(--threads 1: strictly single-threaded; leave it out for the "
                                "default)")
    assert "Traceback" not in r.stderr and list(tmp_path.iterdir()) == []


def test_batch_passes_threads_to_the_runs_in_the_workers(demo_clip12, tmp_path):
    """``emse3 batch --workers 2 --threads 1``: every sequence's folder equals a plain run's
    byte for byte and batch.json records the threads (a batch without --threads does not)."""
    root = tmp_path / "ds"
    truncated_copy(demo_clip12, root / "a", 8)
    truncated_copy(demo_clip12, root / "b", 5)
    out = tmp_path / "batch"
    r = subprocess.run([str(BIN / "emse3"), "batch", str(root), "--out", str(out), "--workers",
                        "2", "--threads", "1", "--fast"], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    for name in ("a", "b"):
        plain = tmp_path / f"plain_{name}"
        rr = CliRunner().invoke(main, ["run", str(root / name), "--out", str(plain), "--fast"])
        assert rr.exit_code == 0, rr.output
        for f in FILES:
            assert (out / name / f).read_bytes() == (plain / f).read_bytes(), (name, f)
    doc = json.loads((out / "batch.json").read_text())
    assert doc["launch"]["threads"] == 1 and doc["status"] == "complete"
    from emse3_cli.jobs.batch import batch_launch
    assert "threads" not in batch_launch(str(root), None, True, None, 2, None, False)


def test_api_run_takes_threads(clip8):
    """``emse3.run(seq, threads=1)``: the same poses and covariances as the default, bit for
    bit (KLT: its tracks follow the prediction, so any change would show), OpenCV's setting
    back after."""
    import cv2
    import numpy as np

    import emse3_cli as emse3
    before = cv2.getNumThreads()
    seen = []
    a = emse3.run(str(clip8), fast=True, threads=1, on_frame=lambda r: seen.append(
        (cv2.getNumThreads(), threading.active_count())))
    b = emse3.run(str(clip8), fast=True)
    assert np.array_equal(a.poses, b.poses)
    assert np.array_equal(a.motion_covariances, b.motion_covariances)
    assert {s[0] for s in seen} == {1} and len({s[1] for s in seen}) == 1
    assert cv2.getNumThreads() == before

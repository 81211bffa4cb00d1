"""`emse3 batch` under faults and load, on a real cluster reached by address: a `dask scheduler`
and two `dask worker` processes (one thread each, no nanny, so a killed worker stays dead)
started here on 127.0.0.1.

- One worker killed with SIGKILL while it writes a sequence (its frames.csv open, rows in it):
  Dask gives the lost task to the other worker (the scheduler's ``allowed-failures``, 3 by
  default, counts a task whose worker died; emse3's tasks never raise, so no ``retries``), which
  runs the sequence again from a clean folder (``emse3 run --overwrite``'s rule: the killed
  run's files, temporary ones included, are deleted first). The batch ends complete, exit 0;
  every sequence's folder holds exactly the files and the poses and covariances, byte for byte,
  of one plain `emse3 run`; the leaderboard has every row.
- 24 short clips (one rendered folder under 24 names, on emse3's LocalCluster of 2 workers):
  nothing lost, and each worker's peak resident memory per task (batch.json's ``peak_rss_mb``,
  the kernel's VmHWM reset at the start of each task) flat from its first clip to its last.
"""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import render_demo_clip

BIN = Path(sys.executable).parent


def _stop(procs, group: bool = False) -> None:
    """SIGKILL ``procs`` (with ``group``: each one's process group, which it leads) and reap."""
    for p in procs:
        if group:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        elif p.poll() is None:
            p.kill()
    for p in procs:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:   # pragma: no cover - a process that ignores SIGKILL
            pass


@pytest.fixture
def cluster(tmp_path):
    """(scheduler address, [worker Popen, worker Popen]): a scheduler and two single-threaded
    workers without nannies, each its own process; all killed in a finally."""
    from distributed import Client
    sfile = tmp_path / "scheduler.json"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port",
                               "0", "--dashboard-address", "127.0.0.1:0",
                               "--scheduler-file", str(sfile)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                              cwd=tmp_path)]
    try:
        t0 = time.monotonic()
        while not (sfile.is_file() and sfile.read_text().strip()):
            assert time.monotonic() - t0 < 60, "the scheduler did not start in 60 s"
            time.sleep(0.1)
        addr = json.loads(sfile.read_text())["address"]
        workers = [subprocess.Popen([str(BIN / "dask"), "worker", addr, "--nworkers", "1",
                                     "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                     "--host", "127.0.0.1"],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                    env=env, cwd=tmp_path) for _ in range(2)]
        procs += workers
        with Client(addr, timeout=60) as c:
            c.wait_for_workers(2, timeout=120)
        yield addr, workers
    finally:
        _stop(list(reversed(procs)))


def _manifest(path: Path, clip: Path, names) -> Path:
    path.write_text(yaml.safe_dump({"emse3_batch": 1, "defaults": {"fast": True},
                                    "sequences": [{"path": str(clip), "name": n}
                                                  for n in names]}))
    return path


def _batch(*args, log: Path):
    """`emse3 batch ARGS` in the background, its stderr into ``log`` (a pipe nobody reads
    while the test polls could fill up and stall the batch)."""
    with log.open("w") as fh:
        return subprocess.Popen([str(BIN / "emse3"), "batch", *map(str, args)],
                                stdout=subprocess.DEVNULL, stderr=fh, text=True,
                                start_new_session=True)     # its LocalCluster in its group


def _wait(proc, log: Path, timeout: float) -> str:
    proc.wait(timeout=timeout)
    return log.read_text()


def _reference(clip: Path, out: Path) -> Path:
    r = subprocess.run([str(BIN / "emse3"), "run", str(clip), "--out", str(out), "--fast"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return out


def assert_batch_equals_plain_runs(out: Path, names, ref: Path) -> list[dict]:
    """batch.json complete, every sequence complete with the plain run's files and bytes, the
    leaderboard whole; returns batch.json's sequences."""
    doc = json.loads((out / "batch.json").read_text())
    assert doc["status"] == "complete"
    seqs = doc["sequences"]
    assert [s["name"] for s in seqs] == list(names)
    assert all(s["status"] == "complete" and not s["error"] for s in seqs), seqs
    ref_names = sorted(p.name for p in ref.iterdir())
    for n in names:
        d = out / n
        assert sorted(p.name for p in d.iterdir()) == ref_names, n     # no temp, no leftover
        for f in ("poses.txt", "covariances.npz", "frames.csv", "config_resolved.yaml"):
            if f == "frames.csv":          # the timing columns differ; the rest must not
                a, b = (list(csv.DictReader((x / f).open())) for x in (d, ref))
                assert [{k: v for k, v in r.items() if not k.startswith("t_")} for r in a] == \
                    [{k: v for k, v in r.items() if not k.startswith("t_")} for r in b], n
            else:
                assert (d / f).read_bytes() == (ref / f).read_bytes(), (n, f)
        assert json.loads((d / "report.json").read_text())["status"] == "complete"
    with (out / "leaderboard.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["sequence"] for r in rows] == [*names, "average"]
    assert all(r["status"] == "complete" for r in rows[:-1])
    assert len({r["end_point_m"] for r in rows[:-1]}) == 1          # the same clip each time
    return seqs


@pytest.fixture(scope="module")
def clip12(demo_clip12) -> Path:
    """The session's 12 rendered frames (conftest's demo_clip12, shared with the batch tests)."""
    return demo_clip12


@pytest.fixture(scope="module")
def ref12(clip12, tmp_path_factory) -> Path:
    """A plain `emse3 run --fast` of :func:`clip12`: what every batch folder must equal."""
    return _reference(clip12, tmp_path_factory.mktemp("batch_faults_ref") / "ref")


def test_a_rerun_cleans_what_a_kill_at_the_first_write_left(clip12, ref12, tmp_path):
    """A worker killed inside the first write of a run folder (its manifest's temporary file,
    no manifest yet) leaves a folder of emse3's temporary files only: the rerun task starts it
    cleanly (they were kept as a user's files before, forever, beside the new result)."""
    from emse3_cli.jobs.batch_task import run_item
    from emse3_cli.jobs.manifest import discover
    item = discover(str(_manifest(tmp_path / "m.yaml", clip12, ["s0"])), None, False, None)[0]
    d = tmp_path / "out" / "s0"
    d.mkdir(parents=True)
    (d / ".emse3.json.emse3-tmp-k1ll3d").write_text('{"program": "ems')
    (d / ".report.json.emse3-tmp-k1ll3d").write_text("")
    row = run_item(item, str(d))
    assert row["status"] == "complete", row
    assert sorted(p.name for p in d.iterdir()) == sorted(p.name for p in ref12.iterdir())
    assert (d / "poses.txt").read_bytes() == (ref12 / "poses.txt").read_bytes()
    assert row["peak_rss_mb"] is None or 20 < row["peak_rss_mb"] < 4000


def _writer_of(pids, path: Path) -> int | None:
    """The pid among ``pids`` that holds ``path`` open."""
    import psutil
    for pid in pids:
        try:
            if any(Path(f.path) == path for f in psutil.Process(pid).open_files()):
                return pid
        except psutil.Error:
            continue
    return None


def test_a_worker_killed_mid_sequence_the_batch_completes_with_every_sequence_exact(
        cluster, clip12, ref12, tmp_path):
    addr, workers = cluster
    clip, ref = clip12, ref12
    names = [f"s{i}" for i in range(4)]
    out = tmp_path / "out"
    log = tmp_path / "batch.log"
    proc = _batch(_manifest(tmp_path / "m.yaml", clip, names), "--out", out, "--scheduler", addr,
                  log=log)
    killed = None
    try:
        t0 = time.monotonic()
        while killed is None:        # the first sequence with rows written, and its writer
            assert proc.poll() is None, log.read_text()
            assert time.monotonic() - t0 < 240, "no sequence got to its third frame"
            for n in names:
                csv_path = (out / n / "frames.csv").resolve()
                try:
                    rows = len(csv_path.read_bytes().splitlines()) - 1
                except OSError:
                    continue
                pid = _writer_of([w.pid for w in workers], csv_path) if rows >= 3 else None
                if pid is not None:
                    status = json.loads((out / n / "report.json").read_text())["status"]
                    os.kill(pid, signal.SIGKILL)
                    killed = (n, pid, rows)
                    assert status == "partial", killed          # mid-sequence
                    break
            time.sleep(0.005)
        err = _wait(proc, log, 300)
    finally:
        _stop([proc], group=True)
    name, pid, rows = killed
    print(f"\nkilled worker pid {pid} at row {rows} of {name}")
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    seqs = assert_batch_equals_plain_runs(out, names, ref)
    by_name = {s["name"]: s for s in seqs}
    survivor = next(w.pid for w in workers if w.pid != pid)
    assert by_name[name]["worker"].endswith(f":{survivor}"), (killed, by_name[name])
    lost = by_name[name]["lost_workers"]                 # said in batch.json and on stderr
    assert len(lost) == 1 and lost[0].endswith(f":{pid}"), by_name[name]
    assert f"{name}: its worker {lost[0]} was lost mid-sequence" in " ".join(err.split()), err
    assert not any("lost_workers" in s for s in seqs if s["name"] != name), seqs
    assert [w.poll() is None for w in workers] == [w.pid != pid for w in workers]


@pytest.mark.slow
def test_24_short_clips_nothing_lost_and_worker_memory_flat(tmp_path_factory, tmp_path):
    """On emse3's own LocalCluster of 2 workers (its Dask config: no statistical profiler,
    which grew each worker by ~0.4 MB a clip here, 0.38-0.50 MB/task measured)."""
    clip = render_demo_clip(tmp_path_factory, 6)
    ref = _reference(clip, tmp_path / "ref")
    names = [f"clip{i:02d}" for i in range(24)]
    out = tmp_path / "out"
    log = tmp_path / "batch.log"
    proc = _batch(_manifest(tmp_path / "m.yaml", clip, names), "--out", out, "--workers", "2",
                  log=log)
    try:
        err = _wait(proc, log, 900)
    finally:
        _stop([proc], group=True)
    assert proc.returncode == 0, err
    seqs = assert_batch_equals_plain_runs(out, names, ref)
    per_worker: dict[str, list[float]] = {}
    for s in seqs:                    # in the batch's order = each worker's order of tasks
        per_worker.setdefault(s["worker"], []).append(s["peak_rss_mb"])
    assert len(per_worker) == 2 and all(len(v) >= 6 for v in per_worker.values()), per_worker
    figures = []
    for w, rss in per_worker.items():
        rss = np.asarray(rss, float)
        first, last = np.median(rss[1:4]), np.median(rss[-3:])
        slope = np.polyfit(np.arange(1, len(rss)), rss[1:], 1)[0]     # MB per task
        figures.append(f"{w}: {len(rss)} tasks, peak RSS first {rss[0]:.1f} MB, tasks 2-4 "
                       f"{first:.1f} MB, last 3 {last:.1f} MB, max {rss.max():.1f} MB, "
                       f"slope {slope:+.2f} MB/task")
        # with Dask's profiler on: +0.38..0.50 MB/task, +4 MB from tasks 2-4 to the last 3 of
        # 12; a leak of one clip's frames (6 x 2 x 640 x 480 bytes, 3.7 MB) a task: +40 MB
        assert last - first < 2.5 and slope < 0.15, figures[-1]
        assert rss.max() < rss[0] + 4.0, figures[-1]
    print("\n" + "\n".join(figures))

#!/usr/bin/env python
"""What ``emse3 batch`` and ``--chunks`` buy on this machine: the engine's parallel efficiency.

One run keeps more than one core busy by default (OpenCV's threads, the prefetch thread), so on
two cores two default runs only queue. What the engine itself gains is measured with strictly
single-threaded runs (``--threads 1``): one run uses one core, and N workers should give N times
its throughput less what the engine costs. Three measurements, whole commands as subprocesses
(start-up, cluster start, files and figures included) or, for the scheduler, in-process; each
part's rounds back to back so that a round's two figures share the machine's load; medians over
``--rounds``:

1. **Batch throughput**: the shared clips (KITTI 06, KITTI raw 0001, EuRoC V1_01, from
   ``../shared/data``) plus two rendered ones (``emse3 render --frames N``, seeds 0 and 1, made
   once in the work folder), in a manifest longest first (frames x pixels). Each round: ``emse3
   run SEQ --threads T`` on each one after another, then ``emse3 batch MANIFEST --workers W
   --threads T``. The ratio of frames per wall second (target >= 1.8 for W = 2, T = 1), each
   batch folder's poses.txt against its single run's, and the batch's cost beyond its runs:
   wall - (sum of the sequences' task walls) / W (start-up, cluster, leaderboard, imbalance).
2. **Chunks** (``--long SEQ``, any sequence; the longer the better): ``emse3 run SEQ --threads
   T`` against ``emse3 run SEQ --chunks K --workers K --threads T``: the wall ratio (target <=
   0.6 for K = 2) and the end-point errors of both where SEQ has ground truth.
3. **Scheduler overhead per task** (``--overhead``): emse3's own LocalCluster of W workers
   (:func:`emse3_cli.cluster.dask_client`): its start-up time, the wall per task of
   ``--tasks`` trivial tasks submitted at once (the scheduler's throughput), and the median
   submit-to-start and submit-to-result times of one trivial task at a time.

Every command is printed as it was run; the load average at the start and end of each part.

Usage::

    python scripts/bench_batch.py [--work /tmp/emse3_bench_batch] [--workers 2] [--threads 1]
        [--fast] [--render-frames 60] [--rounds 3] [--long SEQ] [--chunks 2] [--skip-batch]
        [--overhead] [--tasks 400]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shlex
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
CLIPS = {
    "kitti_06": SHARED / "kitti_odometry" / "sequences" / "06",
    "kitti_raw_0001": SHARED / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_0001_sync",
    "euroc_v1_01": SHARED / "euroc" / "V1_01_easy_first95",
}
EXE = Path(sys.executable).parent / "emse3"


#: CPU time (user + sys, s) of the last :func:`emse3` command and its reaped descendants
#: (the LocalCluster's worker processes included)
LAST_CPU = [0.0]


#: the command lines already printed
SHOWN: set = set()


def emse3(*args) -> float:
    """Run ``emse3 ARGS``; its wall time, s (a non-zero exit is an error, with its stderr).
    Its CPU time goes to LAST_CPU: less sensitive to the machine's other load. The command
    line is printed the first time it runs."""
    line = shlex.join(["emse3", *map(str, args)])
    if line not in SHOWN:
        SHOWN.add(line)
        print(f"  $ {line}", flush=True)
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run([str(EXE), *map(str, args)], stdout=subprocess.DEVNULL,
                       stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    LAST_CPU[0] = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    if r.returncode != 0:
        raise SystemExit(f"emse3 {' '.join(map(str, args))} exited {r.returncode}:\n{r.stderr}")
    return wall


def load() -> str:
    return " ".join(f"{v:.1f}" for v in os.getloadavg())


def frames_of(run_dir: Path) -> int:
    return int(json.loads((run_dir / "report.json").read_text())["frames"])


def threads_args(a) -> list:
    return [] if a.threads == 0 else ["--threads", a.threads]


def _size(p: Path) -> int:
    """frames x pixels of a sequence (the manifest's order: longest first)."""
    from emse3_cli.io.open import open_sequence
    seq = open_sequence(str(p))
    return len(seq) * seq.calib.width * seq.calib.height


def batch_part(a, work: Path) -> None:
    seqs = dict(CLIPS)
    missing = [n for n, p in seqs.items() if not p.is_dir()]
    if missing:
        print(f"shared clips missing ({', '.join(missing)}): they are left out")
        for n in missing:
            seqs.pop(n)
    for seed in (0, 1):
        d = work / f"render_s{seed}_{a.render_frames}"
        if not (d / "calib.yaml").is_file():
            shutil.rmtree(d, ignore_errors=True)
            print(f"rendering {d.name} ...", flush=True)
            emse3("render", "--out", d, "--frames", a.render_frames, "--seed", seed)
        seqs[f"rendered_s{seed}"] = d
    seqs = dict(sorted(seqs.items(), key=lambda kv: -_size(kv[1])))
    manifest = work / "manifest.yaml"
    lines = ["emse3_batch: 1", f"defaults: {{fast: {str(a.fast).lower()}}}", "sequences:"]
    lines += [f"  - {{name: {n}, path: '{p}'}}" for n, p in seqs.items()]
    manifest.write_text("\n".join(lines) + "\n")
    mode = ["--fast"] if a.fast else []
    th = threads_args(a)
    print(f"batch part ({'fast' if a.fast else 'SIFT'}, {len(seqs)} sequences, "
          f"{'default threads' if not th else f'--threads {a.threads}'}); manifest {manifest}:",
          flush=True)
    singles, batches, ratios, costs, cpus = [], [], [], [], []
    for rnd in range(a.rounds):
        print(f"round {rnd + 1}: load average {load()}", flush=True)
        t_single, n_frames, cpu_single = 0.0, 0, 0.0
        for n, p in seqs.items():
            out = work / f"single_{n}"
            w = emse3("run", p, "--out", out, "--overwrite", *mode, *th)
            cpu_single += LAST_CPU[0]
            f = frames_of(out)
            t_single += w
            n_frames += f
            print(f"  emse3 run {n}: {f} frames in {w:.1f} s ({f / w:.2f} frames/s)", flush=True)
        out = work / "batch"
        w = emse3("batch", manifest, "--out", out, "--overwrite", "--workers", a.workers, *th)
        cpus.append(LAST_CPU[0] / cpu_single)
        singles.append(n_frames / t_single)
        batches.append(n_frames / w)
        ratios.append(batches[-1] / singles[-1])
        task_wall = sum(json.loads((out / n / "report.json").read_text())["wall_s"]
                        for n in seqs)
        costs.append(w - task_wall / a.workers)
        same = all((work / f"single_{n}" / "poses.txt").read_bytes()
                   == (out / n / "poses.txt").read_bytes() for n in seqs)
        print(f"  single runs one after another: {n_frames} frames in {t_single:.1f} s = "
              f"{singles[-1]:.2f} frames/s ({cpu_single / t_single:.2f} cores busy)", flush=True)
        print(f"  emse3 batch --workers {a.workers}: {n_frames} frames in {w:.1f} s = "
              f"{batches[-1]:.2f} frames/s; ratio {ratios[-1]:.2f}; the runs' own passes "
              f"{task_wall:.1f} s (sum), so the batch cost {costs[-1]:.1f} s beyond them "
              f"(start-up, cluster, leaderboard, imbalance); CPU time {cpus[-1]:.2f}x the single "
              f"runs' ({LAST_CPU[0] / w:.2f} cores busy); poses equal to the single runs: "
              f"{same}", flush=True)
    target = " (target >= 1.8)" if a.workers == 2 and a.threads == 1 else ""
    print(f"batch throughput, medians of {a.rounds} rounds: single {statistics.median(singles):.2f}"
          f" frames/s, batch --workers {a.workers} {statistics.median(batches):.2f} frames/s, "
          f"ratio {statistics.median(ratios):.2f}{target} (rounds: "
          f"{', '.join(f'{r:.2f}' for r in ratios)}); the batch's cost beyond its runs "
          f"{statistics.median(costs):.1f} s, its CPU time {statistics.median(cpus):.2f}x the "
          f"single runs'; load average now {load()}", flush=True)


def chunk_part(a, work: Path) -> None:
    long = Path(a.long)
    mode = ["--fast"] if a.fast else []
    th = threads_args(a)
    print(f"chunks on {long} ({'fast' if a.fast else 'SIFT'}, "
          f"{'default threads' if not th else f'--threads {a.threads}'}): load average "
          f"{load()}", flush=True)
    seq_out, ch_out = work / "long_sequential", work / f"long_chunks{a.chunks}"
    ratios = []
    for rnd in range(a.rounds):
        w_seq = emse3("run", long, "--out", seq_out, "--overwrite", *mode, *th)
        cpu_seq = LAST_CPU[0]
        w_ch = emse3("run", long, "--out", ch_out, "--overwrite", "--chunks", a.chunks,
                     "--workers", a.chunks, *mode, *th)
        cpu_ch = LAST_CPU[0]
        ratios.append(w_ch / w_seq)
        print(f"  round {rnd + 1}: sequential {w_seq:.1f} s ({cpu_seq / w_seq:.2f} cores busy), "
              f"--chunks {a.chunks} {w_ch:.1f} s ({cpu_ch / w_ch:.2f} cores busy), ratio "
              f"{ratios[-1]:.2f}; load average {load()}", flush=True)
    r_seq = json.loads((seq_out / "report.json").read_text())
    r_ch = json.loads((ch_out / "report.json").read_text())
    g_seq, g_ch = r_seq.get("gt") or {}, r_ch.get("gt") or {}
    ep_s, ep_c = g_seq.get("end_point_error_m"), g_ch.get("end_point_error_m")
    if ep_s is not None and ep_c is not None:
        print(f"  end point: sequential {ep_s:.3f} m ({g_seq.get('end_point_error_pct'):.3f} %), "
              f"--chunks {a.chunks} {ep_c:.3f} m ({g_ch.get('end_point_error_pct'):.3f} %), "
              f"ratio {ep_c / max(ep_s, 1e-12):.2f}; seams {r_ch['chunks']['seams']}, chunk wall "
              f"{[round(x, 1) for x in r_ch['chunks']['chunk_wall_s']]} s", flush=True)
    target = " (target <= 0.6)" if a.chunks == 2 and a.threads == 1 else ""
    print(f"chunks: {r_seq['frames']} frames, wall ratio median of {a.rounds} rounds "
          f"{statistics.median(ratios):.2f}{target} (rounds: "
          f"{', '.join(f'{r:.2f}' for r in ratios)}); load average now {load()}", flush=True)


def _stamp(i: int) -> float:
    """A trivial task: the wall clock when it starts on the worker."""
    return time.time()


def overhead_part(a) -> None:
    """The scheduler's cost per task on emse3's own LocalCluster (module docstring, 3)."""
    from emse3_cli.cluster import dask_client
    print(f"scheduler overhead: emse3_cli.cluster.dask_client(workers={a.workers}), "
          f"{a.tasks} trivial tasks at once and 30 one at a time, {a.rounds} rounds; load "
          f"average {load()}", flush=True)
    t0 = time.perf_counter()
    with dask_client(None, a.workers) as client:
        t_up = time.perf_counter() - t0
        client.submit(_stamp, -1, pure=False).result()
        per_task, to_start, to_result = [], [], []
        for rnd in range(a.rounds):
            t = time.perf_counter()
            client.gather(client.map(_stamp, range(a.tasks), pure=False))
            per_task.append((time.perf_counter() - t) / a.tasks)
            for i in range(30):
                t_sub = time.time()
                started = client.submit(_stamp, i, pure=False).result()
                to_result.append(time.time() - t_sub)
                to_start.append(started - t_sub)
    print(f"  LocalCluster of {a.workers} workers up in {t_up:.2f} s; {a.tasks} trivial tasks "
          f"at once: {1e3 * statistics.median(per_task):.2f} ms of wall per task (median of "
          f"{a.rounds}; {1 / statistics.median(per_task):.0f} tasks/s); one at a time: "
          f"submit to start {1e3 * statistics.median(to_start):.2f} ms, submit to result "
          f"{1e3 * statistics.median(to_result):.2f} ms (medians of {len(to_start)}); load "
          f"average now {load()}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", default="/tmp/emse3_bench_batch")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--fast", action="store_true", help="fast mode (KLT) everywhere")
    ap.add_argument("--render-frames", type=int, default=60)
    ap.add_argument("--threads", type=int, default=1,
                    help="every run's --threads (0: leave it out, the default threads)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--long", default=None, help="a sequence for the chunks part")
    ap.add_argument("--chunks", type=int, default=2)
    ap.add_argument("--skip-batch", action="store_true")
    ap.add_argument("--overhead", action="store_true", help="the scheduler part")
    ap.add_argument("--tasks", type=int, default=400)
    a = ap.parse_args()
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    print(f"emse3 bench_batch on {os.cpu_count()} cores; load average {load()}", flush=True)
    try:
        auto = Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        auto = False
    if auto:    # the kernel shares the cores between sessions first, then within one
        print("note: the kernel's autogroup scheduling is on: with other sessions busy, this "
              "session's processes share one session's part of the cores, however many there "
              "are, so a batch's wall gain shows only on an otherwise quiet machine ('cores "
              "busy' says what each command got)", flush=True)
    if not a.skip_batch:
        batch_part(a, work)
    if a.long:
        chunk_part(a, work)
    if a.overhead:
        overhead_part(a)


if __name__ == "__main__":
    main()

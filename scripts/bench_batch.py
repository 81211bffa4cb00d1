#!/usr/bin/env python
"""What ``emse3 batch`` and ``--chunks`` buy on this machine (issue 12's figures).

Two measurements, each whole commands as subprocesses (start-up, cluster start, files and
figures included), back to back in one script so they share the machine's load:

1. **Batch throughput**: the shared clips (KITTI 06, KITTI raw 0001, EuRoC V1_01, from
   ``../shared/data``) plus two rendered ones (``emse3 render --frames N`` with seeds 0 and 1,
   made once in the work folder). First ``emse3 run`` on each, one after the other (what one
   machine does without batch), then ``emse3 batch`` of the same sequences on a LocalCluster of
   ``--workers`` (default 2). Prints frames per wall second of both and the ratio (target >= 1.3),
   and checks that every batch folder's poses.txt equals its single run's.
2. **Chunks** (``--long DIR``, a rendered sequence of >= 1000 frames, e.g. ``emse3 render
   --preset long --frames 1000 --out DIR``): ``emse3 run DIR`` against ``emse3 run DIR --chunks
   K --workers K``: wall times and their ratio (target <= 0.6), and the end-point errors of both
   and their ratio (target <= 1.1), with the KITTI devkit t_err of both.

The load average at the start and end of each part is printed: on a shared machine the wall
times move with it; the ratios of runs made back to back move less.

Usage::

    python scripts/bench_batch.py [--work /tmp/emse3_bench_batch] [--workers 2] [--fast]
        [--render-frames 60] [--rounds 1] [--long DIR] [--chunks 2] [--skip-batch]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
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


def emse3(*args) -> float:
    """Run ``emse3 ARGS``; its wall time, s (a non-zero exit is an error, with its stderr).
    Its CPU time goes to LAST_CPU: less sensitive to the machine's other load."""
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
    manifest = work / "manifest.yaml"
    lines = ["emse3_batch: 1", f"defaults: {{fast: {str(a.fast).lower()}}}", "sequences:"]
    lines += [f"  - {{name: {n}, path: '{p}'}}" for n, p in seqs.items()]
    manifest.write_text("\n".join(lines) + "\n")
    mode = ["--fast"] if a.fast else []
    singles, batches = [], []
    for rnd in range(a.rounds):
        print(f"round {rnd + 1}: load average {load()}", flush=True)
        t_single, n_frames = 0.0, 0
        for n, p in seqs.items():
            out = work / f"single_{n}"
            w = emse3("run", p, "--out", out, "--overwrite", *mode)
            f = frames_of(out)
            t_single += w
            n_frames += f
            print(f"  emse3 run {n}: {f} frames in {w:.1f} s ({f / w:.2f} frames/s)", flush=True)
        out = work / "batch"
        w = emse3("batch", manifest, "--out", out, "--overwrite", "--workers", a.workers)
        singles.append(n_frames / t_single)
        batches.append(n_frames / w)
        same = all((work / f"single_{n}" / "poses.txt").read_bytes()
                   == (out / n / "poses.txt").read_bytes() for n in seqs)
        print(f"  single runs one after another: {n_frames} frames in {t_single:.1f} s = "
              f"{singles[-1]:.2f} frames/s", flush=True)
        print(f"  emse3 batch --workers {a.workers}: {n_frames} frames in {w:.1f} s = "
              f"{batches[-1]:.2f} frames/s; ratio {batches[-1] / singles[-1]:.2f}; poses equal "
              f"to the single runs: {same}", flush=True)
    print(f"batch throughput ({'fast' if a.fast else 'SIFT'}, {len(seqs)} sequences, medians of "
          f"{a.rounds}): single {statistics.median(singles):.2f} frames/s, batch "
          f"{statistics.median(batches):.2f} frames/s, ratio "
          f"{statistics.median(batches) / statistics.median(singles):.2f} (target >= 1.3); "
          f"load average now {load()}", flush=True)


def chunk_part(a, work: Path) -> None:
    long = Path(a.long)
    mode = ["--fast"] if a.fast else []
    print(f"chunks on {long} ({'fast' if a.fast else 'SIFT'}): load average {load()}", flush=True)
    seq_out, ch_out = work / "long_sequential", work / f"long_chunks{a.chunks}"
    w_seq = emse3("run", long, "--out", seq_out, "--overwrite", *mode)
    cpu_seq = LAST_CPU[0]
    w_ch = emse3("run", long, "--out", ch_out, "--overwrite", "--chunks", a.chunks,
                 "--workers", a.chunks, *mode)
    cpu_ch = LAST_CPU[0]
    r_seq = json.loads((seq_out / "report.json").read_text())
    r_ch = json.loads((ch_out / "report.json").read_text())
    g_seq, g_ch = r_seq["gt"] or {}, r_ch["gt"] or {}
    ep_s, ep_c = g_seq.get("end_point_error_m"), g_ch.get("end_point_error_m")
    print(f"  sequential: {r_seq['frames']} frames, {w_seq:.1f} s, end point {ep_s:.3f} m "
          f"({g_seq.get('end_point_error_pct'):.3f} %), t_err {g_seq.get('kitti_t_err_pct')} %, "
          f"r_err {g_seq.get('kitti_r_err_deg_per_100m')} deg/100m", flush=True)
    print(f"  --chunks {a.chunks}: {w_ch:.1f} s, end point {ep_c:.3f} m "
          f"({g_ch.get('end_point_error_pct'):.3f} %), t_err {g_ch.get('kitti_t_err_pct')} %, "
          f"r_err {g_ch.get('kitti_r_err_deg_per_100m')} deg/100m; seams "
          f"{r_ch['chunks']['seams']}, chunk wall {r_ch['chunks']['chunk_wall_s']}", flush=True)
    print(f"  CPU time (user + sys, with the cluster's processes): sequential {cpu_seq:.1f} s, "
          f"chunked {cpu_ch:.1f} s; wall x cores / CPU: sequential used "
          f"{cpu_seq / w_seq:.2f} cores, chunked {cpu_ch / w_ch:.2f}", flush=True)
    print(f"chunks: wall ratio {w_ch / w_seq:.2f} (target <= 0.6), end-point ratio "
          f"{ep_c / ep_s:.2f} (target <= 1.1); load average now {load()}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", default="/tmp/emse3_bench_batch")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--fast", action="store_true", help="fast mode (KLT) everywhere")
    ap.add_argument("--render-frames", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--long", default=None, help="a rendered sequence of >= 1000 frames")
    ap.add_argument("--chunks", type=int, default=2)
    ap.add_argument("--skip-batch", action="store_true")
    a = ap.parse_args()
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    print(f"emse3 bench_batch on {os.cpu_count()} cores; load average {load()}", flush=True)
    if not a.skip_batch:
        batch_part(a, work)
    if a.long:
        chunk_part(a, work)


if __name__ == "__main__":
    main()

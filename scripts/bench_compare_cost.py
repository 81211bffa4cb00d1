#!/usr/bin/env python
"""What ``emse3 compare`` (five selectors, one shared pass) costs against one ``emse3 run``.

Runs ``emse3 run`` and ``emse3 compare`` back to back on the same sequence, as the user would
(whole commands, start-up, files and figures included), ``--rounds`` times alternating, and
prints both wall times, their medians and the ratio compare / run (issue 9's target: at most
1.6x), and the ratio of their CPU times (user + sys; less sensitive to other load on the machine).

The sequence: ``--sequence DIR``; default the KITTI odometry 06 clip under
``../shared/data/kitti_odometry`` when present, else the rendered demo loop
(``emse3 render --out DIR/render``, made once in the work folder). ``--frames N`` uses the
first N frames (a generic-layout folder of symlinks, with the ground truth cut to match).

Usage::

    python scripts/bench_compare_cost.py [--sequence DIR] [--frames N] [--rounds 1]
                                         [--work /tmp/emse3_bench_compare] [--fast]
"""
from __future__ import annotations

import argparse
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
KITTI06 = REPO.parent / "shared" / "data" / "kitti_odometry" / "sequences" / "06"
SELECTORS = "em-refine,em,ransac,ransac-refine,pnp"


def emse3(*args: str) -> tuple[float, float]:
    """Run ``emse3 ARGS`` (this interpreter's package); (wall time, CPU time user + sys) in s.
    The CPU time is less sensitive to other load on the machine than the wall time."""
    exe = Path(sys.executable).parent / "emse3"     # the console script beside this python
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([str(exe) if exe.is_file() else "emse3", *args], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def clip(src: Path, n: int, work: Path) -> tuple[Path, list[str]]:
    """A generic-layout folder with the first n frames of ``src`` (KITTI odometry or generic);
    returns it and the extra arguments (--gt) it needs."""
    dst = work / f"clip{n}"
    shutil.rmtree(dst, ignore_errors=True)
    kitti = (src / "image_0").is_dir()
    sides = (("left", "image_0"), ("right", "image_1")) if kitti else (("left", "left"),
                                                                       ("right", "right"))
    for side, name in sides:
        (dst / side).mkdir(parents=True)
        for f in sorted((src / name).iterdir())[:n]:
            (dst / side / f.name).symlink_to(f)
    extra: list[str] = []
    if kitti:
        (dst / "calib.yaml").write_text((REPO / "configs" / "calib_kitti_04-12.yaml").read_text())
        gt = src.parents[1] / "poses" / f"{src.name}.txt"
    else:
        (dst / "calib.yaml").write_text((src / "calib.yaml").read_text())
        gt = src / "groundtruth_kitti.txt"
    if gt.is_file():
        (work / "gt_clip.txt").write_text("".join(gt.read_text().splitlines(True)[:n]))
        extra = ["--gt", str(work / "gt_clip.txt")]
    return dst, extra


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sequence", default=None)
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--work", default="/tmp/emse3_bench_compare")
    ap.add_argument("--fast", action="store_true")
    a = ap.parse_args()
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    if a.sequence is not None:
        seq = Path(a.sequence)
    elif (KITTI06 / "image_0").is_dir():
        seq = KITTI06
    else:
        seq = work / "render"
        if not (seq / "calib.yaml").is_file():
            print(f"rendering the demo loop into {seq} ...", flush=True)
            emse3("render", "--out", str(seq), "--overwrite")
    extra: list[str] = []
    if a.frames is not None:
        seq, extra = clip(seq, a.frames, work)
    n = len(list((seq / ("image_0" if (seq / "image_0").is_dir() else "left")).iterdir()))
    fast = ["--fast"] if a.fast else []
    runs, cmps, cpu = [], [], []
    for r in range(a.rounds):
        t_run, c_run = emse3("run", str(seq), *extra, *fast, "--out", str(work / "run"), "--overwrite",
                      "--allow-bridged")
        t_cmp, c_cmp = emse3("compare", str(seq), *extra, *fast, "--selectors", SELECTORS, "--out",
                      str(work / "compare"), "--overwrite", "--allow-bridged")
        runs.append(t_run)
        cmps.append(t_cmp)
        cpu.append(c_cmp / c_run)
        print(f"round {r + 1}: run {t_run:.1f} s, compare (5 selectors) {t_cmp:.1f} s, "
              f"ratio {t_cmp / t_run:.2f} (CPU time {c_run:.1f} s vs {c_cmp:.1f} s, ratio "
              f"{c_cmp / c_run:.2f})", flush=True)
    mr, mc = statistics.median(runs), statistics.median(cmps)
    print(f"{seq} ({n} frames{', fast' if a.fast else ''}): emse3 run {mr:.1f} s, emse3 compare "
          f"{mc:.1f} s (median of {a.rounds}); ratio {mc / mr:.2f} (target <= 1.6); CPU-time "
          f"ratio {statistics.median(cpu):.2f} (median)")


if __name__ == "__main__":
    main()

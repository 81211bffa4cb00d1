#!/usr/bin/env python
"""Is ``emse3 run BAG`` flat in memory? Peak RSS of the whole command against the bag's length.

Writes bags of N stereo frames (``--frames 200 1000`` by default) with rosbags' own writer
(ROS 1, or ROS 2 sqlite3 / mcap with ``--writer``) from the first frames of the rendered demo loop
downscaled to 320x240 (mono8 with CameraInfo; frames played forwards and backwards so that any N
keeps moving), runs ``emse3 run BAG --fast`` on each in its own process and reads its peak
resident set size (``ru_maxrss`` of that child, via ``os.wait4``). A streaming reader keeps the
peak nearly the same at every N; a reader that loaded the frames would grow by N x 2 x 77 kB
(154 MB at 1000 frames), beside which the run's own per-frame records (the pose, covariances and
timings of each frame, a few kB) are small.

Usage::

    python scripts/bench_bag_memory.py [--frames 200 1000] [--writer ros1|sqlite3|mcap]
                                       [--work /tmp/emse3_bench_bag] [--sift]
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import cv2

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

SOURCE_FRAMES = 24          # rendered frames the bags are made from
SCALE = 0.5                 # 640x480 -> 320x240


def source_frames(work: Path):
    """(left, right) lists of 320x240 uint8 frames and their rectified calibration dict."""
    from dataclasses import replace

    import yaml

    from emse3_cli.io.open import open_sequence
    from emse3_cli.render import preset, render_sequence
    clip = work / "render"
    if not (clip / "calib.yaml").is_file():
        render_sequence(replace(preset("demo"), frames=SOURCE_FRAMES), clip, workers=2)
    seq = open_sequence(clip)
    small = [[cv2.resize(img, None, fx=SCALE, fy=SCALE, interpolation=cv2.INTER_AREA)
              for img in seq.load(k)] for k in range(len(seq))]
    cal = yaml.safe_load((clip / "calib.yaml").read_text())
    # pixel centres: x_small = (x + 0.5) * s - 0.5
    cal = {"f": cal["f"] * SCALE, "cx": (cal["cx"] + 0.5) * SCALE - 0.5,
           "cy": (cal["cy"] + 0.5) * SCALE - 0.5, "baseline": cal["baseline"]}
    return [p[0] for p in small], [p[1] for p in small], cal


def ping_pong(n: int, m: int) -> list[int]:
    """Indices 0..m-1..0..m-1.. of length n (a motion that goes on for any n)."""
    cycle = list(range(m)) + list(range(m - 2, 0, -1))
    return [cycle[k % len(cycle)] for k in range(n)]


def peak_rss_mb(cmd: list[str]) -> tuple[float, float, int]:
    """(peak RSS MB, wall s, exit code) of one command in its own process."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _pid, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    err = proc.stderr.read().decode(errors="replace")
    code = os.waitstatus_to_exitcode(status)
    if code != 0:
        print(err[-2000:], file=sys.stderr)
    return ru.ru_maxrss / 1024.0, wall, code


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[200, 1000])
    ap.add_argument("--writer", choices=["ros1", "sqlite3", "mcap"], default="ros1")
    ap.add_argument("--work", type=Path, default=Path("/tmp/emse3_bench_bag"))
    ap.add_argument("--sift", action="store_true", help="SIFT instead of --fast (KLT)")
    ap.add_argument("--also-folder", action="store_true",
                    help="also run the same frames as a generic left/right PNG folder (what the "
                         "run itself costs per frame, without a bag)")
    args = ap.parse_args()
    from bagtools import camera_infos, write_bag
    args.work.mkdir(parents=True, exist_ok=True)
    left, right, cal = source_frames(args.work)
    infos = camera_infos(cal)
    exe = str(Path(sys.executable).parent / "emse3")
    rows = []
    for n in args.frames:
        idx = ping_pong(n, len(left))
        bag = args.work / (f"bag_{n}" + (".bag" if args.writer == "ros1" else ""))
        if bag.exists():
            shutil.rmtree(bag) if bag.is_dir() else bag.unlink()
        stamps = [10**18 + k * 10**8 for k in range(n)]
        write_bag(bag, [left[i] for i in idx], [right[i] for i in idx], stamps,
                  writer=args.writer, infos=infos, size=(left[0].shape[1], left[0].shape[0]))
        size_mb = sum(f.stat().st_size for f in ([bag] if bag.is_file() else bag.iterdir())) / 1e6
        out = args.work / f"run_{n}"
        shutil.rmtree(out, ignore_errors=True)
        cmd = [exe, "run", str(bag), "--out", str(out)] + ([] if args.sift else ["--fast"])
        rss, wall, code = peak_rss_mb(cmd)
        rows.append((n, size_mb, rss, wall, code))
        print(f"{n:6d} frames  bag {size_mb:7.1f} MB  peak RSS {rss:7.1f} MB  "
              f"{wall:6.1f} s  exit {code}", flush=True)
        if args.also_folder:
            import yaml
            folder = args.work / f"folder_{n}"
            shutil.rmtree(folder, ignore_errors=True)
            for side, imgs in (("left", left), ("right", right)):
                (folder / side).mkdir(parents=True)
                for k, i in enumerate(idx):
                    cv2.imwrite(str(folder / side / f"{k:06d}.png"), imgs[i])
            h, w = left[0].shape
            (folder / "calib.yaml").write_text(yaml.safe_dump(dict(cal, width=w, height=h,
                                                                   rate_hz=10.0)))
            fout = args.work / f"run_folder_{n}"
            shutil.rmtree(fout, ignore_errors=True)
            frss, fwall, fcode = peak_rss_mb([exe, "run", str(folder), "--out", str(fout)]
                                             + ([] if args.sift else ["--fast"]))
            print(f"{n:6d} frames  folder           peak RSS {frss:7.1f} MB  {fwall:6.1f} s  "
                  f"exit {fcode}", flush=True)
    if len(rows) >= 2:
        (n0, s0, r0, *_), (n1, s1, r1, *_) = rows[0], rows[-1]
        print(f"peak RSS grows {r1 - r0:+.1f} MB from {n0} to {n1} frames "
              f"({1e3 * (r1 - r0) / (n1 - n0):.1f} kB a frame) while the bag grows "
              f"{s1 - s0:.1f} MB ({1e3 * (s1 - s0) / (n1 - n0):.1f} kB a frame)")
    return 0 if all(r[-1] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python
"""Benchmark the feature matcher (pipeline stage 1) on the KITTI 06 clip: SIFT, ORB and KLT modes.

Prints the median wall time per stage (detect, stereo, subpixel, covariance, temporal, total per
frame) in ms over the clip's frames, the matcher-only frame rate and the median match counts.
The first frame of each mode is a warm-up and is left out of the medians. In the KLT mode
(tracked corners) "detect" is goodFeaturesToTrack + cornerSubPix, "stereo" the LK left-right
tracks with their row refinement, and "temporal" the LK tracks t-1 -> t with the stereo
observation of each tracked point at t.

Usage::

    python scripts/bench_matcher.py [--data ../shared/data] [--frames 51] [--threads 2]
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import cv2

from emse3_cli.io.open import open_sequence
from emse3_cli.features import MatcherConfig, extract_frame, match_frames
from emse3_cli.types import StereoCalib

REPO = Path(__file__).resolve().parents[1]
STAGES = ("detect", "stereo", "subpixel", "covariance", "temporal", "total")


def bench(images, calib: StereoCalib, cfg: MatcherConfig) -> tuple[dict, dict]:
    times: dict[str, list[float]] = {k: [] for k in STAGES}
    counts: dict[str, list[int]] = {"stereo": [], "quads": []}
    prev = None
    for k, (left, right) in enumerate(images):
        t0 = time.perf_counter()
        curr = extract_frame(left, right, calib, cfg)
        t1 = time.perf_counter()
        if prev is not None:
            m = match_frames(prev, curr, cfg)
            t2 = time.perf_counter()
            if k >= 2:                                   # frame 0 and 1: warm-up
                for s in ("detect", "stereo", "subpixel", "covariance"):
                    times[s].append(curr.timings_ms[s])
                times["temporal"].append((t2 - t1) * 1e3)
                times["total"].append((t2 - t0) * 1e3)
                counts["stereo"].append(len(curr))
                counts["quads"].append(len(m))
        prev = curr
    return ({k: statistics.median(v) for k, v in times.items() if v},
            {k: statistics.median(v) for k, v in counts.items() if v})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--frames", type=int, default=51, help="number of frames of the clip to use")
    ap.add_argument("--threads", type=int, default=2, help="cv2.setNumThreads")
    ap.add_argument("--modes", default="sift,orb,klt", help="comma-separated detectors")
    args = ap.parse_args()
    cv2.setNumThreads(args.threads)
    seq = args.data / "kitti_odometry" / "sequences" / "06"
    names = sorted((seq / "image_0").glob("*.png"))[: args.frames]
    images = [(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE),
               cv2.imread(str(seq / "image_1" / p.name), cv2.IMREAD_GRAYSCALE)) for p in names]
    calib = open_sequence(seq).calib  # the project's own KITTI loader
    print(f"KITTI 06, {len(images)} frames {calib.width}x{calib.height}, "
          f"cv2 {cv2.__version__}, {cv2.getNumThreads()} threads; median ms per frame")
    print(f"{'mode':6s}" + "".join(f"{s:>11s}" for s in STAGES) + f"{'fps':>8s}"
          f"{'stereo':>8s}{'quads':>7s}")
    for mode in args.modes.split(","):
        med, cnt = bench(images, calib, MatcherConfig(detector=mode.strip()))
        print(f"{mode:6s}" + "".join(f"{med[s]:11.1f}" for s in STAGES)
              + f"{1e3 / med['total']:8.1f}{cnt['stereo']:8.0f}{cnt['quads']:7.0f}")


if __name__ == "__main__":
    main()

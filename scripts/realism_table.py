#!/usr/bin/env python
"""How real a sequence looks to the front end: medians of ``frames.csv``'s per-frame statistics
of an ``emse3 run`` folder and the share of landmarks beyond N stereo baselines.

For each pair ``SEQUENCE RUN_DIR`` prints the medians over frames 1.. of stereo_matches,
landmarks, inliers, inlier share (inliers / landmarks per frame), stereo_dy_px and
stereo_dy_spread_px (read from RUN_DIR/frames.csv), and the share of landmarks (the quad
matches of the pipeline's matcher, configs/run.yaml's defaults) whose previous-frame disparity
puts them beyond ``--baselines`` (default 40) baselines (disparity < f / N, the written
calibration), pooled over the frames. With ``--reference`` the first pair is the reference and
each other row says how far each figure is from it (%).

Usage::

    python scripts/realism_table.py SEQ1 RUN1 [SEQ2 RUN2 ...] [--baselines 40] [--every 1]
"""
from __future__ import annotations

import argparse
import csv

import numpy as np

from emse3_cli.features import extract_frame, match_frames
from emse3_cli.io.open import open_sequence
from emse3_cli.pipeline.config import RunConfig

COLS = ("stereo_matches", "landmarks", "inliers", "inlier_share", "stereo_dy_px",
        "stereo_dy_spread_px", "far_share")


def run_medians(run_dir: str) -> dict:
    rows = list(csv.DictReader(open(f"{run_dir}/frames.csv")))[1:]

    def med(c):
        v = [float(r[c]) for r in rows if r[c] not in ("", "nan")]
        return float(np.median(v)) if v else float("nan")

    out = {c: med(c) for c in COLS[:3] + COLS[4:6]}
    out["inlier_share"] = float(np.median([float(r["inliers"]) / float(r["landmarks"])
                                           for r in rows if float(r["landmarks"]) > 0]))
    return out


def far_share(seq_path: str, n_baselines: float, every: int, frames: int | None) -> float:
    seq = open_sequence(seq_path)
    c, mc = seq.calib, RunConfig().matcher
    d_far = c.f / n_baselines
    n = len(seq) if frames is None else min(frames, len(seq))
    far = total = 0
    for k in range(0, n - 1, every):
        a = extract_frame(*seq.load(k), c, mc)
        b = extract_frame(*seq.load(k + 1), c, mc)
        m = match_frames(a, b, mc)
        d = m.prev[:, 0] - m.prev[:, 2]
        far += int(np.sum(d < d_far))
        total += len(d)
    return far / max(total, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pairs", nargs="+", help="SEQUENCE RUN_DIR pairs")
    ap.add_argument("--baselines", type=float, default=40.0)
    ap.add_argument("--every", type=int, default=1, help="far share: every k-th frame pair")
    ap.add_argument("--frames", type=int, default=None, help="far share: first N frames")
    ap.add_argument("--reference", action="store_true", help="the first pair is the reference")
    a = ap.parse_args()
    if len(a.pairs) % 2:
        raise SystemExit("give SEQUENCE RUN_DIR pairs")
    rows = []
    for seq, run in zip(a.pairs[::2], a.pairs[1::2]):
        r = run_medians(run)
        r["far_share"] = far_share(seq, a.baselines, a.every, a.frames)
        rows.append((run, r))
    print("| run | " + " | ".join(COLS) + " |")
    print("|---" * (len(COLS) + 1) + "|")
    ref = rows[0][1] if a.reference else None
    for run, r in rows:
        cells = []
        for c in COLS:
            s = f"{r[c]:.3g}"
            if ref is not None and run != rows[0][0] and ref[c]:
                s += f" ({100 * (r[c] / ref[c] - 1):+.0f} %)"
            cells.append(s)
        print(f"| {run} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()

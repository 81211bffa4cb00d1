#!/usr/bin/env python
"""How far a sequence's ground-truth rotation agrees with its distant points, frame by frame.

A point at depth Z moves in the image by the camera's rotation (independent of Z) plus its
translation divided by Z; for points beyond ``--min-baselines`` baselines (default 80) the
translation term is below ~1/80 px per centimetre of translation error, so the median image
shift between where the ground-truth motion puts such points and where the matcher finds them
is, to first order, the ground truth's own rotation error in that frame: du/f (yaw, rad) and
dv/f (pitch, rad). No estimator is involved: the matches are the pipeline's matcher's
(configs/run.yaml), the points are triangulated with the disparity offset given.

Prints per frame the number of distant points and the implied yaw / pitch error of the ground
truth (deg), and their sums over the sequence and over windows.

Usage::

    python scripts/gt_far_point_check.py SEQUENCE [--offset PX] [--min-baselines N] [--window K]
"""
from __future__ import annotations

import argparse

import numpy as np

from emse3_cli.features import extract_frame, match_frames
from emse3_cli.io.open import open_sequence
from emse3_cli.pipeline.config import RunConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sequence")
    ap.add_argument("--offset", type=float, default=0.0, help="disparity offset, px")
    ap.add_argument("--min-baselines", type=float, default=80.0)
    ap.add_argument("--window", type=int, default=10)
    args = ap.parse_args()
    seq = open_sequence(args.sequence)
    if seq.gt_poses is None:
        raise SystemExit(f"{args.sequence}: no ground truth")
    c, gt, mc = seq.calib, seq.gt_poses, RunConfig().matcher
    d_max = c.f / args.min_baselines
    rows = []
    prev = None
    for k in range(len(seq)):
        f = extract_frame(*seq.load(k), c, mc)
        if prev is not None:
            m = match_frames(prev, f, mc)
            p, q = m.prev, m.curr
            d = p[:, 0] - p[:, 2] + args.offset
            far = (d > 0.5) & (d < d_max) & (q[:, 0] - q[:, 2] + args.offset < d_max)
            if far.sum() >= 5:
                Z = c.f * c.baseline / d[far]
                X = np.stack([(p[far, 0] - c.cx) * Z / c.f, (p[far, 1] - c.cy) * Z / c.f, Z], 1)
                T = np.linalg.inv(np.linalg.inv(gt[k - 1]) @ gt[k])     # T_curr_prev
                Xc = X @ T[:3, :3].T + T[:3, 3]
                du = q[far, 0] - (c.f * Xc[:, 0] / Xc[:, 2] + c.cx)
                dv = q[far, 1] - (c.f * Xc[:, 1] / Xc[:, 2] + c.cy)
                # a camera turning right by +yaw (about y, down) moves far points left (du < 0):
                # the ground truth lacks -du/f of yaw
                rows.append((k, int(far.sum()), -np.degrees(np.median(du) / c.f),
                             np.degrees(np.median(dv) / c.f)))
            else:
                rows.append((k, int(far.sum()), np.nan, np.nan))
        prev = f
    a = np.array(rows, float)
    print(f"# {seq.name}: {len(seq)} frames, points beyond {args.min_baselines:g} baselines "
          f"(disparity < {d_max:.1f} px), offset {args.offset:+.2f} px")
    print("# frame  n_far  yaw_missing_deg  pitch_missing_deg  (ground truth + this = images)")
    for k, n, y, p in a:
        print(f"{int(k):6d} {int(n):6d} {y:+16.4f} {p:+18.4f}")
    ok = np.isfinite(a[:, 2])
    print(f"# sum over {ok.sum()} frames: yaw {np.nansum(a[:, 2]):+.3f} deg, pitch "
          f"{np.nansum(a[:, 3]):+.3f} deg")
    for s in range(0, len(a), args.window):
        w = slice(s, s + args.window)
        print(f"#   frames {int(a[w][0, 0]):4d}-{int(a[w][-1, 0]):4d}: yaw {np.nansum(a[w, 2]):+.3f} "
              f"deg, pitch {np.nansum(a[w, 3]):+.3f} deg, median |yaw| per frame "
              f"{np.nanmedian(np.abs(a[w, 2])):.4f}")


if __name__ == "__main__":
    main()

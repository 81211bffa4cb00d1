#!/usr/bin/env python
"""Are the per-frame covariances honest on real data, when the ground truth itself is noisy?

Two `emse3 run` folders of the same sequence from independent evidence (the SIFT and the KLT
front end) are compared with each other and with the sequence's ground truth
(:func:`emse3_cli.metrics.motion.error_split`): per axis, each run's rms error against the ground
truth, the rms of their difference beside the rms that their covariances predict for it, and
the part of the error both runs share (the ground truth's own frame-to-frame error, plus any
error common to both front ends). The NEES of the difference needs no ground truth: 6 for
honest covariances of independent estimates, less when their errors correlate.

Usage::

    emse3 run SEQ --out runs/sift
    emse3 run SEQ --fast --out runs/klt
    python scripts/gt_consistency_check.py SEQ runs/sift runs/klt [--from-frame 12]
"""
from __future__ import annotations

import argparse

import numpy as np

from emse3_cli.errors import UserError
from emse3_cli.metrics.motion import error_split
from emse3_cli.io.run_folder import read_run_folder
from emse3_cli.io.open import open_sequence

AXES = ("tx", "ty", "tz", "rx", "ry", "rz")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sequence")
    ap.add_argument("run_a")
    ap.add_argument("run_b")
    ap.add_argument("--from-frame", type=int, default=0,
                    help="only motions between frames >= this one (KITTI 06: 12, where its "
                         "ground truth stops being interpolated)")
    args = ap.parse_args()
    try:
        seq = open_sequence(args.sequence)
        a, b = read_run_folder(args.run_a), read_run_folder(args.run_b)
    except UserError as e:                       # a wrong path: one line, no traceback
        raise SystemExit(f"gt_consistency_check: error: {e}") from None
    if seq.gt_poses is None:
        raise SystemExit(f"{args.sequence}: no ground truth (give a sequence with one)")
    if not len(a.poses) == len(b.poses) == len(seq.gt_poses):
        raise SystemExit(f"{args.run_a}, {args.run_b} and {args.sequence}: {len(a.poses)}, "
                         f"{len(b.poses)} and {len(seq.gt_poses)} frames (run both on the whole "
                         "sequence)")
    try:
        r = error_split(seq.gt_poses, a.poses, b.poses, a.motion_covs, b.motion_covs,
                        args.from_frame)
    except ValueError as e:
        raise SystemExit(f"gt_consistency_check: error: {e} (lower --from-frame)") from None
    print(f"# {seq.name}: {r['motions']} motions from frame {args.from_frame}; "
          f"A = {args.run_a}, B = {args.run_b}")
    print(f"# {'axis':4s} {'A-GT rms':>10s} {'B-GT rms':>10s} {'A-B rms':>10s} "
          f"{'A-B sigma':>10s} {'common':>10s} {'corr':>6s}   (mm; deg)")
    for i, ax in enumerate(AXES):
        u = 1e3 if i < 3 else np.degrees(1.0)
        print(f"  {ax:4s} {u * r['rms_a'][i]:10.4f} {u * r['rms_b'][i]:10.4f} "
              f"{u * r['rms_diff'][i]:10.4f} {u * r['sigma_diff'][i]:10.4f} "
              f"{u * r['common'][i]:10.4f} {r['corr'][i]:+6.2f}")
    print(f"# NEES (6 dof; 6 = honest): A-B against C_A + C_B mean {r['nees_diff_mean']:.2f} "
          f"(median {r['nees_diff_median']:.2f}); A against GT {r['nees_a_mean']:.1f}, "
          f"B against GT {r['nees_b_mean']:.1f}")


if __name__ == "__main__":
    main()

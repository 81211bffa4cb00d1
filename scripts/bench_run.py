#!/usr/bin/env python
"""Benchmark ``emse3 run`` (the whole pipeline) on the KITTI 06 clip, SIFT and KLT (fast) modes.

The modes are the shipped configurations: ``configs/run.yaml`` (SIFT) and
``configs/run_fast.yaml`` (KLT tracked corners, ``--fast``). For each mode prints the median per-stage time
(ms per frame: load, extract, match, landmarks, hypotheses, select, total), the median frame rate (1000 / median total ms), the wall-clock frame
rate of the run, the end-point error against the ground truth (m and % of the distance
travelled) and the self-calibrated disparity offset. ``--selectors`` adds runs with other
selectors (e.g. ``pnp``) on the same matches. Frame 0 (no motion) is left out of the medians.

Usage::

    python scripts/bench_run.py [--data ../shared/data] [--frames 51] [--selectors em-refine,pnp]
                                [--no-offset] [--threads 2]
"""
from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from emse3_cli.config import load_yaml
from emse3_cli.metrics.evaluate import evaluate
from emse3_cli.io.open import open_sequence
from emse3_cli.pipeline import STAGES, run_sequence
from emse3_cli.pipeline.config import RunConfig

REPO = Path(__file__).resolve().parents[1]


class _Head:
    """The first n frames of a sequence."""

    def __init__(self, seq, n):
        self.seq, self.n = seq, n
        self.calib, self.timestamps = seq.calib, seq.timestamps[:n]

    def __len__(self):
        return self.n

    def load(self, i):
        return self.seq.load(i)


def bench(seq, cfg: RunConfig, n: int) -> dict:
    res = run_sequence(_Head(seq, n), cfg)
    fr = res.frames[1:]
    med = {s: float(np.median([f.timings_ms[s] for f in fr])) for s in STAGES + ("total",)}
    ev = evaluate(seq.gt_poses[:n], res.poses)
    return {"detector": cfg.matcher.detector, "selector": cfg.selector,
            "offset_estimated": cfg.estimate_disparity_offset,
            "median_fps": 1e3 / med["total"], "wall_fps": res.fps, "median_ms": med,
            "end_point_error_m": ev["end_point_error_m"],
            "end_point_error_pct": ev["end_point_error_pct"],
            "est_distance_m": ev["est_distance_m"], "gt_distance_m": ev["gt_distance_m"],
            "disparity_offset_px": fr[-1].disparity_offset_px, "bridged": res.n_bridged}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data"))
    ap.add_argument("--frames", type=int, default=51)
    ap.add_argument("--selectors", default="em-refine,pnp")
    ap.add_argument("--no-offset", action="store_true", help="disable the offset self-calibration")
    ap.add_argument("--threads", type=int, default=2, help="cv2.setNumThreads")
    ap.add_argument("--json", default=None, help="also write the rows to this JSON file")
    a = ap.parse_args()
    cv2.setNumThreads(a.threads)
    seq = open_sequence(Path(a.data) / "kitti_odometry" / "sequences" / "06")
    n = min(a.frames, len(seq))
    rows = []
    print(f"KITTI 06, {n} frames; stage medians in ms per frame")
    hdr = ("detector", "selector", *STAGES, "total", "fps(med)", "fps(wall)", "EPE m", "EPE %",
           "offset px")
    print("  ".join(f"{h:>10s}" for h in hdr))
    modes = {"sift": load_yaml(RunConfig, REPO / "configs" / "run.yaml"),
             "klt": load_yaml(RunConfig, REPO / "configs" / "run_fast.yaml")}
    for det, base in modes.items():
        for sel in a.selectors.split(","):
            cfg = replace(base, selector=sel)
            if a.no_offset:
                cfg = replace(cfg, estimate_disparity_offset=False)
            r = bench(seq, cfg, n)
            rows.append(r)
            m = r["median_ms"]
            vals = [det, sel, *[f"{m[s]:.1f}" for s in STAGES + ("total",)],
                    f"{r['median_fps']:.2f}", f"{r['wall_fps']:.2f}",
                    f"{r['end_point_error_m']:.3f}", f"{r['end_point_error_pct']:.3f}",
                    f"{r['disparity_offset_px']:+.3f}"]
            print("  ".join(f"{v:>10s}" for v in vals), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()

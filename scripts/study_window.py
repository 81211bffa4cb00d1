"""The window (``--window K``, pipeline/window.py) against ``--window 0`` on one clip, one pass.

The window runs after the tracker and never feeds back into it, so one pass that keeps each
frame's inlier observations (the tracker's ``on_estimate`` hook) replayed through
:class:`WindowSmoother` gives exactly ``emse3 run --window K``'s poses; the observations are
cached (``--cache F``), so other window settings cost only the smoother. Figures on frames
FIRST..LAST re-based at FIRST (KITTI 00: 14, KITTI 06: 12, whose ground truth before that is
interpolated); without ground truth the path length.

    python scripts/study_window.py ../shared/data/kitti_odometry/sequences/00 --first 14 \
        --window 10 [--fast] [--scale 10] [--huber 1.345] [--solver incremental] [--cache F]
"""
from __future__ import annotations

import argparse
import pickle
import time
from pathlib import Path

import numpy as np

from emse3_cli.io.open import open_sequence
from emse3_cli.metrics.evaluate import evaluate
from emse3_cli.pipeline import load_run_config, run_trackers
from emse3_cli.pipeline.config import WindowConfig
from emse3_cli.pipeline.window import FrameObservations, WindowSmoother


def capture(seq_path: str, fast: bool) -> dict:
    seq = open_sequence(seq_path)
    obs: dict = {}

    def hook(i, k, est, hyps, lms, prior):
        obs[k] = FrameObservations.from_landmarks(lms, est.inliers)
    r = run_trackers(seq, [load_run_config(None, None, fast)], on_estimate=hook)[0]
    return dict(calib=seq.calib, gt=seq.gt_poses, poses=r.poses, obs=obs,
                motions=[f.motion for f in r.frames], covs=[f.motion_cov for f in r.frames])


def figures(d: dict, P: np.ndarray, first: int, last: int | None) -> str:
    if d["gt"] is None:
        return f"path {np.sum(np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1)):.3f} m"
    G = d["gt"][:len(P)]
    sl = slice(first, last)
    ev = evaluate(np.linalg.inv(G[first]) @ G[sl], np.linalg.inv(P[first]) @ P[sl])
    return (f"end {ev['end_point_error_pct']:.3f} % ({1e3 * ev['end_point_error_m']:.2f} mm), "
            f"RPE {1e3 * ev['rpe_trans_rmse_m']:.2f} mm / {ev['rpe_rot_rmse_deg']:.4f} deg")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sequence")
    ap.add_argument("--fast", action="store_true")
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--last", type=int, default=None)
    ap.add_argument("--window", type=int, default=10)
    ap.add_argument("--scale", type=float, default=WindowConfig.motion_sigma_scale)
    ap.add_argument("--huber", type=float, default=WindowConfig.huber_k)
    ap.add_argument("--solver", default=WindowConfig.solver)
    ap.add_argument("--iterations", type=int, default=WindowConfig.max_iterations)
    ap.add_argument("--cache", type=Path, default=None)
    a = ap.parse_args()
    if a.cache is not None and a.cache.exists():
        d = pickle.loads(a.cache.read_bytes())
    else:
        d = capture(a.sequence, a.fast)
        if a.cache is not None:
            a.cache.write_bytes(pickle.dumps(d))
    n = len(d["motions"])
    print(f"--window 0: {figures(d, d['poses'], a.first, a.last)}")
    cfg = WindowConfig(frames=a.window, motion_sigma_scale=a.scale, huber_k=a.huber,
                       solver=a.solver, max_iterations=a.iterations)
    w = WindowSmoother(cfg, d["calib"], n)
    t = time.perf_counter()
    for k in range(1, n):
        w.observe(d["obs"].get(k))
        w.add_frame(k, d["motions"][k], d["covs"][k])
    P, _ = w.finish(n)
    s = w.summary()
    print(f"--window {a.window} (scale {a.scale:g}, huber {a.huber}, {a.solver}): "
          f"{figures(d, P, a.first, a.last)}; smoother median {s['median_ms']:.0f} ms/frame, "
          f"{(time.perf_counter() - t) / n * 1e3:.0f} ms/frame overall, {s['landmarks']} "
          f"landmarks, {s['restarts']} restarts")


if __name__ == "__main__":
    main()

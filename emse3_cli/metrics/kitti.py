"""The KITTI odometry devkit's metric (``evaluate_odometry.cpp``, in float64, vectorised):
segment errors, the sequence's mean errors, segment speeds and the error curves.

Trajectories as in :mod:`emse3_cli.metrics.trajectory`: ``T_world_cam`` arrays (N, 4, 4), metres.
"""
from __future__ import annotations

import numpy as np

from .trajectory import paired_poses, trajectory_distances

__all__ = ["KITTI_LENGTHS_M", "KITTI_STEP_FRAMES", "DEVKIT_SPEEDS_MPS", "kitti_segment_errors",
           "kitti_metrics", "segment_speeds", "devkit_curves"]

#: Segment lengths of the KITTI odometry devkit, metres.
KITTI_LENGTHS_M = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
#: The devkit starts a segment every 10 frames (one second at 10 Hz).
KITTI_STEP_FRAMES = 10


def kitti_segment_errors(gt, est, lengths=KITTI_LENGTHS_M, step: int = KITTI_STEP_FRAMES) -> dict:
    """Per-segment errors of the KITTI odometry devkit (``calcSequenceErrors``), vectorised.

    Segments start at frames 0, step, 2 step, ...; for each start frame f and length L the last
    frame is the first frame l >= f with ``dist[l] > dist[f] + L`` (``dist`` the cumulative
    ground-truth distance); segments with no such frame are dropped. The error motion is the
    devkit's ``inv(inv(est_f) est_l) (inv(gt_f) gt_l)`` with general 4x4 inverses (for exact
    rotations this is the inverse of ``inv(d_gt) d_est``: same |t| and angle). The rotation
    error is the devkit's ``acos(clamp((tr(R) - 1) / 2, -1, 1))``.

    Parameters
    ----------
    gt, est : array, shape (N, 4, 4)
        ``T_world_cam`` of ground truth and estimate, metres.
    lengths : sequence of float
        Segment lengths, metres.
    step : int
        Frames between segment starts.

    Returns
    -------
    dict of arrays, each shape (S,)
        ``first``, ``last`` (frame indices), ``length_m``, ``t_err`` (|t| / length, unitless) and
        ``r_err`` (angle / length, rad/m), in the devkit's order (start frame, then length).
    """
    G, E = paired_poses(gt, est)
    dist = trajectory_distances(G)
    first = np.arange(0, G.shape[0], int(step))
    L = np.asarray(lengths, dtype=float)
    ff = np.repeat(first, L.size)
    ll = np.tile(L, first.size)
    # dist is non-decreasing: side="right" gives the first index with dist > target.
    last = np.searchsorted(dist, dist[ff] + ll, side="right")
    ok = last < G.shape[0]
    ff, ll, last = ff[ok], ll[ok], last[ok]
    # The devkit's general matrix inverse (not R^T) and its order inv(d_est) d_gt: the poses in
    # the files are orthonormal only to float32 precision, and the arccos of the trace is
    # sensitive enough near 0 that R^T or the other order moves r_err in the 4th digit.
    inv = np.linalg.inv
    d_gt = inv(G[ff]) @ G[last]
    d_est = inv(E[ff]) @ E[last]
    err = inv(d_est) @ d_gt
    t_err = np.linalg.norm(err[:, :3, 3], axis=-1) / ll
    d = 0.5 * (np.trace(err[:, :3, :3], axis1=-2, axis2=-1) - 1.0)
    r_err = np.arccos(np.clip(d, -1.0, 1.0)) / ll
    return {"first": ff, "last": last, "length_m": ll, "t_err": t_err, "r_err": r_err}


def kitti_metrics(gt, est) -> tuple[float | None, float | None, int]:
    """The official KITTI odometry metric (devkit ``evaluate_odometry.cpp``, in float64).

    Parameters
    ----------
    gt, est : array, shape (N, 4, 4)
        ``T_world_cam`` of ground truth and estimate, metres, 10 Hz frames as in KITTI.

    Returns
    -------
    t_err_pct : float or None
        Mean translational error over all segments of 100..800 m, percent.
    r_err_deg_per_100m : float or None
        Mean rotational error, degrees per 100 m.
    n_segments : int
        Number of segments; (None, None, 0) when the ground-truth path is too short for one.
    """
    seg = kitti_segment_errors(gt, est)
    n = int(seg["t_err"].size)
    if n == 0:
        return None, None, 0
    return (float(100.0 * seg["t_err"].mean()),
            float(100.0 * np.degrees(seg["r_err"].mean())), n)


def segment_speeds(seg: dict, dt_s: float = 0.1) -> np.ndarray:
    """Speed of each devkit segment (``calcSequenceErrors``: ``len / (0.1 * num_frames)``,
    ``num_frames = last - first + 1``), with the sequence's frame period ``dt_s`` for 0.1 s.

    Parameters
    ----------
    seg : dict   :func:`kitti_segment_errors`' output
    dt_s : float   frame period, s (KITTI: 0.1)

    Returns
    -------
    array, shape (S,)   m/s
    """
    n = np.asarray(seg["last"], float) - np.asarray(seg["first"], float) + 1.0
    return np.asarray(seg["length_m"], float) / (dt_s * n)


#: speeds at which the devkit averages the segments (m/s; a segment counts within 2 m/s)
DEVKIT_SPEEDS_MPS = tuple(float(s) for s in range(2, 25, 2))


def devkit_curves(length_m, t_err, r_err, speed_mps) -> dict:
    """The devkit's error curves (``saveErrorPlots``) over any set of segments (all sequences
    of a dataset pooled, each segment counting once).

    Against path length: for each of :data:`KITTI_LENGTHS_M`, the mean over the segments of
    that length; against speed: for each of :data:`DEVKIT_SPEEDS_MPS`, the mean over the
    segments within 2 m/s of it. As in the devkit a point needs at least 3 segments.

    Parameters
    ----------
    length_m, t_err, r_err, speed_mps : array, shape (S,)
        Per segment: length (m), translational error (unitless, |t| / length), rotational
        error (rad/m) and speed (m/s).

    Returns
    -------
    dict   ``length``: (x m, t_err %, r_err deg/100 m) arrays; ``speed``: (x m/s, t_err %,
        r_err deg/100 m) arrays; empty arrays where no point has 3 segments.
    """
    L = np.asarray(length_m, float)
    t = np.asarray(t_err, float)
    r = np.asarray(r_err, float)
    v = np.asarray(speed_mps, float)

    def curve(xs, sel):
        pts = []
        for x in xs:
            m = sel(x)
            if np.count_nonzero(m) > 2.5:
                pts.append((x, 100.0 * t[m].mean(), 100.0 * np.degrees(r[m].mean())))
        a = np.array(pts, float).reshape(-1, 3)
        return a[:, 0], a[:, 1], a[:, 2]

    return {"length": curve(KITTI_LENGTHS_M, lambda x: np.abs(L - x) < 1.0),
            "speed": curve(DEVKIT_SPEEDS_MPS, lambda x: np.abs(v - x) < 2.0)}

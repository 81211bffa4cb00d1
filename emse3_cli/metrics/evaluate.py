"""Every trajectory figure of one estimate at once (:func:`evaluate`): the report's ``gt`` block,
``emse3 eval`` and the Python API.
"""
from __future__ import annotations

import math

from .kitti import kitti_metrics
from .trajectory import (ate_rmse, end_point_error, paired_poses, path_length, rpe,
                         translation_direction_offset)

__all__ = ["evaluate"]


def evaluate(gt, est, delta: int = 1) -> dict:
    """Every figure of :mod:`~emse3_cli.metrics.trajectory` and :mod:`~emse3_cli.metrics.kitti` for
    one estimate, as a JSON-serialisable dict (no NaN).

    Parameters
    ----------
    gt, est : array, shape (N, 4, 4)
        ``T_world_cam`` of ground truth and estimate, corresponding frame by frame, metres.
    delta : int
        RPE frame offset.

    Returns
    -------
    dict
        ``end_point_error_m``, ``end_point_error_pct`` (of the gt path), ``rpe_trans_rmse_m``,
        ``rpe_rot_rmse_deg``, ``ate_rmse_m`` (no alignment), ``ate_aligned_rmse_m`` (SE(3)
        Umeyama), ``kitti_t_err_pct``, ``kitti_r_err_deg_per_100m``, ``kitti_segments``,
        ``gt_distance_m``, ``est_distance_m``, ``frames``, ``t_dir_offset_yaw_deg`` and
        ``t_dir_offset_pitch_deg`` (:func:`translation_direction_offset`). Undefined figures
        are None.

    Raises
    ------
    ValueError
        When the shapes are wrong or the two trajectories differ in length.
    """
    G, E = paired_poses(gt, est)
    ep_m, ep_pct = end_point_error(G, E)
    rpe_t, rpe_r = rpe(G, E, delta)
    kt, kr, kn = kitti_metrics(G, E)
    tdir = translation_direction_offset(G, E)
    out = {
        "end_point_error_m": ep_m,
        "end_point_error_pct": ep_pct,
        "rpe_trans_rmse_m": rpe_t,
        "rpe_rot_rmse_deg": rpe_r,
        "ate_rmse_m": ate_rmse(G, E),
        "ate_aligned_rmse_m": ate_rmse(G, E, align=True) if G.shape[0] >= 3 else None,
        "kitti_t_err_pct": kt,
        "kitti_r_err_deg_per_100m": kr,
        "kitti_segments": kn,
        "gt_distance_m": path_length(G),
        "est_distance_m": path_length(E),
        "frames": int(G.shape[0]),
        "t_dir_offset_yaw_deg": tdir["yaw_deg"],
        "t_dir_offset_pitch_deg": tdir["pitch_deg"],
    }
    for k, v in out.items():
        if isinstance(v, float) and not math.isfinite(v):
            out[k] = None
    return out

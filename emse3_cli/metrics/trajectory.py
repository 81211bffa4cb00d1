"""Trajectory metrics: drift, RPE, ATE, the translation direction offset, timestamp
association (pure numpy).

All functions take trajectories as homogeneous pose arrays ``T_world_cam`` of shape (N, 4, 4) (or
(N, 3, 4)): pose k maps points of the camera frame at frame k into the world frame, which is the
camera frame at frame 0 (METHOD.md section 0; the KITTI pose files use the same convention).
Translations are in metres. Angles are returned in degrees (report units) where the name says
``deg``; everything is batched over frames, nothing is mutated.

The definitions follow the reference tools so that figures can be compared one-to-one:

- ``rpe``: evo's default RPE (``evo_rpe --delta 1 --delta_unit f``):
  ``E_i = (gt_i^-1 gt_{i+d})^-1 (est_i^-1 est_{i+d})``, RMSE of ``|t(E_i)|`` and of ``angle(E_i)``.
- ``ate_rmse``: evo's ``evo_ape`` translation part, RMSE of ``t(est_k) - t(gt_k)``, optionally
  after an SE(3) Umeyama alignment of the estimate onto the ground truth (``evo_ape -a``).

The KITTI devkit's metric is :mod:`emse3_cli.metrics.kitti`, every figure at once
:func:`emse3_cli.metrics.evaluate.evaluate`, motion errors and NEES :mod:`emse3_cli.metrics.motion`.
"""
from __future__ import annotations

import numpy as np

from ..geometry import quaternion as Q

__all__ = [
    "paired_poses", "path_length", "trajectory_distances", "end_point_error",
    "loop_closure_error", "relative_poses", "rotation_angle", "rpe", "umeyama_se3", "ate_rmse",
    "translation_direction_offset", "associate_tum",
]


# helpers ----------------------------------------------------------------------------------------
def _as_poses(poses, name: str = "poses") -> np.ndarray:
    """Validate and return poses as a float (N, 4, 4) array (a new array, never the input)."""
    T = np.asarray(poses, dtype=float)
    if T.ndim != 3 or T.shape[1:] not in ((4, 4), (3, 4)):
        raise ValueError(f"{name}: expected poses of shape (N, 4, 4) or (N, 3, 4), got {T.shape}")
    if T.shape[0] == 0:
        raise ValueError(f"{name}: empty trajectory (0 poses)")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name}: poses contain NaN or infinite values")
    out = np.zeros((T.shape[0], 4, 4))
    out[:, :3, :] = T[:, :3, :]
    out[:, 3, 3] = 1.0
    return out


def paired_poses(gt, est) -> tuple[np.ndarray, np.ndarray]:
    """``gt`` and ``est`` validated as (N, 4, 4) pose arrays of the same length (new arrays)."""
    G = _as_poses(gt, "gt")
    E = _as_poses(est, "est")
    if G.shape[0] != E.shape[0]:
        raise ValueError(f"gt and est differ in length: {G.shape[0]} vs {E.shape[0]} poses "
                         "(associate them first, e.g. by timestamp)")
    return G, E


def _inv(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid motions (..., 4, 4): ``[R^T, -R^T t]``."""
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def _pct(value: float, length: float) -> float | None:
    return 100.0 * value / length if length > 0 else None


def _rmse(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


# drift figures ----------------------------------------------------------------------------------
def trajectory_distances(poses) -> np.ndarray:
    """Cumulative distance travelled along a trajectory.

    Parameters
    ----------
    poses : array, shape (N, 4, 4)
        ``T_world_cam`` for every frame; only the positions (translations, metres) are used.

    Returns
    -------
    dist : array, shape (N,)
        ``dist[k]`` = sum of the position steps up to frame k, metres; ``dist[0] = 0``.
    """
    p = _as_poses(poses)[:, :3, 3]
    steps = np.linalg.norm(np.diff(p, axis=0), axis=-1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def path_length(poses) -> float:
    """Total path length, metres, of ``poses`` (N, 4, 4) ``T_world_cam`` (sum of position steps)."""
    return float(trajectory_distances(poses)[-1])


def end_point_error(gt, est) -> tuple[float, float | None]:
    """Distance between the final positions of estimate and ground truth.

    Parameters
    ----------
    gt, est : array, shape (N, 4, 4)
        ``T_world_cam`` of the ground truth and of the estimate, both starting in the same world
        frame (the camera frame at frame 0); metres.

    Returns
    -------
    err_m : float
        ``|t(est[-1]) - t(gt[-1])|``, metres.
    err_pct : float or None
        ``err_m`` as a percentage of the ground-truth path length (None when that is 0).
    """
    G, E = paired_poses(gt, est)
    err = float(np.linalg.norm(E[-1, :3, 3] - G[-1, :3, 3]))
    return err, _pct(err, path_length(G))


def loop_closure_error(est) -> tuple[float, float | None]:
    """Distance between the final and the first position of a trajectory (for closed loops).

    Parameters
    ----------
    est : array, shape (N, 4, 4)
        ``T_world_cam`` of the estimate, metres.

    Returns
    -------
    err_m : float
        ``|t(est[-1]) - t(est[0])|``, metres.
    err_pct : float or None
        ``err_m`` as a percentage of the estimate's own path length (None when that is 0).
    """
    E = _as_poses(est, "est")
    err = float(np.linalg.norm(E[-1, :3, 3] - E[0, :3, 3]))
    return err, _pct(err, path_length(E))


# relative pose error ----------------------------------------------------------------------------
def relative_poses(poses, delta: int = 1) -> np.ndarray:
    """Motions ``T_{k}_{k+d} = T_world_k^-1 T_world_{k+d}``, shape (N - d, 4, 4), from (N, 4, 4)."""
    T = _as_poses(poses)
    return _inv(T[:-delta]) @ T[delta:]


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle in radians, [0, pi], of rotation matrices (..., 3, 3).

    Uses the quaternion of the nearest rotation (``matrix_to_q``) and ``2 atan2(|q_v|, q_w)``, which
    stays accurate for the small angles of frame-to-frame motions even when the matrices are only
    orthonormal to float32 precision (the arccos of the trace is not).
    """
    return Q.q_angle(Q.matrix_to_q(R))


def rpe(gt, est, delta: int = 1, all_pairs: bool = False) -> tuple[float | None, float | None]:
    """Relative pose error over ``delta`` frames, as evo's default RPE (``--delta_unit f``).

    ``E_i = (gt_i^-1 gt_{i+d})^-1 (est_i^-1 est_{i+d})``. As in evo, the start frames i are
    0, d, 2d, ... (non-overlapping pairs) unless ``all_pairs``; for d = 1 both are every frame.

    Parameters
    ----------
    gt, est : array, shape (N, 4, 4)
        ``T_world_cam`` of ground truth and estimate, metres.
    delta : int
        Frame offset d >= 1.
    all_pairs : bool
        Use every start frame i = 0, 1, ..., N - 1 - d (evo's ``--all_pairs``).

    Returns
    -------
    trans_rmse_m : float or None
        RMSE of ``|t(E_i)|``, metres (None when N <= delta).
    rot_rmse_deg : float or None
        RMSE of the rotation angle of ``E_i``, degrees (None when N <= delta).
    """
    G, E = paired_poses(gt, est)
    if int(delta) != delta or delta < 1:
        raise ValueError(f"delta must be a positive integer, got {delta!r}")
    delta = int(delta)
    if G.shape[0] <= delta:
        return None, None
    start = np.arange(0, G.shape[0] - delta, 1 if all_pairs else delta)
    rel_g = _inv(G[start]) @ G[start + delta]
    rel_e = _inv(E[start]) @ E[start + delta]
    err = _inv(rel_g) @ rel_e
    t = np.linalg.norm(err[:, :3, 3], axis=-1)
    ang = np.degrees(rotation_angle(err[:, :3, :3]))
    return _rmse(t), _rmse(ang)


# absolute trajectory error ----------------------------------------------------------------------
def umeyama_se3(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid motion (no scale) mapping points ``src`` onto ``dst`` (Umeyama 1991).

    Parameters
    ----------
    src, dst : array, shape (N, 3)
        Corresponding points, metres (``src`` in frame b, ``dst`` in frame a).

    Returns
    -------
    R : array, shape (3, 3)
    t : array, shape (3,)
        ``T_a_b``: ``dst ≈ src @ R.T + t``, minimising the sum of squared distances.
    """
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    mu_s = src.mean(axis=0)
    mu_d = dst.mean(axis=0)
    cov = (dst - mu_d).T @ (src - mu_s) / src.shape[0]
    U, _, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    return R, mu_d - R @ mu_s


def ate_rmse(gt, est, align: bool = False) -> float:
    """Absolute trajectory error: RMSE of the position differences, metres (as ``evo_ape``).

    Parameters
    ----------
    gt, est : array, shape (N, 4, 4)
        ``T_world_cam`` of ground truth and estimate, metres, corresponding frame by frame.
    align : bool
        False (default): compare in the common start frame as given. True: first move the
        estimate by the SE(3) Umeyama fit of its positions onto the ground-truth positions
        (``evo_ape -a``; no scale).

    Returns
    -------
    float
        ``sqrt(mean_k |t(est_k) - t(gt_k)|^2)``, metres.
    """
    G, E = paired_poses(gt, est)
    pg = G[:, :3, 3]
    pe = E[:, :3, 3]
    if align:
        R, t = umeyama_se3(pe, pg)
        pe = pe @ R.T + t
    return _rmse(np.linalg.norm(pe - pg, axis=-1))


# frames of reference ---------------------------------------------------------------------------
def translation_direction_offset(gt, est, min_step_m: float = 0.05, from_frame: int = 0) -> dict:
    """The constant angle between the estimate's and the ground truth's frame-to-frame
    translation directions, in the camera frame [ours].

    Each motion ``T_k_k+1`` (``relative_poses``) moves the camera along t, expressed in camera k
    (x right, y down, z forward). Its direction as two angles: yaw ``atan2(t_x, t_z)`` (about
    the camera's y axis) and pitch ``atan2(t_y, hypot(t_x, t_z))``. The estimate's minus the
    ground truth's, over the motions whose ground-truth step is at least ``min_step_m`` (a
    still camera has no direction), robustly summarised: the median and 1.4826 x the MAD.

    Why: a rotation between the camera frame the estimate lives in and the one the ground truth
    gives the camera (a ground-truth camera extrinsic off by that much, or a principal point off
    by f tan(angle) px) turns every translation by the same angle. The end point then moves
    sideways by about tan(angle) of the distance although no motion's rotation is wrong; an
    estimator's own heading drift comes with rotation errors instead and is not constant per
    step. A median far above its spread / sqrt(motions) is that kind of offset (KITTI: -0.3 deg
    of yaw for every stereo estimator measured, README).

    Parameters
    ----------
    gt, est : array, shape (N, 4, 4)   T_world_cam, frame by frame, metres
    min_step_m : float   motions with a shorter ground-truth step are left out, metres
    from_frame : int   only the motions from this frame on (k >= from_frame)

    Returns
    -------
    dict   ``yaw_deg``, ``pitch_deg`` (medians of est - gt, degrees), ``yaw_spread_deg``,
        ``pitch_spread_deg`` (1.4826 MAD, degrees), ``motions`` (the count used); the angles
        None when fewer than 3 motions qualify.
    """
    G, E = paired_poses(gt, est)
    tg = relative_poses(G)[int(from_frame):, :3, 3]
    te = relative_poses(E)[int(from_frame):, :3, 3]
    use = np.linalg.norm(tg, axis=1) >= min_step_m
    out = {"yaw_deg": None, "pitch_deg": None, "yaw_spread_deg": None, "pitch_spread_deg": None,
           "motions": int(use.sum())}
    if use.sum() < 3:
        return out
    tg, te = tg[use], te[use]

    def angles(t):
        return (np.arctan2(t[:, 0], t[:, 2]),
                np.arctan2(t[:, 1], np.hypot(t[:, 0], t[:, 2])))

    (yg, pg), (ye, pe) = angles(tg), angles(te)
    for name, d in (("yaw", ye - yg), ("pitch", pe - pg)):
        d = np.degrees(np.angle(np.exp(1j * d)))          # wrapped to (-180, 180]
        med = float(np.median(d))
        out[f"{name}_deg"] = med
        out[f"{name}_spread_deg"] = float(1.4826 * np.median(np.abs(d - med)))
    return out


# timestamp association --------------------------------------------------------------------------
def associate_tum(t_gt, t_est, max_diff: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Match estimate timestamps to the nearest ground-truth timestamps, one to one.

    Each estimate stamp is paired with the nearest ground-truth stamp (``searchsorted``); pairs
    further apart than ``max_diff`` are dropped, and when several estimate stamps pick the same
    ground-truth stamp only the closest one is kept.

    Parameters
    ----------
    t_gt : array, shape (N,)
        Ground-truth timestamps, seconds (any order).
    t_est : array, shape (M,)
        Estimate timestamps, seconds (any order).
    max_diff : float
        Largest accepted time difference, seconds.

    Returns
    -------
    i_gt, i_est : int arrays, shape (K,)
        Indices into ``t_gt`` and ``t_est`` of the matched pairs, in increasing estimate time.
    """
    tg = np.asarray(t_gt, dtype=float).reshape(-1)
    te = np.asarray(t_est, dtype=float).reshape(-1)
    if tg.size == 0 or te.size == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    og = np.argsort(tg, kind="stable")
    sg = tg[og]
    oe = np.argsort(te, kind="stable")
    se = te[oe]
    right = np.clip(np.searchsorted(sg, se), 0, sg.size - 1)
    left = np.clip(right - 1, 0, sg.size - 1)
    use_left = np.abs(se - sg[left]) <= np.abs(sg[right] - se)
    nearest = np.where(use_left, left, right)
    diff = np.abs(sg[nearest] - se)
    keep = diff <= max_diff
    cand_e = np.nonzero(keep)[0]
    cand_g = nearest[keep]
    # one to one: for each gt index keep the estimate with the smallest difference
    order = np.lexsort((diff[keep], cand_g))
    _, first = np.unique(cand_g[order], return_index=True)
    sel = np.sort(order[first])
    return og[cand_g[sel]], oe[cand_e[sel]]

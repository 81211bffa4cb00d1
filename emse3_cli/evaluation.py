"""Trajectory evaluation: drift, RPE, ATE and the official KITTI odometry metric (pure numpy).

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
- ``kitti_metrics``: the KITTI odometry devkit (``evaluate_odometry.cpp``), in float64.
"""
from __future__ import annotations

import math

import numpy as np

from .geometry import quaternion as Q

__all__ = [
    "KITTI_LENGTHS_M", "KITTI_STEP_FRAMES",
    "path_length", "trajectory_distances", "end_point_error", "loop_closure_error",
    "relative_poses", "rotation_angle", "rpe", "umeyama_se3", "ate_rmse", "kitti_segment_errors",
    "kitti_metrics", "segment_speeds", "devkit_curves", "evaluate", "associate_tum", "motion_nees",
    "motion_errors", "error_split", "translation_direction_offset", "CHI2_6_95",
]

#: chi2(6) 95 % quantile: an honest 6-dof covariance has 95 % of its NEES values below it
CHI2_6_95 = 12.5916

#: Segment lengths of the KITTI odometry devkit, metres.
KITTI_LENGTHS_M = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
#: The devkit starts a segment every 10 frames (one second at 10 Hz).
KITTI_STEP_FRAMES = 10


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


def _pair(gt, est) -> tuple[np.ndarray, np.ndarray]:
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
    G, E = _pair(gt, est)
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
    G, E = _pair(gt, est)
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
    G, E = _pair(gt, est)
    pg = G[:, :3, 3]
    pe = E[:, :3, 3]
    if align:
        R, t = umeyama_se3(pe, pg)
        pe = pe @ R.T + t
    return _rmse(np.linalg.norm(pe - pg, axis=-1))


# KITTI odometry devkit --------------------------------------------------------------------------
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
    G, E = _pair(gt, est)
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


# all at once ------------------------------------------------------------------------------------
def evaluate(gt, est, delta: int = 1) -> dict:
    """Every figure of this module for one estimate, as a JSON-serialisable dict (no NaN).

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
    G, E = _pair(gt, est)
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
    G, E = _pair(gt, est)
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


# covariance honesty ----------------------------------------------------------------------------
def motion_errors(ref, est) -> np.ndarray:
    """Frame-to-frame motion errors of ``est`` against ``ref``, in the ``rotvec_left`` convention.

    ref, est : array, shape (N, 4, 4)   T_world_cam, frame by frame. Returns (N - 1, 6):
    ``(t_est - t_ref, rotvec(R_est R_ref^T))`` of each ``T_prev_curr`` (metres, radians).
    """
    Mr = relative_poses(ref)
    Me = relative_poses(est)
    dR = Me[:, :3, :3] @ np.transpose(Mr[:, :3, :3], (0, 2, 1))
    return np.concatenate([Me[:, :3, 3] - Mr[:, :3, 3], Q.q_to_rotvec(Q.matrix_to_q(dR))], axis=1)


def motion_nees(gt, est, motion_covs) -> np.ndarray:
    """NEES of every frame-to-frame motion against the ground truth's, 6 dof.

    Parameters
    ----------
    gt, est : array, shape (N, 4, 4)   T_world_cam, frame by frame
    motion_covs : array, shape (N, 6, 6)   covariance of ``T_prev_curr[k]`` (k >= 1),
        ``rotvec_left``: error ``(t_est - t_gt, rotvec(R_est R_gt^T))``, metres and radians

    Returns
    -------
    array, shape (N - 1,)   ``e^T C^-1 e`` for frames 1..N-1 (an honest covariance gives a mean
        of 6 and 95 % below :data:`CHI2_6_95`); NaN where C is singular
    """
    G, E = _pair(gt, est)
    C = np.asarray(motion_covs, float)[1:]
    e = motion_errors(G, E)
    out = np.full(len(e), np.nan)
    for_solve = np.linalg.matrix_rank(C) == 6
    if np.any(for_solve):
        out[for_solve] = _nees(e[for_solve], C[for_solve])
    return out


def _nees(e: np.ndarray, C: np.ndarray) -> np.ndarray:
    """``e_i^T C_i^-1 e_i`` for errors (n, 6) and covariances (n, 6, 6), (n,)."""
    return np.einsum("ni,ni->n", e, np.linalg.solve(C, e[..., None])[..., 0])


def error_split(gt, est_a, est_b, covs_a, covs_b, from_frame: int = 0) -> dict:
    """How much of two estimators' frame-to-frame error against a ground truth is the ground
    truth's own [ours].

    Two estimates of the same motions from independent evidence (two front ends on the same
    images), with errors ``e_a = u_a - g`` and ``e_b = u_b - g`` against a ground truth whose
    own frame-to-frame error is ``g``: if u_a, u_b and g are independent and zero-mean,
    ``E[e_a e_b] = var(g)`` per axis, and the difference ``e_a - e_b = u_a - u_b`` does not
    contain g at all. So the covariances can be checked without trusting the ground truth:
    ``d^T (C_a + C_b)^-1 d`` of the difference has mean 6 for honest covariances of independent
    estimates (less when their errors correlate, as shared images and calibration make them).

    Parameters
    ----------
    gt, est_a, est_b : array, shape (N, 4, 4)   T_world_cam
    covs_a, covs_b : array, shape (N, 6, 6)   motion covariances, ``rotvec_left`` (row 0 unused)
    from_frame : int   only the motions between frames >= this one (12: frames 12 -> 13 on)

    Returns
    -------
    dict with, per axis (tx, ty, tz in metres; rx, ry, rz in radians; arrays of shape (6,)):
    ``rms_a``, ``rms_b`` the errors against the ground truth, ``rms_diff`` of a - b,
    ``sigma_diff`` the rms that C_a + C_b predict for it, ``common`` = sqrt(max(0, mean(e_a e_b)))
    (the ground truth's own error, plus whatever error the two estimates share), ``corr``
    their correlation; and ``nees_diff_mean`` / ``nees_diff_median`` (6 dof), ``nees_a_mean``,
    ``nees_b_mean`` against the ground truth, ``motions`` the count used.
    """
    G, A = _pair(gt, est_a)
    _, B = _pair(gt, est_b)
    k0 = max(int(from_frame), 0)
    ea, eb = motion_errors(G, A)[k0:], motion_errors(G, B)[k0:]
    d = motion_errors(B, A)[k0:]
    Ca = np.asarray(covs_a, float)[1 + k0:]
    Cb = np.asarray(covs_b, float)[1 + k0:]
    if len(d) < 2:
        raise ValueError(f"error_split needs at least 2 motions from frame {from_frame}, "
                         f"got {len(d)}")
    Cd = Ca + Cb
    nd = _nees(d, Cd)
    rms_a, rms_b = (np.sqrt(np.mean(e * e, axis=0)) for e in (ea, eb))
    prod = np.mean(ea * eb, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = prod / (rms_a * rms_b)
    return {"rms_a": rms_a, "rms_b": rms_b, "rms_diff": np.sqrt(np.mean(d * d, axis=0)),
            "sigma_diff": np.sqrt(np.mean(np.einsum("nii->ni", Cd), axis=0)),
            "common": np.sqrt(np.maximum(prod, 0.0)), "corr": corr,
            "nees_diff_mean": float(nd.mean()), "nees_diff_median": float(np.median(nd)),
            "nees_a_mean": float(_nees(ea, Ca).mean()),
            "nees_b_mean": float(_nees(eb, Cb).mean()), "motions": int(len(d))}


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

"""Motion errors, NEES and the chi-square quantiles: how far an estimated motion is from the true
one and whether its covariance says so honestly.

Two kinds of input, two sets of names:

- one estimated motion against the true one, as :class:`~emse3_cli.geometry.SE3` (the synthetic
  experiment, METHOD.md section 6): :func:`motion_error_pct` (the paper's eq. 21, 22, percent),
  :func:`se3_nees` (covariance in any convention), :func:`estimate_metrics` (one trial's row);
- frame-to-frame motions of two trajectories, as ``T_world_cam`` pose arrays (N, 4, 4) (a run
  against its ground truth): :func:`frame_motion_errors` (N - 1, 6), :func:`frame_motion_nees`,
  :func:`error_split`.

Both NEES are ``e^T C^-1 e`` in the ``rotvec_left`` convention, ``e = (t_est - t_true,
rotvec(R_est R_true^T))`` (metres, radians), computed by one kernel.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ..geometry import SE3, convert_cov
from ..geometry import quaternion as Q
from ..types import MotionEstimate
from ..chi2 import CHI2_6_95
from .trajectory import paired_poses, relative_poses

__all__ = ["motion_error_pct", "se3_nees", "estimate_metrics",
           "frame_motion_errors", "frame_motion_nees", "error_split"]



def _nees(e: np.ndarray, C: np.ndarray) -> np.ndarray:
    """``e^T C^-1 e`` for errors (..., 6) and covariances (..., 6, 6), shape (...); raises
    ``numpy.linalg.LinAlgError`` where C is singular."""
    return np.einsum("...i,...i->...", e, np.linalg.solve(C, e[..., None])[..., 0])


# one motion against the true one (SE3) -------------------------------------------------------
def motion_error_pct(est: SE3, true: SE3) -> tuple[np.ndarray, np.ndarray]:
    """Relative motion errors in percent (eq. 21, 22), batched over matching leading axes.

    ``trans = 100 |v - v̂| / |v̂|`` and ``rot = 100 angle(q* q̂) / angle(q̂)`` with (v, q) the
    estimate and (v̂, q̂) the true motion (the paper averages these over the k trials).
    """
    dt = np.linalg.norm(est.trans - true.trans, axis=-1)
    trans = 100.0 * dt / np.linalg.norm(true.trans, axis=-1)
    rel = Q.qmul(Q.qconj(est.quat_wxyz), true.quat_wxyz)
    rot = 100.0 * Q.q_angle(rel) / true.angle()
    return trans, rot


def se3_nees(est: SE3, cov: np.ndarray, convention: str, true: SE3) -> np.ndarray:
    """Normalised estimation error squared, 6 dof, in the ``rotvec_left`` convention.

    ``e = (t_est - t_true, rotvec(R_est R_true^T))`` and ``NEES = e^T Σ^-1 e`` with Σ the
    estimate's covariance converted to ``rotvec_left`` at the estimate (``R_est = Exp(e_φ) R_true``).
    Batched over leading axes; NaN where Σ is not finite or not invertible. For a consistent
    estimator NEES ~ χ²(6): mean 6, 95 % below :data:`CHI2_6_95`.

    Parameters
    ----------
    est, true : SE3, shape (...)
    cov : array, shape (..., 6, 6)   in ``convention``
    convention : str   a name of :data:`emse3_cli.geometry.CONVENTIONS`
    """
    e = np.concatenate([est.trans - true.trans,
                        Q.q_to_rotvec(Q.qmul(est.quat_wxyz, Q.qconj(true.quat_wxyz)))], -1)
    cov = np.asarray(cov, dtype=float)
    good = np.isfinite(cov).all(axis=(-1, -2))
    S = convert_cov(np.where(good[..., None, None], cov, np.eye(6)), est.quat_wxyz, convention,
                    "rotvec_left")
    try:
        out = _nees(e, S)
    except np.linalg.LinAlgError:
        out = np.full(good.shape, np.nan)
    out = np.where(good & np.isfinite(out) & (out >= 0), out, np.nan)
    return out


def estimate_metrics(est: MotionEstimate, true: SE3, failure_pct: float = 10.0) -> dict[str, Any]:
    """Metrics of one estimate against the truth: eq. 21, 22 (percent), NEES, absolute errors."""
    tr, rot = motion_error_pct(est.motion, true)
    tr, rot = float(tr), float(rot)
    try:
        ne = float(se3_nees(est.motion, est.cov, est.cov_convention, true))
    except ValueError:   # unknown convention: no NEES
        ne = float("nan")
    return {
        "trans_err_pct": tr,
        "rot_err_pct": rot,
        "nees": ne,
        "trans_err_m": float(np.linalg.norm(est.motion.trans - true.trans)),
        "rot_err_deg": float(np.rad2deg(Q.q_angle(Q.qmul(Q.qconj(est.motion.quat_wxyz),
                                                         true.quat_wxyz)))),
        "failed": int(not tr <= failure_pct),
    }


# frame-to-frame motions of two trajectories (pose arrays) -----------------------------------
def frame_motion_errors(ref, est) -> np.ndarray:
    """Frame-to-frame motion errors of ``est`` against ``ref``, in the ``rotvec_left`` convention.

    ref, est : array, shape (N, 4, 4)   T_world_cam, frame by frame. Returns (N - 1, 6):
    ``(t_est - t_ref, rotvec(R_est R_ref^T))`` of each ``T_prev_curr`` (metres, radians).
    """
    Mr = relative_poses(ref)
    Me = relative_poses(est)
    dR = Me[:, :3, :3] @ np.transpose(Mr[:, :3, :3], (0, 2, 1))
    return np.concatenate([Me[:, :3, 3] - Mr[:, :3, 3], Q.q_to_rotvec(Q.matrix_to_q(dR))], axis=1)


def frame_motion_nees(gt, est, motion_covs) -> np.ndarray:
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
    G, E = paired_poses(gt, est)
    C = np.asarray(motion_covs, float)[1:]
    e = frame_motion_errors(G, E)
    out = np.full(len(e), np.nan)
    for_solve = np.linalg.matrix_rank(C) == 6
    if np.any(for_solve):
        out[for_solve] = _nees(e[for_solve], C[for_solve])
    return out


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
    G, A = paired_poses(gt, est_a)
    _, B = paired_poses(gt, est_b)
    k0 = max(int(from_frame), 0)
    ea, eb = frame_motion_errors(G, A)[k0:], frame_motion_errors(G, B)[k0:]
    d = frame_motion_errors(B, A)[k0:]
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

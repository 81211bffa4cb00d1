"""Scores of one estimate against the true motion: eq. 21, 22 (percent), NEES, absolute errors."""
from __future__ import annotations

from typing import Any

import numpy as np

from ..geometry import SE3, convert_cov
from ..geometry import quaternion as Q
from ..types import MotionEstimate

__all__ = ["CHI2_6DOF_95", "motion_errors", "nees", "estimate_metrics"]

#: chi-square 95 % quantile with 6 degrees of freedom (scipy.stats.chi2.ppf(0.95, 6)).
CHI2_6DOF_95 = 12.591587243743977


def motion_errors(est: SE3, true: SE3) -> tuple[np.ndarray, np.ndarray]:
    """Relative motion errors in percent (eq. 21, 22), batched over matching leading axes.

    ``trans = 100 |v - v̂| / |v̂|`` and ``rot = 100 angle(q* q̂) / angle(q̂)`` with (v, q) the
    estimate and (v̂, q̂) the true motion (the paper averages these over the k trials).
    """
    dt = np.linalg.norm(est.trans - true.trans, axis=-1)
    trans = 100.0 * dt / np.linalg.norm(true.trans, axis=-1)
    rel = Q.qmul(Q.qconj(est.quat_wxyz), true.quat_wxyz)
    rot = 100.0 * Q.q_angle(rel) / true.angle()
    return trans, rot


def nees(est: SE3, cov: np.ndarray, convention: str, true: SE3) -> np.ndarray:
    """Normalised estimation error squared, 6 dof, in the ``rotvec_left`` convention.

    ``e = (t_est - t_true, rotvec(R_est R_true^T))`` and ``NEES = e^T Σ^-1 e`` with Σ the
    estimate's covariance converted to ``rotvec_left`` at the estimate (``R_est = Exp(e_φ) R_true``).
    Batched over leading axes; NaN where Σ is not finite or not invertible. For a consistent
    estimator NEES ~ χ²(6): mean 6, 95 % below :data:`CHI2_6DOF_95`.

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
        x = np.linalg.solve(S, e[..., None])[..., 0]
        out = np.einsum("...i,...i->...", e, x)
    except np.linalg.LinAlgError:
        out = np.full(good.shape, np.nan)
    out = np.where(good & np.isfinite(out) & (out >= 0), out, np.nan)
    return out


def estimate_metrics(est: MotionEstimate, true: SE3, failure_pct: float = 10.0) -> dict[str, Any]:
    """Metrics of one estimate against the truth: eq. 21, 22 (percent), NEES, absolute errors."""
    tr, rot = motion_errors(est.motion, true)
    tr, rot = float(tr), float(rot)
    try:
        ne = float(nees(est.motion, est.cov, est.cov_convention, true))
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

"""EM-SE(3): a Gaussian inlier class and a uniform outlier class on the tangent space of SE(3)
(METHOD.md section 3, the paper's Algorithm 1).

The work is O(n) in the number of hypotheses per iteration and does not touch the landmarks:
that is why EM-SE(3) stays flat as the number of landmarks grows (the paper's Fig. 3).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import SE3, convert_cov, log_at, weighted_mean
from ..geometry import quaternion as Q
from .config import EMConfig, Prior

__all__ = ["EMResult", "em_se3", "robust_seed", "outlier_density"]

_CHI2_6_99 = 16.812


@dataclass(frozen=True)
class EMResult:
    """mean : SE3 (); cov : (6, 6) Σ_m, block-diagonal, ``half_angle_right`` (the spread of the
    inlier hypotheses, not the uncertainty of the mean); weights : (n,) I_i; p_inlier : p_I;
    p_outlier : p_O; iterations; converged; start : "prior" | "seed"."""

    mean: SE3
    cov: np.ndarray
    weights: np.ndarray
    p_inlier: float
    p_outlier: float
    iterations: int
    converged: bool
    start: str


def _chart(mean: SE3, motions: SE3) -> np.ndarray:
    """Tangent coordinates of the hypotheses relative to the mean: (v_i - v̄, log(q̄* q_i)), (n, 6)."""
    m = log_at(mean, motions)
    m[:, :3] -= mean.trans
    return m


def _robust_scale(z: np.ndarray, floor: np.ndarray) -> np.ndarray:
    med = np.median(z, axis=0)
    return np.maximum(1.4826 * np.median(np.abs(z - med), axis=0), floor)


def robust_seed(motions: SE3, radius: float, floor: np.ndarray, max_candidates: int = 600,
                rng: np.random.Generator | None = None) -> tuple[int, np.ndarray]:
    """The hypothesis with the most neighbours within ``radius`` robust sigmas [ours].

    Coordinates are the tangent chart at the identity rotation (frame-to-frame rotations are far
    from pi), scaled per axis by 1.4826 MAD. With more than ``max_candidates`` hypotheses only a
    random subset are candidates (all hypotheses still count as neighbours). Returns the index
    and the per-axis robust scale (6,).
    """
    z = np.concatenate([motions.trans, Q.qlog(motions.quat_wxyz)], -1)
    scale = _robust_scale(z, floor)
    zn = z / scale
    n = zn.shape[0]
    cand = np.arange(n)
    if n > max_candidates:
        rng = rng or np.random.default_rng(0)
        cand = rng.choice(n, max_candidates, replace=False)
    zc = zn[cand]
    d2 = (zc * zc).sum(1)[:, None] + (zn * zn).sum(1)[None, :] - 2.0 * zc @ zn.T
    counts = (d2 < radius * radius).sum(axis=1)
    return int(cand[np.argmax(counts)]), scale


def outlier_density(chart: np.ndarray, cfg: EMConfig) -> float:
    """The uniform outlier density p_O = 1 / volume of a box in the chart [ours].

    ``hull_box``: the box spanned by all hypotheses (the literal reading; it lets the inlier
    Gaussian swallow contaminated hypotheses from ~20-30 % outliers up). ``robust_box``: sides of
    ``box_sigmas`` robust sigmas (1.4826 MAD about the median) per axis, so a handful of wild
    hypotheses cannot make p_O vanish. Each side is floored.
    """
    floor = np.array([cfg.box_floor_trans_m] * 3 + [cfg.box_floor_rot] * 3)
    if cfg.outlier_density == "hull_box":
        sides = chart.max(axis=0) - chart.min(axis=0)
    else:
        sides = cfg.box_sigmas * _robust_scale(chart, np.zeros(6))
    sides = np.maximum(sides, floor)
    return float(np.exp(-np.log(sides).sum()))


def _block_cov(d: np.ndarray, w: np.ndarray, floor2: np.ndarray) -> np.ndarray:
    """Weighted block-diagonal covariance of (n, 6) deviations (eq. 13, blocks only)."""
    ws = w / w.sum()
    C = np.zeros((6, 6))
    C[:3, :3] = (d[:, :3] * ws[:, None]).T @ d[:, :3]
    C[3:, 3:] = (d[:, 3:] * ws[:, None]).T @ d[:, 3:]
    return C + np.diag(floor2)


def _block_inv_logdet(C: np.ndarray) -> tuple[np.ndarray, float]:
    Ci = np.zeros((6, 6))
    Ci[:3, :3] = np.linalg.inv(C[:3, :3])
    Ci[3:, 3:] = np.linalg.inv(C[3:, 3:])
    logdet = np.linalg.slogdet(C[:3, :3])[1] + np.linalg.slogdet(C[3:, 3:])[1]
    return Ci, float(logdet)


def em_se3(motions: SE3, cfg: EMConfig = EMConfig(), prior: Prior | None = None,
           rng: np.random.Generator | None = None) -> EMResult:
    """Robust mean motion of hypotheses by EM (Algorithm 1; eq. 9-14).

    Parameters
    ----------
    motions : SE3, shape (n,)   minimal-set hypotheses of T_prev_curr
    cfg : EMConfig
    prior : Prior, optional     the constant-velocity prediction (start); used only when at least
        ``cfg.prior_min_support`` hypotheses fall inside its 99 % ellipsoid, else the robust seed.

    Returns
    -------
    EMResult
    """
    n = len(motions)
    floor = np.array([cfg.box_floor_trans_m] * 3 + [cfg.box_floor_rot] * 3)
    floor2 = np.array([cfg.cov_floor_trans_m ** 2] * 3 + [cfg.cov_floor_rot ** 2] * 3)
    start = "seed"
    mean = cov = None
    if prior is not None:
        pc = convert_cov(prior.cov, prior.motion.quat_wxyz, prior.convention, "half_angle_right")
        pc = 0.5 * (pc + pc.T) + np.diag(floor2)
        d = _chart(prior.motion, motions)
        try:
            maha = np.einsum("ni,ij,nj->n", d, np.linalg.inv(pc), d)
            if int((maha < _CHI2_6_99).sum()) >= cfg.prior_min_support:
                mean, cov, start = prior.motion, pc, "prior"
        except np.linalg.LinAlgError:
            pass
    if mean is None:
        i0, scale = robust_seed(motions, cfg.seed_radius, floor, rng=rng)
        mean = motions[i0]
        cov = np.diag(scale ** 2)
    chart0 = _chart(mean, motions)
    p_o = outlier_density(chart0, cfg)
    log_po = np.log(p_o)
    p_i = cfg.p_inlier_start
    w = np.full(n, p_i)
    converged = False
    it = 0
    for it in range(1, cfg.max_iter + 1):
        # E-step (eq. 9-11), in log space
        d = _chart(mean, motions)
        Ci, logdet = _block_inv_logdet(cov)
        maha = np.einsum("ni,ij,nj->n", d, Ci, d)
        log_g = -3.0 * np.log(2.0 * np.pi) - 0.5 * logdet - 0.5 * maha
        a = np.log(p_i) + log_g
        b = np.log1p(-p_i) + log_po
        w = np.exp(a - np.logaddexp(a, b))
        if not w.sum() > 0:
            break
        # M-step: weighted mean on SE(3) (eq. 7, 8), covariance (eq. 13), mixing weight (eq. 14)
        new_mean, _ = weighted_mean(motions, w, start=mean, max_iter=cfg.mean_iter, tol=1e-13)
        step = np.linalg.norm(np.concatenate([new_mean.trans - mean.trans,
                                              Q.qlog_at(mean.quat_wxyz, new_mean.quat_wxyz)]))
        mean = new_mean
        cov = _block_cov(_chart(mean, motions), w, floor2)
        p_i = float(np.clip(w.sum() / n, 1e-6, 1.0 - 1e-9))
        if step < cfg.tol:
            converged = True
            break
    return EMResult(mean, cov, w, p_i, p_o, it, converged, start)

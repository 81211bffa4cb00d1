"""EM-SE(3): a Gaussian inlier class and a uniform outlier class on the tangent space of SE(3)
(METHOD.md section 3, the paper's Algorithm 1).

The work is O(n) in the number of hypotheses per iteration and does not touch the landmarks:
that is why EM-SE(3) stays flat as the number of landmarks grows (the paper's Fig. 3).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geometry import SE3, convert_cov, log_at
from ..chi2 import CHI2_6_99
from ..geometry import quaternion as Q
from .config import EMConfig, Prior

__all__ = ["EMResult", "em_se3", "robust_seed", "outlier_density"]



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
    """Tangent coordinates of the hypotheses relative to the mean: (v_i - v̄, log(q̄* q_i)), (n, 6).

    The plain reference (eq. 3, 5 through :func:`log_at`); the EM loop uses :func:`_chart_T`.
    """
    m = log_at(mean, motions)
    m[:, :3] -= mean.trans
    return m


def _chart_T(qbar: np.ndarray, vbar: np.ndarray, quatsT: np.ndarray, transT: np.ndarray,
             out: np.ndarray) -> np.ndarray:
    """:func:`_chart` in a transposed layout for the EM loop: quatsT (4, n), transT (3, n) and
    the result (6, n) written into ``out``; the relative quaternions ``q̄* ⊗ q_i`` are one
    (4, 4) @ (4, n) product, rows are contiguous, and the short-way sign follows sign(w)."""
    w, x, y, z = (float(c) for c in qbar)
    Lc = np.array([[w, x, y, z], [-x, w, z, -y], [-y, -z, w, x], [-z, y, -x, w]])
    rel = Lc @ quatsT  # q̄* ⊗ q_i, (4, n)
    sn = np.sqrt(rel[1] * rel[1] + rel[2] * rel[2] + rel[3] * rel[3])
    with np.errstate(invalid="ignore", divide="ignore"):
        factor = np.where(sn > 1e-8, np.arctan2(sn, np.abs(rel[0])) / sn, 1.0 + sn * sn / 6.0)
    np.copysign(factor, rel[0], out=factor)
    np.subtract(transT, vbar[:, None], out=out[:3])
    np.multiply(rel[1:], factor, out=out[3:])
    return out


def _robust_scale(z: np.ndarray, floor: np.ndarray) -> np.ndarray:
    med = np.median(z, axis=0)
    return np.maximum(1.4826 * np.median(np.abs(z - med), axis=0), floor)


def robust_seed(motions: SE3, radius: float, floor: np.ndarray, max_candidates: int = 600,
                rng: np.random.Generator | None = None, scale_radius: float | None = None,
                candidates: np.ndarray | None = None,
                local_from_candidates: bool = False) -> tuple[int, np.ndarray, np.ndarray]:
    """The hypothesis with the most neighbours within ``radius`` robust sigmas [ours].

    Coordinates are the tangent chart at the identity rotation (frame-to-frame rotations are far
    from pi), scaled per axis by 1.4826 MAD. With more than ``max_candidates`` hypotheses only a
    random subset are candidates (all hypotheses still count as neighbours); ``candidates`` (n,)
    bool restricts the candidates further (e.g. to the self-consistent hypotheses). Returns the index,
    the per-axis robust scale of all hypotheses (6,), and the per-axis robust scale of the
    seed's neighbours about the seed (6,): the spread of the mode, which outliers barely touch.
    """
    z = np.concatenate([motions.trans, Q.qlog(motions.quat_wxyz)], -1)
    scale = _robust_scale(z, floor)
    zn = z / scale
    n = zn.shape[0]
    cand = np.arange(n)
    if candidates is not None and candidates.any():
        cand = cand[candidates]
    if cand.size > max_candidates:
        rng = rng or np.random.default_rng(0)
        cand = rng.choice(cand, max_candidates, replace=False)
    zc = zn[cand]
    d2 = (zc * zc).sum(1)[:, None] + (zn * zn).sum(1)[None, :] - 2.0 * zc @ zn.T
    near = d2 < radius * radius
    best = int(np.argmax(near.sum(axis=1)))
    if scale_radius is not None and scale_radius != radius:
        near = d2 < scale_radius * scale_radius
    sel = near[best]
    if local_from_candidates and candidates is not None and (sel & candidates).sum() >= 3:
        sel = sel & candidates
    nbr = z[sel] - z[cand[best]]
    local = np.maximum(1.4826 * np.median(np.abs(nbr), axis=0), floor)
    return int(cand[best]), scale, local


def outlier_density(chart: np.ndarray, cfg: EMConfig, local_scale: np.ndarray | None = None) -> float:
    """The uniform outlier density p_O = 1 / volume of a box in the chart [ours].

    ``hull_box``: the box spanned by all hypotheses (the literal reading; it lets the inlier
    Gaussian swallow contaminated hypotheses from ~20-30 % outliers up). ``robust_box``: sides of
    ``box_sigmas`` robust sigmas (1.4826 MAD about the median) of all hypotheses per axis, so a
    handful of wild hypotheses cannot make p_O vanish (but contamination still inflates it).
    ``seed_box`` (default): sides of ``box_sigmas`` robust sigmas of the seed's neighbourhood
    (``local_scale``; with ``local_from_consistent``, of its self-consistent neighbours only),
    the spread of the mode itself, so p_O does not shrink as the outlier ratio grows. ``inlier_box``: re-evaluated from Σ_m at every iteration (kept for the study: it
    lets EM collapse onto a few near-identical hypotheses, since p_O then grows as Σ_m shrinks).
    Each side is floored.
    """
    floor = np.array([cfg.box_floor_trans_m] * 3 + [cfg.box_floor_rot] * 3)
    if cfg.outlier_density in ("hull_box", "inlier_box"):
        sides = chart.max(axis=0) - chart.min(axis=0)
    elif cfg.outlier_density == "seed_box":
        sides = cfg.box_sigmas * local_scale
    else:
        sides = cfg.box_sigmas * _robust_scale(chart, np.zeros(6))
    sides = np.maximum(sides, floor)
    return float(np.exp(-np.log(sides).sum()))


def _qmul_exp(q: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``q ⊗ exp(u)`` for a single quaternion (4,) and half-angle vector (3,), in scalar math."""
    ux, uy, uz = float(u[0]), float(u[1]), float(u[2])
    n = math.sqrt(ux * ux + uy * uy + uz * uz)
    c = math.cos(n)
    f = math.sin(n) / n if n > 1e-8 else 1.0 - n * n / 6.0
    bw, bx, by, bz = c, ux * f, uy * f, uz * f
    aw, ax, ay, az = (float(v) for v in q)
    r = np.array([aw * bw - ax * bx - ay * by - az * bz,
                  aw * bx + ax * bw + ay * bz - az * by,
                  aw * by - ax * bz + ay * bw + az * bx,
                  aw * bz + ax * by - ay * bx + az * bw])
    return r / math.sqrt(float(r @ r))


def em_se3(motions: SE3, cfg: EMConfig = EMConfig(), prior: Prior | None = None,
           rng: np.random.Generator | None = None,
           seed_candidates: np.ndarray | None = None) -> EMResult:
    """Robust mean motion of hypotheses by EM (Algorithm 1; eq. 9-14).

    Parameters
    ----------
    motions : SE3, shape (n,)   minimal-set hypotheses of T_prev_curr
    cfg : EMConfig
    prior : Prior, optional     the constant-velocity prediction (start); used only when at least
        ``cfg.prior_min_support`` hypotheses fall inside its 99 % ellipsoid, else the robust seed.
    seed_candidates : array of bool, shape (n,), optional
        Hypotheses allowed as the robust seed (for example those passing their own χ² test).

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
            if int((maha < CHI2_6_99).sum()) >= cfg.prior_min_support:
                mean, cov, start = prior.motion, pc, "prior"
        except np.linalg.LinAlgError:
            pass
    local = None
    if mean is None or cfg.outlier_density == "seed_box":
        i0, scale, local = robust_seed(motions, cfg.seed_radius, floor, rng=rng,
                                       scale_radius=cfg.scale_radius,
                                       candidates=seed_candidates,
                                       local_from_candidates=cfg.local_from_consistent)
        if mean is None:
            mean = motions[i0]
            cov = np.diag((local if cfg.outlier_density == "seed_box" else scale) ** 2)
    qbar, vbar = mean.quat_wxyz, mean.trans
    quatsT = np.ascontiguousarray(motions.quat_wxyz.T)
    transT = np.ascontiguousarray(motions.trans.T)
    D = _chart_T(qbar, vbar, quatsT, transT, np.empty((6, n)))  # (6, n), one row per axis
    d = D.T
    p_o = outlier_density(d, cfg, local)
    log_po = np.log(p_o)
    adaptive_po = cfg.outlier_density == "inlier_box"
    p_i = cfg.p_inlier_start
    w = np.full(n, p_i)
    diag_floor = np.diag(floor2)
    converged = False
    it = 0
    log_2pi3 = 3.0 * math.log(2.0 * math.pi)
    blocks = np.zeros((6, 6), dtype=bool)
    blocks[:3, :3] = blocks[3:, 3:] = True
    for it in range(1, cfg.max_iter + 1):
        # E-step (eq. 9-11) in log space. (Σ_m is block diagonal after the first M-step, but
        # its two blocks through geometry.covariance.inv3 made a call slower, 4.4 against
        # 3.9 ms for 293 hypotheses: one 6x6 LAPACK call beats numpy's per-op overhead here.)
        Ci = np.linalg.inv(cov)
        logdet = float(np.linalg.slogdet(cov)[1])
        if adaptive_po:  # box of box_sigmas inlier sigmas per axis, tied to the current Σ_m
            log_po = -float(np.log(np.maximum(cfg.box_sigmas * np.sqrt(np.diag(cov)), floor)).sum())
            p_o = math.exp(log_po)
        maha = ((Ci @ D) * D).sum(0)
        # I_i = p_I g_i / (p_I g_i + (1 - p_I) p_O) = 1 / (1 + exp(b - a_i))
        a = (math.log(p_i) - log_2pi3 - 0.5 * logdet) - 0.5 * maha  # log p_I + log N (eq. 11)
        b = math.log1p(-p_i) + log_po
        with np.errstate(over="ignore"):
            w = 1.0 / (1.0 + np.exp(b - a))
        wsum = float(w.sum())
        if not wsum > 0:
            break
        # M-step: weighted mean on SE(3) (eq. 7, 8; the E/M loop iterates it to its fixed point,
        # mean_iter inner steps per M-step), covariance (eq. 13, blocks only), p_I (eq. 14)
        step = np.zeros(6)
        for _ in range(cfg.mean_iter):
            du = (D @ w) / wsum
            qbar = _qmul_exp(qbar, du[3:])
            vbar = vbar + du[:3]
            step += du
            D = _chart_T(qbar, vbar, quatsT, transT, D)
        cov = np.where(blocks, (D * (w / wsum)) @ D.T, 0.0) + diag_floor
        p_i = min(max(wsum / n, 1e-6), 1.0 - 1e-9)
        if math.sqrt(float(step @ step)) < cfg.tol:
            converged = True
            break
    mean = SE3(qbar, vbar)
    return EMResult(mean, cov, w, p_i, p_o, it, converged, start)

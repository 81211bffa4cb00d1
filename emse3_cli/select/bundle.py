"""Two-view stereo bundle adjustment: the motion by the image-space ML cost, points marginalised
[ours].

The HEIV refit (METHOD.md section 4) minimises the first-order 3-D cost, whose covariances are
eq. 16 evaluated at measured (or fused) disparities; each weight correlates with its point's own
depth error, which biases the fitted translation along the track by O(σ²) (``scripts/
study_nees.py``). This module minimises the cost those covariances approximate, in the images:

    J(T) = Σ_i min_{P_i} Σ_j r_ij^T Σ_ij^-1 r_ij,   r_ij = u_ij - π_j(P_i)

over the two stereo measurements j of quad i, ``u = (x_l, y_l, x_r)`` at t-1 and at t, with π
the inverse of eq. 15 (the curr measurement sees ``T^-1 P``, T = T_prev_curr) and Σ_ij the
covariances eq. 16 propagates: the left feature's 2x2 eq. 18 covariance and the right feature's x
variance (any systematic disparity term already added to it). Like eq. 15, the model reads a
point's row from the left image only: y_r is not a measurement (its error is not independent of
y_l's: on the rendered loops, whose rectification is exact, reading it made the refit's per-frame
rotation error 12 % larger than HEIV's; on real images a rectification residual adds to it). So
HEIV's landmarks and this cost rest on the same numbers, and this one is their
exact χ² where HEIV's is its first-order 3-D image. Each P_i is held in inverse depth
``p = (x/z, y/z, 1/z)`` in the t-1 left camera: the t-1 prediction is linear in p (three
measurements, three unknowns), and a far point (1/z -> 0) stays well conditioned, so far points
inform rotation by their bearings without a depth cut.

Gauss-Newton on (T, p_1..p_N) with the points eliminated by the Schur complement: per iteration
one 6x6 solve and N closed-form 3x3 inverses, all batched. The motion's covariance is the inverse
of the Schur complement at the estimate (the points marginalised), in the ``rotvec_left``
convention, translation first: ``R <- Exp(δφ) R``, ``t <- t + δt``.

The same normal equations with one more common unknown, a disparity offset δ in every measured
x_r, give the offset's local profile at the estimate (``estimate_offset``): its slope and
curvature with motion and points marginalised, which :class:`emse3_cli.offset.OffsetEstimator`
combines over frames.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..geometry import SE3
from ..geometry import quaternion as Q
from ..geometry.covariance import inv2, inv3
from ..stereo import predict_curr, prev_jacobian

__all__ = ["BundleFit", "stereo_bundle_adjust", "measurement_weights"]


@dataclass(frozen=True)
class BundleFit:
    """Result of :func:`stereo_bundle_adjust`.

    motion : SE3 () T_prev_curr; cov : (6, 6) rotvec_left, translation first; cost : the
    image-space χ² at the estimate (≈ χ²(3N - 6) for N inlier quads); iterations : Gauss-Newton
    iterations run; n : quads used; used : (N,) bool, which of the input quads (in front of the
    t camera, and within the gate when one is given); offset, offset_var : with
    ``estimate_offset``, the Newton step of the disparity offset still in the observations from
    0 and its variance, px and px² (the local profile's minimum and inverse curvature, motion
    and points marginalised); else 0 and nan.
    """

    motion: SE3
    cov: np.ndarray
    cost: float
    iterations: int
    n: int
    used: np.ndarray
    offset: float = 0.0
    offset_var: float = float("nan")


def _quad(r: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``r_n^T w_n r_n`` for r (N, 3) and w (N, 3, 3), (N,), elementwise (numpy's stacked
    products cost several times more on such small blocks)."""
    return (w * r[:, :, None] * r[:, None, :]).sum(axis=(1, 2))


def measurement_weights(cov: np.ndarray) -> np.ndarray:
    """Information of a stereo measurement (x_l, y_l, x_r), (N, 3, 3), from the two 2x2 image
    covariances ``cov`` (N, 2, 2, 2), px² ([:, 0] left, [:, 1] right: its x variance only)."""
    w = np.zeros(cov.shape[:1] + (3, 3))
    w[:, :2, :2] = inv2(cov[:, 0])
    w[:, 2, 2] = 1.0 / cov[:, 1, 0, 0]
    return w


def stereo_bundle_adjust(obs_prev: np.ndarray, obs_curr: np.ndarray, cov_prev: np.ndarray,
                         cov_curr: np.ndarray, motion: SE3, calib, max_iter: int = 10,
                         tol: float = 1e-5, gate_chi2: float | None = None,
                         estimate_offset: bool = False) -> BundleFit:
    """Motion T_prev_curr minimising the image-space χ² of N stereo quads, points marginalised.

    Parameters
    ----------
    obs_prev, obs_curr : array (N, 4)   (x_l, y_l, x_r, y_r) at t-1 and t, absolute px, any
        disparity offset already applied (y_r is not read)
    cov_prev, cov_curr : array (N, 2, 2, 2)   the image covariances, px² (eq. 18)
    motion : SE3 ()   start (a HEIV refit: inside the basin)
    calib : StereoCalib
    max_iter, tol : Gauss-Newton cap; stop when the motion step (norm of (δt [m], δφ [rad]))
        falls below ``tol``
    gate_chi2 : drop the quads whose own image-space χ² at the start motion (3 dof: six
        measurements, three point coordinates; the point at one Gauss-Newton step from its
        t-1 measurement) exceeds this; None keeps all
    estimate_offset : also take the local profile of a disparity offset δ still in the
        observations, a seventh unknown common to all quads (the measured x_r of both frames
        predicted at ``π_r(P) + δ``): at the minimum in motion and points (δ = 0), the slope
        and Gauss-Newton curvature of the χ² in δ with motion and points marginalised, as
        ``offset`` (the Newton step) and ``offset_var`` (the inverse curvature). Taken at 0
        rather than iterated to the joint minimum, so that a frame where δ is barely
        observable (a hovering camera: a profile flat over pixels) gives its local slope, not a
        far minimum whose curvature no longer describes the profile at 0.

    The points start at their t-1 stereo measurement. A step that raises the cost is halved
    (up to 4 times); quads whose point is not in front of the t camera at the start are dropped.
    ``tol`` 1e-5 is 1 % of a frame's typical σ: from the HEIV start the third step is ~1e-6.
    The gate matters for far points: a temporal mismatch at 1 px of disparity has two 3-D
    covariances hundreds of metres long along two different rays, which span a plane where the
    3-D χ² sees no error, while its bearing is tens of pixels off (seen on the rendered long
    loop: one such quad held 94 % of the frame's image-space cost). Returns a :class:`BundleFit`.
    """
    f, b = calib.f, calib.baseline
    c = np.array([calib.cx, calib.cy, calib.cx])
    mp = np.asarray(obs_prev, float)[:, :3] - c
    mc = np.asarray(obs_curr, float)[:, :3] - c
    wp = measurement_weights(np.asarray(cov_prev, float))
    wc = measurement_weights(np.asarray(cov_curr, float))
    A = prev_jacobian(f, b)                              # t-1: u = A p
    hp = A.T @ wp @ A                                   # (N, 3, 3): the t-1 part of H_pp
    p = np.stack([mp[:, 0] / f, mp[:, 1] / f, (mp[:, 0] - mp[:, 2]) / (f * b)], -1)
    R, t = motion.rotation, motion.trans
    inputs = [mp, mc, wp, wc, hp]

    def linearise(R, t, p, with_offset=False):
        """Per quad: the image-space χ² (inf where the point is not in front of the t camera)
        and the Gauss-Newton blocks, H_pp^-1 (N, 3, 3), H_Gp (N, ng, 3), H_GG (N, ng, ng), the
        gradients b_p (N, 3) and b_G (N, ng) (J^T W r, J = d(prediction)/d(p, δt, δφ[, δ]))."""
        mp, mc, wp, wc, hp = inputs
        uc, v, q, iz, jq = predict_curr(p, R, t, f, b)
        rp, rc = mp - p @ A.T, mc - uc
        cost = np.where(q[:, 2] > 0, _quad(rp, wp) + _quad(rc, wc), np.inf)
        n, ng = len(p), 7 if with_offset else 6      # global unknowns: δt, δφ[, δ]
        # with G = (d uc / d q) R^T (N, 3, 3): d uc / d p = G [e_x, e_y, -t] (+ x_r's own
        # -f b / q_z), d uc / d δt = -p_z G, d uc / d δφ = G [v]_x, whose rows are g_k x v,
        # d uc / d δ = e_xr
        G = (jq.reshape(3 * n, 3) @ R.T).reshape(n, 3, 3)
        J = np.empty((n, 3, 3 + ng))                             # columns: p, δt, δφ[, δ]
        J[..., :2] = G[..., :2]
        J[..., 2] = -(G @ t)
        J[:, 2, 2] -= f * b * iz
        J[..., 3:6] = -p[:, 2, None, None] * G
        J[..., 6:9] = Q.cross3(G, v[:, None, :])
        if with_offset:
            J[..., 9] = 0.0
            J[:, 2, 9] = 1.0
        WJ = wc @ J                                              # (N, 3, 3 + ng)
        H = np.swapaxes(J, -1, -2) @ WJ                          # (N, 3 + ng, 3 + ng) per quad
        gi = WJ[:, 0] * rc[:, :1] + WJ[:, 1] * rc[:, 1:2] + WJ[:, 2] * rc[:, 2:]   # (N, 3 + ng)
        wrp = wp[..., 0] * rp[:, :1] + wp[..., 1] * rp[:, 1:2] + wp[..., 2] * rp[:, 2:]   # W_p r_p
        bp = gi[:, :3] + wrp @ A
        HGp, HGG, bG = H[:, 3:, :3], H[:, 3:, 3:], gi[:, 3:]
        if with_offset:                      # the t-1 measurement's x_r row also reads δ
            HGp[:, 6] += wp[:, 2] @ A
            HGG[:, 6, 6] += wp[:, 2, 2]
            bG[:, 6] += wrp[:, 2]
        return cost, inv3(hp + H[:, :3, :3]), HGp, HGG, bp, bG

    def schur(lin):
        """The reduced normal equations of the global unknowns, S (ng, ng) and g (ng,)."""
        _, Hi, HTp, HTT, bp, bT = lin
        HTpHi = HTp @ Hi
        n, ng = HTp.shape[:2]
        S = HTT.sum(axis=0) - (np.swapaxes(HTpHi, 0, 1).reshape(ng, 3 * n)
                               @ np.swapaxes(HTp, 0, 1).reshape(ng, 3 * n).T)
        return S, bT.sum(axis=0) - (HTpHi * bp[:, None, :]).sum(axis=(0, 2))

    lin = linearise(R, t, p)
    # each quad's own χ² at the start motion, its point at the Gauss-Newton minimum: the
    # t-1 start point minus the reduction one point step predicts, b_p^T H_pp^-1 b_p
    own = lin[0] - np.einsum("ni,nij,nj->n", lin[4], lin[1], lin[4])
    used = np.isfinite(lin[0])
    if gate_chi2 is not None:
        used &= own < gate_chi2
    n = int(used.sum())
    if n < 3:
        raise ValueError(f"stereo_bundle_adjust needs at least 3 quads in front (and within the "
                         f"gate), got {n}")
    inputs = [x[used] for x in inputs]
    p, lin = p[used], tuple(x[used] for x in lin)
    cost = float(lin[0].sum())
    it = 0
    for it in range(1, max_iter + 1):
        S, g = schur(lin)
        dT = np.linalg.solve(S, g)
        _, Hi, HTp, _, bp, _ = lin
        dp = (Hi * (bp - dT @ HTp)[:, None, :]).sum(axis=2)
        step = 1.0
        for _ in range(5):
            Rn = Q.q_to_matrix(Q.rotvec_to_q(step * dT[3:])) @ R
            tn, pn = t + step * dT[:3], p + step * dp
            lin_n = linearise(Rn, tn, pn)
            cn = float(lin_n[0].sum())
            if cn <= cost * (1 + 1e-12):
                break
            step *= 0.5
        else:
            break   # no step lowers the cost: at the minimum to numerical precision
        R, t, p, cost, lin = Rn, tn, pn, cn, lin_n
        if step * np.linalg.norm(dT) < tol:
            break
    # the inverse Schur complement at the estimate; with the offset column, its motion block is
    # the same Schur complement (δ held), so one linearisation serves both
    S, g = schur(linearise(R, t, p, with_offset=True)) if estimate_offset else schur(lin)
    cov = np.linalg.inv(S[:6, :6])
    fit = BundleFit(SE3(Q.qcanon(Q.matrix_to_q(R)), t), 0.5 * (cov + cov.T), cost, it, n, used)
    if not estimate_offset:
        return fit
    C = np.linalg.inv(S)
    return replace(fit, offset=float(C[6] @ g), offset_var=float(C[6, 6]))

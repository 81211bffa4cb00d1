"""Disparity-offset self-calibration and the systematic disparity term (METHOD.md section 7) [ours].

The calibration and the images can disagree by a fraction of a pixel of disparity; that part of
the disparity error is common to all points and dominates a far point's depth
(δz ≈ z^2 δd / (f b)). This stage holds the three pieces the run applies to the quads of a
frame:

* :func:`apply_disparity_offset`: the current offset estimate δ̂ added to every disparity;
* :class:`OffsetEstimator`: δ̂ estimated online from the HEIV cost of each frame's inlier
  landmarks, with a robust combination over frames and an honest uncertainty;
* :func:`add_disparity_variance`: the systematic part as extra x_r variance in eq. 16, so far
  points inform rotation (their bearing) and hardly the translation (their depth).

numpy only; the pipeline (:mod:`emse3_cli.pipeline`) calls them per frame.
"""
from __future__ import annotations

import numpy as np

from .geometry import SE3
from .geometry.covariance import inv2, inv3
from .hypotheses import heiv_batch, heiv_fit
from .select.scoring import mahalanobis2
from .stereo import landmarks_from_matches, predict_curr, prev_jacobian
from .types import Matches

__all__ = ["OffsetEstimator", "apply_disparity_offset", "add_disparity_variance"]

_CHI2_3_99 = 11.345   # χ²(3) 99 % quantile: landmark residual gate of the offset estimator


def apply_disparity_offset(m: Matches, offset_px: float, min_disparity_px: float) -> Matches:
    """Add ``offset_px`` to every disparity (x_r -> x_r - offset) of both halves of the quads.

    Quads whose corrected disparity at t-1 or t falls below ``min_disparity_px`` are dropped.
    """
    if offset_px == 0.0 or len(m) == 0:
        return m
    prev = np.array(m.prev)
    curr = np.array(m.curr)
    prev[:, 2] -= offset_px
    curr[:, 2] -= offset_px
    keep = ((prev[:, 0] - prev[:, 2]) >= min_disparity_px) & \
           ((curr[:, 0] - curr[:, 2]) >= min_disparity_px)
    return Matches(prev[keep], curr[keep], m.cov_prev[keep], m.cov_curr[keep])


class OffsetEstimator:
    """Online self-calibration of a constant disparity offset δ (px) [ours].

    A disparity bias δ between calibration and images scales each landmark's depth differently
    (z ≈ f b / (d + δ)), so a wrong δ makes the two landmark sets of a frame non-rigid: the HEIV
    cost J (METHOD.md section 4, the first-order image-space χ² after eliminating the points)
    of the inlier landmarks, minimised over the motion, is a profile likelihood of δ.

    Per frame, the selector's inliers are re-gated at δ̂ (χ²_3 99 % on the ML residual of the
    estimate), so the set does not depend on the selector, and refitted with HEIV; J_k is
    evaluated at δ̂ - h, δ̂, δ̂ + h (a few HEIV steps from the refit each) and the parabola
    ``J_k(δ) ≈ a_k (δ - δ_k)^2 + c_k`` through the three values is kept: frame k's own minimum
    δ_k with variance ``1 / a_k`` (J is a χ², -2 log-likelihood).

    The estimate combines them robustly (Huber, c = 2, on the standardised residuals
    ``(δ_k - δ̂) sqrt(a_k)``, a few reweighting steps over all frames so far) with a Gaussian
    prior at the configured offset δ0: ``δ̂ = (δ0/σ0^2 + Σ w_k a_k δ_k) / (1/σ0^2 + Σ w_k a_k)``,
    so a frame with moving objects or a bad refit cannot drag it. ``max_px`` only bounds it as a
    sanity limit (the default, 5 px, is far beyond any calibration this fits).

    Its uncertainty (:attr:`sigma`): consecutive frames share most of their landmarks, so the
    summed curvature counts the same evidence several times and ``1 / sqrt(Σ a_k)`` is far too
    small. :attr:`sigma` is the larger of that and the spread of the frames' minima about δ̂
    divided by their effective number, ``n_eff = n_w (1 - ρ) / (1 + ρ)`` with ρ their lag-1
    correlation and n_w the Kish count of the weights (AR(1) variance of a mean), times
    :attr:`SMALL_SAMPLE`; before 3 frames, the curvature variance times ``block``, a guess on
    the safe side. :attr:`converged` is set once sigma is below ``converged_sigma_px`` (and at
    least ``3 block`` frames informed it).

    Frames add nothing when their parabola is not convex (δ unobservable, e.g. a still camera)
    or when the cost per degree of freedom at the parabola's minimum, J_min / (3 n - 6), exceeds
    ``max_chi2_dof``: with residuals larger than the modelled noise the first-order profile
    prefers pushing landmarks away (larger covariances, smaller J) and is biased towards
    negative δ. Seen with ORB keypoints (J/dof ≈ 1.2; estimates -0.2 to -0.7 px that worsen the
    end point), against SIFT's J/dof ≈ 0.3 and +0.11 px on KITTI 06.

    Parameters
    ----------
    start_px, step_px, prior_sigma_px, max_px : float   δ0, h, σ0, sanity bound; px
    min_disparity_px : float   only landmarks with a larger disparity (px) at t-1 and t are used
    max_chi2_dof : float   the noise-model check above
    block : int   frames: before 3 frames the variance is the curvature bound times this, and
        at least 3 x this many frames must inform the estimate before it counts as converged
    converged_sigma_px : float   sigma below which the estimate counts as converged, px
    """

    HUBER_C = 2.0
    #: variance factor of the correlation-corrected spread: the lag-1 correlation estimated
    #: from ~100 frames is biased low (a Monte-Carlo of AR(1) minima, rho up to 0.9, needs 1.5
    #: for 2-sigma coverage of ~92-98 %)
    SMALL_SAMPLE = 1.5

    def __init__(self, start_px: float, step_px: float, prior_sigma_px: float, max_px: float,
                 min_disparity_px: float = 0.0, max_chi2_dof: float = 1.0, block: int = 10,
                 converged_sigma_px: float = 0.02):
        self.d0, self.h, self.w0, self.max = start_px, step_px, 1.0 / prior_sigma_px ** 2, max_px
        self.dmin = min_disparity_px
        self.max_chi2_dof = max_chi2_dof
        self.block = int(block)
        self.converged_sigma = float(converged_sigma_px)
        self.skipped = 0
        self.a_k: list[float] = []   # per-frame curvature a_k, 1/px^2
        self.d_k: list[float] = []   # per-frame minimum δ_k, px
        #: the first-order (HEIV cost) profile's minimum of the same frames, px: a diagnostic
        #: (scripts/study_offset_bias.py), not part of the estimate or of a checkpoint
        self.d_first_order: list[float] = []
        self.n_updates = 0           # update calls (estimated frames) so far
        self.value = start_px
        self.converged_at: int | None = None   # update count at which sigma fell below the bound
        self._variance = self._variance_of(np.ones(0))   # changes only with the evidence

    @property
    def frames(self) -> int:
        """Frames that informed the estimate."""
        return len(self.a_k)

    def _combine(self, a: np.ndarray, d: np.ndarray, start: float) -> tuple[float, np.ndarray]:
        """Huber-weighted combination of per-frame minima with the prior; (δ̂, weights)."""
        est = start
        w = np.ones_like(a)
        for _ in range(4):
            r = np.abs(d - est) * np.sqrt(a)
            w = np.minimum(1.0, self.HUBER_C / np.maximum(r, 1e-12))
            est = float((self.w0 * self.d0 + np.sum(w * a * d)) / (self.w0 + np.sum(w * a)))
        return est, w

    def _variance_of(self, w: np.ndarray) -> float:
        """The estimate's variance, px^2, for the Huber weights ``w`` of the frames at δ̂: the
        larger of the curvature bound and the spread of the frames' minima corrected for their
        correlation (class docstring)."""
        a = np.asarray(self.a_k)
        if len(a) < 3:
            return self.block / (self.w0 + float(np.sum(a)))
        d = np.asarray(self.d_k)
        v_curv = 1.0 / (self.w0 + float(np.sum(w * a)))
        W = w * a / np.sum(w * a)
        r = d - float(np.sum(W * d))
        rho = float(np.clip(np.sum(r[1:] * r[:-1]) / max(np.sum(r * r), 1e-300), 0.0, 0.99))
        n_kish = 1.0 / float(np.sum(W ** 2))        # effective count of the weighted frames
        n_eff = max(n_kish * (1.0 - rho) / (1.0 + rho), 1.0)
        spread = float(np.sum(W * r * r)) * n_kish / max(n_kish - 1.0, 1.0)
        v_ar = self.SMALL_SAMPLE * spread / n_eff
        v_ar = 1.0 / (1.0 / max(v_ar, 1e-300) + self.w0)    # the prior's information counts
        return max(v_curv, v_ar)

    @property
    def variance(self) -> float:
        """The estimate's variance, px^2 (:meth:`_variance_of` at the current estimate)."""
        return self._variance

    def add(self, d_k: float, a_k: float) -> float:
        """Add one frame's parabola (minimum ``d_k`` px, curvature ``a_k`` 1/px^2) and update
        δ̂, its variance and the convergence; returns δ̂."""
        self.a_k.append(float(a_k))
        self.d_k.append(float(d_k))
        est, w = self._combine(np.asarray(self.a_k), np.asarray(self.d_k), self.value)
        self.value = float(np.clip(est, -self.max, self.max))
        self._variance = self._variance_of(w)
        if self.converged_at is None and len(self.a_k) >= 3 * self.block \
                and self.sigma < self.converged_sigma:
            self.converged_at = self.n_updates
        return self.value

    @property
    def sigma(self) -> float:
        """sqrt(:attr:`variance`), px."""
        return float(np.sqrt(self.variance))

    @property
    def converged(self) -> bool:
        return self.converged_at is not None

    #: what changes as frames are added (:meth:`state`, :meth:`restore`)
    _STATE = ("skipped", "a_k", "d_k", "n_updates", "value", "converged_at")

    def state(self) -> dict:
        """The accumulated evidence (plain floats, ints and lists), for a checkpoint."""
        return {k: (list(getattr(self, k)) if isinstance(getattr(self, k), list)
                    else getattr(self, k)) for k in self._STATE}

    def restore(self, state: dict) -> None:
        """Continue from :meth:`state` of an estimator with the same parameters."""
        for k in self._STATE:
            v = state[k]
            setattr(self, k, list(v) if isinstance(v, list) else v)
        _, w = self._combine(np.asarray(self.a_k), np.asarray(self.d_k), self.value)
        self._variance = self._variance_of(w)

    def update(self, matches: Matches, inliers: np.ndarray, motion: SE3, calib,
               bias_correction: bool, min_disparity_px: float) -> float:
        """Add one frame: quads at offset 0, inlier mask (N,), estimate T_prev_curr. Returns δ̂."""
        self.n_updates += 1
        d = self.value
        h = self.h
        disp = np.minimum(matches.prev[:, 0] - matches.prev[:, 2],
                          matches.curr[:, 0] - matches.curr[:, 2])
        use = np.asarray(inliers, bool) & (disp + d - h > max(min_disparity_px, self.dmin))
        if use.sum() < 12:
            return self.value
        m = matches.subset(use)
        # a selector-independent inlier set and motion: gate at δ̂ (χ²_3 99 %), HEIV refit
        lms = landmarks_from_matches(apply_disparity_offset(m, d, 0.0), calib, bias_correction)
        gate = mahalanobis2(motion, lms) < _CHI2_3_99
        if gate.sum() < 12:
            return self.value
        m = m.subset(gate)
        fit = heiv_fit(lms.subset(gate), start=motion, max_iter=6, tol=1e-10)  # starts near J min
        xs = np.array([d - h, d, d + h])
        J = np.empty(3)
        J[1] = fit.cost
        # the two neighbouring offsets as one HEIV batch (each problem of a batch is fitted
        # independently: the same costs as two separate fits)
        lx = [landmarks_from_matches(apply_disparity_offset(m, xs[i], 0.0), calib,
                                     bias_correction) for i in (0, 2)]
        nb = heiv_batch(np.stack([l.curr for l in lx]), np.stack([l.prev for l in lx]),
                        np.stack([l.cov_curr for l in lx]), np.stack([l.cov_prev for l in lx]),
                        q0=np.repeat(fit.motion.quat_wxyz[None], 2, axis=0), max_iter=3,
                        tol=1e-10)
        J[0], J[2] = nb.cost
        if not np.all(np.isfinite(J)):
            return self.value
        a1 = (J[0] - 2 * J[1] + J[2]) / (2 * h * h)
        if a1 <= 0:
            return self.value
        j_min = J[1] - ((J[2] - J[0]) / (2 * h)) ** 2 / (4 * a1)   # the parabola's minimum
        if not j_min <= self.max_chi2_dof * (3 * int(gate.sum()) - 6):
            self.skipped += 1   # residuals beyond the noise model: the profile is biased
            return self.value
        # the profile itself from the image-space χ² at the three HEIV motions (its minimum in
        # δ is not moved by the weight-error correlation of the first-order cost)
        per = image_space_cost(m, SE3.stack([nb.motions[0], fit.motion, nb.motions[1]]), xs,
                               calib)
        E = per[:, np.isfinite(per).all(axis=0)].sum(axis=1)   # the quads that stay in front
        a = (E[0] - 2 * E[1] + E[2]) / (2 * h * h)
        if a <= 0:
            return self.value
        b = (E[2] - E[0]) / (2 * h) - 2 * a * d
        self.d_first_order.append(d - (J[2] - J[0]) / (4 * h * a1))
        return self.add(-b / (2 * a), a)


def image_space_cost(m: Matches, motions: SE3, offsets: np.ndarray, calib,
                     iterations: int = 1) -> np.ndarray:
    """The image-space χ² of the quads ``m`` under K hypotheses (motion, disparity offset), each
    landmark's point re-estimated for it [ours].

    ``J(T, δ) = Σ_i min_P Σ_j r_ij^T Σ_ij^-1 r_ij`` over the four features j of quad i (left and
    right at t-1 and t), ``r = u_measured - π_j(P)`` with π the inverse of eq. 15 and the right
    x predicted at ``x_r + δ`` (the measured disparity is δ short); the curr features see
    ``T^-1 P``. Σ_ij are the eq. 18 image covariances, which do not depend on δ. Each P is
    held as inverse depth, (x/z, y/z, 1/z) in the t-1 left camera, where the t-1 predictions are
    linear and a far point stays well conditioned; the minimum is taken by ``iterations``
    Gauss-Newton steps from the t-1 stereo measurement at δ (one step already puts the offset
    parabola's minimum within 3e-5 px of the converged one at 0.3 px of noise).

    The HEIV cost (section 4) is this χ² to first order only: its 3-D covariances are eq. 16
    evaluated at the measured disparities, so a point measured too far weighs too little, and
    the first-order profile's minimum in δ moves by O(σ²) towards negative offsets (-0.005 px at
    0.1 px noise, -0.07 px at 0.3 px on the synthetic KITTI scene; ``scripts/
    study_offset_bias.py``). This one moves by +0.004 and +0.012 px there.

    Parameters
    ----------
    m : Matches, N quads, px; covariances (N, 2, 2, 2), px²
    motions : SE3 (K,)   T_prev_curr per hypothesis
    offsets : array (K,)   δ per hypothesis, px
    calib : StereoCalib

    Returns
    -------
    array (K, N)   each quad's χ² per hypothesis (dimensionless; summed over the quads ≈ χ² with
    5N - 6 dof at the truth); not finite where a point left the front of a camera
    """
    f, b = calib.f, calib.baseline
    k = len(offsets)
    wp, wc = (np.zeros((m.prev.shape[0], 4, 4)) for _ in range(2))   # weights of each side's
    for w, cov in ((wp, m.cov_prev), (wc, m.cov_curr)):              # 4 coordinates
        w[:, :2, :2] = inv2(cov[:, 0])
        w[:, 2:, 2:] = inv2(cov[:, 1])
    c = np.array([calib.cx, calib.cy, calib.cx, calib.cy])
    shift = np.zeros((k, 1, 4))
    shift[:, 0, 2] = offsets
    meas_p = m.prev[None] - c - shift                                    # (K, N, 4)
    meas_c = m.curr[None] - c - shift
    # start: the t-1 measurement, p = (x/z, y/z, 1/z) = (x_l / f, y_l / f, (d + δ) / (f b))
    p = np.stack([meas_p[..., 0] / f, meas_p[..., 1] / f,
                  (meas_p[..., 0] - meas_p[..., 2]) / (f * b)], -1)
    # t-1 predictions are linear in p: u = A p, so their Gauss-Newton part is fixed
    A = prev_jacobian(f, b, rows=4)
    h_prev = A.T @ wp @ A                                                # (N, 3, 3)
    R = motions.rotation                                                 # (K, 3, 3)
    # t: q = R^T ((x/z, y/z, 1) - t / z), the curr point times 1/z; dq/dp = R^T [e_x, e_y, -t]
    dq = np.swapaxes(R, -1, -2) @ np.concatenate(
        [np.broadcast_to(np.eye(3)[:, :2], (k, 3, 2)), -motions.trans[:, :, None]], -1)
    dq = dq[:, None]                                                     # (K, 1, 3, 3)
    for it in range(iterations + 1):
        uc, _, q, iz, jq = predict_curr(p, R, motions.trans, f, b, rows=4)
        rp = (meas_p - p @ A.T)[..., None]                               # (K, N, 4, 1)
        rc = (meas_c - uc)[..., None]
        wrp, wrc = wp @ rp, wc @ rc
        if it == iterations:
            chi2 = (rp * wrp).sum(axis=(2, 3)) + (rc * wrc).sum(axis=(2, 3))
            return np.where(q[..., 2] > 0, chi2, np.inf)
        jc = jq @ dq
        jc[..., 2, 2] -= f * b * iz                                      # x_r's own -b / z term
        jct = np.swapaxes(jc, -1, -2)
        p = p + (inv3(h_prev + jct @ wc @ jc) @ (A.T @ wrp + jct @ wrc))[..., 0]


def add_disparity_variance(m: Matches, var_px2: float) -> Matches:
    """Quads whose right-image x variance (both halves) holds ``var_px2`` more (px^2): an
    independent per-point stand-in for a systematic disparity error of that variance [ours].

    Through eq. 16 the extra term is ``var · J_r e_x e_x^T J_r^T`` with the x_r column of the
    triangulation Jacobian ``∂v/∂x_r = (b / d^2) (x_l - c_x, y_l - c_y, f) = (z / d) · v / z``:
    it lies along the point's ray v and has the standard deviation ``z^2 σ / (f b)``. A far point
    keeps its bearing (the covariance across the ray is the image noise's) and loses its depth,
    so HEIV, EM-SE(3), the RANSAC score and the refits, which all read the landmark or image
    covariances, weigh it as rotation evidence without a hard depth cut.
    """
    if var_px2 <= 0.0 or len(m) == 0:
        return m
    cp = np.array(m.cov_prev)
    cc = np.array(m.cov_curr)
    cp[:, 1, 0, 0] += var_px2
    cc[:, 1, 0, 0] += var_px2
    return Matches(m.prev, m.curr, cp, cc)

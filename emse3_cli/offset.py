"""Disparity-offset self-calibration and the systematic disparity term (METHOD.md section 7) [ours].

The calibration and the images can disagree by a fraction of a pixel of disparity; that part of
the disparity error is common to all points and dominates a far point's depth
(δz ≈ z^2 δd / (f b)). This stage holds the three pieces the run applies to the quads of a
frame:

* :func:`apply_disparity_offset`: the current offset estimate δ̂ added to every disparity;
* :class:`OffsetEstimator`: δ̂ estimated online from the image-space χ² of each frame's inlier
  quads, with a robust combination over frames and an honest uncertainty;
* :func:`add_disparity_variance`: the systematic part as extra x_r variance in eq. 16, so far
  points inform rotation (their bearing) and hardly the translation (their depth).

numpy only; the pipeline (:mod:`emse3_cli.pipeline`) calls them per frame.
"""
from __future__ import annotations

import numpy as np

from .chi2 import CHI2_3_99
from .geometry import SE3
from .hypotheses import heiv_batch, heiv_fit
from .select.scoring import mahalanobis2
from .select.bundle import stereo_bundle_adjust
from .stereo import landmarks_from_matches
from .types import Matches

__all__ = ["OffsetEstimator", "apply_disparity_offset", "add_disparity_variance"]

#: Student's t 97.5 % quantiles, 1 .. 30 degrees of freedom (the last stands for more)
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
         2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
         2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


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
    (z ≈ f b / (d + δ)), so a wrong δ makes the two landmark sets of a frame non-rigid: the
    image-space χ² of the inlier quads (eq. 18 covariances), minimised over the motion and the
    points, is a profile likelihood of δ.

    Per frame, the selector's inliers are re-gated at δ̂ (χ²_3 99 % on the ML residual of the
    estimate), so the set does not depend on the selector, and adjusted in the images at δ̂
    (:func:`emse3_cli.select.bundle.stereo_bundle_adjust` from the estimate): motion and points
    at their minimum, δ then enters as a seventh unknown common to all quads (the measured x_r
    of both frames predicted at ``π_r(P) + δ``), and the Gauss-Newton slope and curvature of
    the χ² in δ, motion and points marginalised, give the frame's parabola
    ``J_k(δ) ≈ a_k (δ - δ_k)^2 + c_k`` about δ̂: δ_k is δ̂ plus the Newton step, with variance
    ``1 / a_k`` (J is a χ², -2 log-likelihood). It is the local profile at δ̂, not the joint
    minimum: a frame where δ is barely observable (a hovering camera) then adds its slope at
    δ̂, while the joint minimum of a profile flat over pixels lands far away with a curvature
    that no longer describes it there (EuRoC V1_01's first 95 frames ended at -0.73 px that
    way, against -0.02 px). The weights are the eq. 18 image covariances, which do not depend
    on δ, so unlike the first-order HEIV cost (eq. 16 at the measured disparities,
    :meth:`first_order_minimum`) the minimum is not moved by the weights' correlation with the
    depth errors. The quads' own noise is used, without the systematic term
    :func:`add_disparity_variance` adds for the motion.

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
    the safe side. That is the statistical variance of the pooled constant (:attr:`stat_sigma`).
    On a real rig one constant also absorbs what varies over the clip (rectification residuals,
    lens distortion left over, a disparity error that varies over the image): with
    ``segment_frames`` > 0 the frames are cut into consecutive segments of that many and the
    between-segment variance τ² of the segments' estimates (DerSimonian-Laird, each segment's
    own variance the statistical one scaled by its share of the curvature) is added,
    ``σ² = σ_stat² + τ²``: the spread a constant for the next segment of the clip can have, not
    divided by the number of segments (:meth:`between_segments`). Where the segments agree (the
    rendered world) τ² is 0. :attr:`converged` is set once the statistical sigma is below
    ``converged_sigma_px`` (and at least ``3 block`` frames informed it): the pooled estimate
    has settled, whatever the rig's spread.

    Frames add nothing when the adjustment fails or its δ has no finite variance, and when
    the cost per degree of freedom at the parabola's minimum, J_min / (3 n - 7), exceeds
    ``max_chi2_dof``:
    residuals larger than the modelled noise mean a biased profile (the first-order profile,
    for one, then prefers pushing landmarks away, larger covariances and smaller J, towards
    negative δ; seen with ORB keypoints: J/dof ≈ 1.2, estimates -0.2 to -0.7 px that worsen
    the end point, against SIFT's J/dof ≈ 0.3 and +0.11 px on KITTI 06). A still camera leaves
    δ unobservable: its variance is huge and its weight nil.

    Parameters
    ----------
    start_px, step_px, prior_sigma_px, max_px : float   δ0, h, σ0, sanity bound; px (h: the
        disparity margin below, and the half-width of :meth:`first_order_minimum`'s parabola)
    min_disparity_px : float   only landmarks with a larger disparity (px) at t-1 and t, at
        δ̂ - h, are used
    max_chi2_dof : float   the noise-model check above
    block : int   frames: before 3 frames the variance is the curvature bound times this, and
        at least 3 x this many frames must inform the estimate before it counts as converged
    converged_sigma_px : float   statistical sigma below which the estimate counts as
        converged, px
    segment_frames : int   frames per segment of the between-segment term (0: none, the
        statistical variance alone); it counts once three segments informed the estimate
    """

    HUBER_C = 2.0
    #: variance factor of the correlation-corrected spread: the lag-1 correlation estimated
    #: from ~100 frames is biased low (a Monte-Carlo of AR(1) minima, rho up to 0.9, needs 1.5
    #: for 2-sigma coverage of ~92-98 %)
    SMALL_SAMPLE = 1.5

    def __init__(self, start_px: float, step_px: float, prior_sigma_px: float, max_px: float,
                 min_disparity_px: float = 0.0, max_chi2_dof: float = 1.0, block: int = 10,
                 converged_sigma_px: float = 0.02, segment_frames: int = 0):
        self.d0, self.h, self.w0, self.max = start_px, step_px, 1.0 / prior_sigma_px ** 2, max_px
        self.dmin = min_disparity_px
        self.max_chi2_dof = max_chi2_dof
        self.block = int(block)
        self.converged_sigma = float(converged_sigma_px)
        self.segment = int(segment_frames)
        self._v_stat = 0.0
        self.skipped = 0
        self.a_k: list[float] = []   # per-frame curvature a_k, 1/px^2
        self.d_k: list[float] = []   # per-frame minimum δ_k, px
        self.n_updates = 0           # update calls (estimated frames) so far
        self.value = start_px
        self.converged_at: int | None = None   # update count at which sigma fell below the bound
        self._variance = self._total_variance(np.ones(0))   # changes only with the evidence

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
        v_ar = self._ar_variance(W, d - float(np.sum(W * d)))
        v_ar = 1.0 / (1.0 / max(v_ar, 1e-300) + self.w0)    # the prior's information counts
        return max(v_curv, v_ar)

    def _ar_variance(self, W: np.ndarray, r: np.ndarray) -> float:
        """Variance, px^2, of the weighted mean (weights ``W``, summing to 1) of frames whose
        residuals about it are ``r`` (px): the spread over the AR(1) effective count, times
        :attr:`SMALL_SAMPLE` (class docstring)."""
        rho = float(np.clip(np.sum(r[1:] * r[:-1]) / max(np.sum(r * r), 1e-300), 0.0, 0.99))
        n_kish = 1.0 / float(np.sum(W ** 2))        # effective count of the weighted frames
        n_eff = max(n_kish * (1.0 - rho) / (1.0 + rho), 1.0)
        spread = float(np.sum(W * r * r)) * n_kish / max(n_kish - 1.0, 1.0)
        return self.SMALL_SAMPLE * spread / n_eff

    def between_segments(self, w: np.ndarray, v_stat: float) -> float:
        """τ², px^2: the between-segment variance of the offset (class docstring).

        The informing frames are cut into ``m = n // segment_frames`` consecutive segments (the
        last takes the remainder); segment j's estimate is ``y_j = Σ w a δ / Σ w a`` over its
        frames (Huber weights ``w`` of the pooled fit) and its variance
        ``v_j = v_within Σ_all w a / Σ_j w a``: the within-segment variance of the pooled mean
        (the larger of the curvature bound and the correlation-corrected spread of the frames
        about their own segment's estimate, :meth:`_ar_variance`) scaled by the segment's share
        of the curvature; the pooled ``v_stat`` would hold the wander itself. DerSimonian-Laird:
        ``Q = Σ (y_j - ȳ)^2 / v_j`` about the inverse-variance mean ȳ and
        ``τ² = max(0, (Q - (m - 1)) / (S1 - S2 / S1))``, ``S1 = Σ 1/v_j``, ``S2 = Σ 1/v_j^2``,
        times ``(t_{0.975, m-1} / 1.96)^2`` (τ² from a few segments is itself uncertain).
        0 with fewer than three segments or ``segment_frames`` 0."""
        n = len(self.a_k)
        m = n // self.segment if self.segment > 0 else 0
        if m < 3 or not v_stat > 0:
            return 0.0
        wa = w * np.asarray(self.a_k)
        wd = wa * np.asarray(self.d_k)
        seg = np.minimum(np.arange(n) // self.segment, m - 1)
        s_a = np.bincount(seg, wa, m)
        if not np.all(s_a > 0):
            return 0.0
        y = np.bincount(seg, wd, m) / s_a
        tot = float(np.sum(wa))
        r = np.asarray(self.d_k) - y[seg]                # about the frame's own segment
        v_within = max(1.0 / (self.w0 + tot), self._ar_variance(wa / tot, r))
        u = s_a / (v_within * tot)                       # 1 / v_j
        ybar = float(np.sum(u * y) / np.sum(u))
        q = float(np.sum(u * (y - ybar) ** 2))
        s1, s2 = float(np.sum(u)), float(np.sum(u * u))
        tau2 = max(0.0, (q - (m - 1)) / (s1 - s2 / s1))
        # τ² from m segments is itself uncertain: its 95 % t-quantile with m - 1 degrees of
        # freedom against the normal's (a prediction interval, Higgins et al. 2009)
        return tau2 * (_T975[min(m - 1, len(_T975)) - 1] / 1.96) ** 2

    def _total_variance(self, w: np.ndarray) -> float:
        """σ_stat² (kept as ``_v_stat``) plus the between-segment τ², px^2."""
        self._v_stat = self._variance_of(w)
        return self._v_stat + self.between_segments(w, self._v_stat)

    @property
    def variance(self) -> float:
        """The estimate's variance, px^2: :meth:`_variance_of` at the current estimate plus the
        between-segment term (:meth:`between_segments`)."""
        return self._variance

    @property
    def stat_sigma(self) -> float:
        """The statistical sigma of the pooled constant alone, px (no between-segment term)."""
        return float(np.sqrt(self._v_stat))

    def add(self, d_k: float, a_k: float) -> float:
        """Add one frame's parabola (minimum ``d_k`` px, curvature ``a_k`` 1/px^2) and update
        δ̂, its variance and the convergence; returns δ̂."""
        self.a_k.append(float(a_k))
        self.d_k.append(float(d_k))
        est, w = self._combine(np.asarray(self.a_k), np.asarray(self.d_k), self.value)
        self.value = float(np.clip(est, -self.max, self.max))
        self._variance = self._total_variance(w)
        if self.converged_at is None and len(self.a_k) >= 3 * self.block \
                and self.stat_sigma < self.converged_sigma:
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
        """The accumulated evidence (plain floats, ints and lists), for a checkpoint, with the
        variance as it stands: it comes from the Huber weights of the iteration that *started*
        at the previous estimate (:meth:`add`), which a restore cannot rebuild from the
        evidence alone (started at the current estimate the weights differ in the last bits,
        and so would every later frame)."""
        st = {k: (list(getattr(self, k)) if isinstance(getattr(self, k), list)
                  else getattr(self, k)) for k in self._STATE}
        st["variance"] = self._variance
        st["v_stat"] = self._v_stat
        return st

    def restore(self, state: dict) -> None:
        """Continue from :meth:`state` of an estimator with the same parameters."""
        for k in self._STATE:
            v = state[k]
            setattr(self, k, list(v) if isinstance(v, list) else v)
        if "variance" in state:
            self._variance = float(state["variance"])
            self._v_stat = float(state.get("v_stat", self._variance))
        else:                        # a state without it: rebuilt (equal up to the last bits)
            _, w = self._combine(np.asarray(self.a_k), np.asarray(self.d_k), self.value)
            self._variance = self._total_variance(w)

    def update(self, matches: Matches, inliers: np.ndarray, motion: SE3, calib,
               bias_correction: bool, min_disparity_px: float) -> float:
        """Add one frame: quads at offset 0, inlier mask (N,), estimate T_prev_curr. Returns δ̂.

        The frame's parabola (class docstring) is the local offset profile of its gated inlier
        quads at δ̂ (:func:`select.bundle.stereo_bundle_adjust` with ``estimate_offset``):
        δ_k = δ̂ + the Newton step, ``a_k = 1 / var(δ_k)``."""
        self.n_updates += 1
        use = self._usable(matches, inliers, motion, calib, bias_correction, min_disparity_px)
        if use is None:
            return self.value
        m = apply_disparity_offset(matches.subset(use), self.value, 0.0)
        try:
            with np.errstate(all="ignore"):   # a degenerate frame shows as non-finite
                fit = stereo_bundle_adjust(m.prev, m.curr, m.cov_prev, m.cov_curr, motion, calib,
                                           estimate_offset=True)
        except (ValueError, np.linalg.LinAlgError):
            return self.value
        if not (np.isfinite(fit.offset) and np.isfinite(fit.offset_var) and fit.offset_var > 0):
            return self.value
        # the χ² at the profile's minimum (the local parabola's), with the offset fitted too:
        # at δ̂ itself a wrong δ̂ inflates it by what the offset explains
        j_min = fit.cost - fit.offset ** 2 / fit.offset_var
        if not j_min <= self.max_chi2_dof * (3 * fit.n - 7):
            self.skipped += 1   # residuals beyond the noise model: the profile is biased
            return self.value
        return self.add(self.value + fit.offset, 1.0 / fit.offset_var)

    def _usable(self, matches: Matches, inliers: np.ndarray, motion: SE3, calib,
                bias_correction: bool, min_disparity_px: float) -> np.ndarray | None:
        """The quads (N,) bool that inform the offset, or None when fewer than 12: the
        selector's inliers with a disparity above the bounds at δ̂ - h (t-1 and t), re-gated at
        δ̂ with their own noise (χ²_3 99 % on the ML residual of ``motion``), so the set does
        not depend on the selector's own gate."""
        d, h = self.value, self.h
        disp = np.minimum(matches.prev[:, 0] - matches.prev[:, 2],
                          matches.curr[:, 0] - matches.curr[:, 2])
        use = np.asarray(inliers, bool) & (disp + d - h > max(min_disparity_px, self.dmin))
        if use.sum() < 12:
            return None
        lms = landmarks_from_matches(apply_disparity_offset(matches.subset(use), d, 0.0), calib,
                                     bias_correction)
        gate = mahalanobis2(motion, lms) < CHI2_3_99
        if gate.sum() < 12:
            return None
        use[use] = gate
        return use

    def first_order_minimum(self, matches: Matches, inliers: np.ndarray, motion: SE3, calib,
                            bias_correction: bool = False,
                            min_disparity_px: float = 0.0) -> float | None:
        """Diagnostic: the minimum (px) of the first-order profile of the frame :meth:`update`
        would add, the three-point parabola of the HEIV cost J (METHOD.md section 4) at
        δ̂ - h, δ̂, δ̂ + h. Its weights are eq. 16 at the measured disparities, so it settles
        O(σ²) towards negative offsets (``scripts/study_offset_bias.py``); not part of the
        estimate. None where :meth:`update` would add nothing or the parabola is not convex."""
        use = self._usable(matches, inliers, motion, calib, bias_correction, min_disparity_px)
        if use is None:
            return None
        m, d, h = matches.subset(use), self.value, self.h
        lx = [landmarks_from_matches(apply_disparity_offset(m, x, 0.0), calib, bias_correction)
              for x in (d - h, d, d + h)]
        fit = heiv_fit(lx[1], start=motion, max_iter=6, tol=1e-10)
        nb = heiv_batch(np.stack([lx[i].curr for i in (0, 2)]),
                        np.stack([lx[i].prev for i in (0, 2)]),
                        np.stack([lx[i].cov_curr for i in (0, 2)]),
                        np.stack([lx[i].cov_prev for i in (0, 2)]),
                        q0=np.repeat(fit.motion.quat_wxyz[None], 2, axis=0), max_iter=3,
                        tol=1e-10)
        J = np.array([nb.cost[0], fit.cost, nb.cost[1]])
        a1 = (J[0] - 2 * J[1] + J[2]) / (2 * h * h)
        if not (np.all(np.isfinite(J)) and a1 > 0):
            return None
        return float(d - (J[2] - J[0]) / (4 * h * a1))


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

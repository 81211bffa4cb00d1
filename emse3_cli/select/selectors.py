"""The hypothesis selectors: hypotheses + landmarks -> one motion estimate with a covariance.

The kernels of the registry entries of the same names (:mod:`.registry`, which hands them the
hypotheses and landmarks of an :class:`~.registry.Evidence`); each has the signature
``(hyps, lms, *, config, prior, rng) -> MotionEstimate``:

- ``em``: EM-SE(3) exactly as the paper (section 3): the robust mean of the hypotheses; its
  covariance is Σ_m, the spread of the inlier hypotheses (``half_angle_right``), which is what
  the paper reports, not the uncertainty of the mean.
- ``ransac``: the paper's baseline (Appendix A): the hypothesis with the most landmarks at
  Bhattacharyya distance < 1.5; no refinement; its covariance is the HEIV first-order covariance
  of the winning 6-point set.
- ``em-refine`` / ``ransac-refine`` [ours]: gate all landmarks against the selected motion,
  refit with HEIV on the consistent ones, repeat until the inlier set is stable; the covariance
  is the refit's first-order covariance (``rotvec_left``). ``em-refine`` runs EM on the
  self-consistent hypotheses only and draws more hypotheses while too few are (the share that
  pass estimates the outlier ratio: eq. 19 with ε from the data).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..chi2 import CHI2_6_999, chi2_quantile
from ..geometry import SE3
from ..hypotheses import generate_hypotheses, heiv_fit
from ..stereo import covariances_at_fused_points
from ..types import Hypotheses, ImageNoise, Landmarks, MotionEstimate
from .bundle import BundleFit, stereo_bundle_adjust
from .config import Prior, SelectConfig
from .em import em_se3
from .scoring import bhattacharyya, mahalanobis2

__all__ = ["select_em", "select_ransac", "select_em_refine", "select_ransac_refine",
           "refine", "ransac_scores"]


def _sample_inliers(hyps: Hypotheses, n: int, weights: np.ndarray) -> np.ndarray:
    """Landmarks that belong to at least one hypothesis with weight > 0.5, (n,) bool."""
    mask = np.zeros(n, dtype=bool)
    mask[hyps.samples[weights > 0.5].ravel()] = True
    return mask


def select_em(hyps: Hypotheses, lms: Landmarks, *, config: SelectConfig = SelectConfig(),
              prior: Prior | None = None, rng: np.random.Generator | None = None) -> MotionEstimate:
    seed_ok = None
    if config.em.seed_consistent and len(hyps):
        k = hyps.samples.shape[1]
        seed_ok = hyps.cost < chi2_quantile(config.refine.consistency_p, 3 * k - 6)
    r = em_se3(hyps.motions, config.em, prior, rng, seed_candidates=seed_ok)
    return MotionEstimate(
        motion=r.mean, cov=r.cov, cov_convention="half_angle_right", weights=r.weights,
        inliers=_sample_inliers(hyps, len(lms), r.weights), iterations=r.iterations,
        converged=r.converged, method="em",
        diagnostics={"p_inlier": r.p_inlier, "p_outlier_density": r.p_outlier, "start": r.start,
                     "n_hypotheses": len(hyps), "cov_is": "spread of inlier hypotheses"})


def ransac_scores(hyps: Hypotheses, lms: Landmarks, threshold: float, chunk: int) -> np.ndarray:
    """Inlier count of every hypothesis: landmarks with Bhattacharyya distance < threshold, (M,)."""
    M = len(hyps)
    scores = np.zeros(M, dtype=np.int64)
    for s in range(0, M, chunk):  # chunks bound memory; each chunk is one batched evaluation
        D = bhattacharyya(hyps.motions[s:s + chunk], lms)
        scores[s:s + chunk] = (D < threshold).sum(axis=1)
    return scores


def select_ransac(hyps: Hypotheses, lms: Landmarks, *, config: SelectConfig = SelectConfig(),
                  prior: Prior | None = None, rng: np.random.Generator | None = None) -> MotionEstimate:
    thr = config.ransac.bhattacharyya_threshold
    scores = ransac_scores(hyps, lms, thr, config.ransac.chunk)
    best = int(np.argmax(scores))
    w = np.zeros(len(hyps))
    w[best] = 1.0
    motion = hyps.motions[best]
    inl = bhattacharyya(motion, lms)[0] < thr
    return MotionEstimate(
        motion=motion, cov=hyps.covs[best], cov_convention="rotvec_left", weights=w, inliers=inl,
        iterations=1, converged=True, method="ransac",
        diagnostics={"score": int(scores[best]), "n_hypotheses": len(hyps), "best": best})


def _gate(motion: SE3, lms: Landmarks, config: SelectConfig) -> tuple[np.ndarray, Landmarks]:
    """Inlier landmarks of ``motion`` and the landmarks to fit them with.

    A landmark is an inlier when its ML residual passes the χ²_3 gate with its own covariances
    and, with ``refine.fused_covariances``, also with the covariances re-evaluated at its fused
    point: a far measurement (huge σ_z) can pass the first gate next to a near one it does not
    match, and only the fused-point covariance shows the mismatch.
    """
    gate = config.refine.gate_chi2
    inl = mahalanobis2(motion, lms) < gate
    if config.refine.fused_covariances and lms.noise is not None:
        lms = covariances_at_fused_points(lms, motion)
        inl &= mahalanobis2(motion, lms) < gate
    return inl, lms


def refine(motion: SE3, lms: Landmarks, config: SelectConfig) -> tuple[SE3, np.ndarray, np.ndarray, int, bool]:
    """Gate landmarks (χ² on the ML residual, :func:`_gate`) and refit with HEIV until the inlier
    set is stable; each refit uses the covariances re-evaluated at the fused points of the current
    motion (:func:`stereo.covariances_at_fused_points`, when the landmarks carry their image
    noise). A last refit follows the final inlier set: with ``refine.bundle_adjust`` and the
    landmarks' observations at hand, the image-space bundle adjustment of the inlier quads
    (:func:`bundle.stereo_bundle_adjust`: the cost the 3-D covariances approximate, without their
    O(σ²) along-track bias), else HEIV once more at the fused points.
    Returns (motion, cov (6,6) rotvec_left or None, inlier mask (N,), rounds, stable).
    """
    rc = config.refine
    inl, fit_lms = _gate(motion, lms, config)
    cov = None
    stable = False
    rounds = 0
    for rounds in range(1, rc.max_rounds + 1):
        if inl.sum() < max(rc.min_inliers, 3):
            break
        fit = heiv_fit(fit_lms.subset(inl), start=motion, max_iter=30, tol=1e-10)
        motion, cov = fit.motion, fit.cov
        new, fit_lms = _gate(motion, lms, config)
        if np.array_equal(new, inl):
            stable = True
            break
        inl = new
    ba = (_bundle_refit(motion, cov, lms.noise, inl, rc.gate_chi2)
          if stable and rc.bundle_adjust else None)
    if ba is not None:
        motion, cov = ba.motion, ba.cov
        inl = inl.copy()
        inl[inl] = ba.used
    elif stable and rc.fused_covariances and lms.noise is not None:
        fit = heiv_fit(fit_lms.subset(inl), start=motion, max_iter=30, tol=1e-10)
        motion, cov = fit.motion, fit.cov
    return motion, cov, inl, rounds, stable


#: the agreement bound (χ²_6 99.9 %): the bundle adjustment and the HEIV refit it starts from
#: estimate the same motion from the same measurements, so they differ by the first-order cost's bias (a small
#: fraction of σ); farther apart, the image-space cost has found another minimum and HEIV stands
_BUNDLE_AGREEMENT_CHI2 = CHI2_6_999


def _bundle_refit(motion: SE3, cov: np.ndarray, noise: ImageNoise | None, inl: np.ndarray,
                  gate_chi2: float) -> BundleFit | None:
    """The image-space refit (:func:`bundle.stereo_bundle_adjust`) of the inlier (``inl``, (N,)
    bool) quads of the landmarks' ``noise`` from the HEIV refit ``motion`` (covariance ``cov``,
    rotvec_left), each quad gated on its own image-space χ² there (``gate_chi2``, the 3-D gate's
    χ²_3 level); None when the landmarks do not carry their observations, too few of their
    points pass, or the two estimates disagree beyond :data:`_BUNDLE_AGREEMENT_CHI2` (the HEIV
    refit then stands)."""
    if noise is None or noise.obs_prev is None or inl.sum() < 3 or cov is None:
        return None
    nz = noise.subset(inl)
    try:
        with np.errstate(all="ignore"):   # a degenerate frame shows as non-finite, checked here
            fit = stereo_bundle_adjust(nz.obs_prev, nz.obs_curr, nz.cov_prev, nz.cov_curr,
                                       motion, nz.calib, gate_chi2=gate_chi2)
            d = np.r_[fit.motion.trans - motion.trans, (fit.motion @ motion.inverse()).rotvec()]
            agree = float(d @ np.linalg.solve(cov, d)) < _BUNDLE_AGREEMENT_CHI2
    except (ValueError, np.linalg.LinAlgError):
        return None
    return fit if agree and np.isfinite(fit.cov).all() else None


def _refined(base: MotionEstimate, lms: Landmarks, config: SelectConfig, method: str) -> MotionEstimate:
    motion, cov, inl, rounds, stable = refine(base.motion, lms, config)
    ok = cov is not None and inl.sum() >= config.refine.min_inliers
    diag = dict(base.diagnostics)
    diag.update({"refine_rounds": rounds, "refine_stable": stable, "n_inliers": int(inl.sum()),
                 "base_method": base.method})
    if not ok:  # too little support: keep the base estimate and say so
        diag["refine_failed"] = True
        return MotionEstimate(base.motion, base.cov, base.cov_convention, base.weights, inl,
                              base.iterations, False, method, diag)
    return MotionEstimate(motion, cov, "rotvec_left", base.weights, inl,
                          base.iterations + rounds, base.converged and stable, method, diag)


def select_ransac_refine(hyps: Hypotheses, lms: Landmarks, *, config: SelectConfig = SelectConfig(),
                         prior: Prior | None = None,
                         rng: np.random.Generator | None = None) -> MotionEstimate:
    return _refined(select_ransac(hyps, lms, config=config), lms, config, "ransac-refine")


def _concat(a: Hypotheses, b: Hypotheses) -> Hypotheses:
    return Hypotheses(SE3(np.concatenate([a.motions.quat_wxyz, b.motions.quat_wxyz]),
                          np.concatenate([a.motions.trans, b.motions.trans])),
                      np.concatenate([a.samples, b.samples]), np.concatenate([a.covs, b.covs]),
                      np.concatenate([a.cost, b.cost]))


def consistent_hypotheses(hyps: Hypotheses, lms: Landmarks, config: SelectConfig,
                          rng: np.random.Generator) -> tuple[Hypotheses, np.ndarray, int]:
    """Self-consistent hypotheses, drawing more while too few are [ours].

    A k-point HEIV fit of an outlier-free set has ML cost J ~ χ²(3k - 6) (METHOD.md section 4);
    a set with an outlier almost never does. The share of sets that pass estimates (1 - ε)^k
    directly, so the number of hypotheses adapts to the outlier ratio in the data (eq. 19 in
    spirit): batches of doubling size are drawn until ``min_consistent`` pass or
    ``max_hypotheses`` are spent. Returns (all hypotheses, consistent mask, total drawn).
    """
    rc = config.refine
    k = hyps.samples.shape[1] if len(hyps) else 6
    thr = chi2_quantile(rc.consistency_p, 3 * k - 6)
    allh = hyps
    ok = hyps.cost < thr
    batch = max(len(hyps), 64)
    while (rc.adaptive and ok.sum() < rc.min_consistent and len(allh) < rc.max_hypotheses
           and len(lms) >= k):
        n_more = int(min(batch, rc.max_hypotheses - len(allh)))
        extra = generate_hypotheses(lms, n_more, rng, k=k)
        if len(extra) == 0:
            break
        allh = _concat(allh, extra)
        ok = allh.cost < thr
        batch *= 2
    return allh, ok, len(allh)


def select_em_refine(hyps: Hypotheses, lms: Landmarks, *, config: SelectConfig = SelectConfig(),
                     prior: Prior | None = None,
                     rng: np.random.Generator | None = None) -> MotionEstimate:
    """EM-SE(3) on the self-consistent hypotheses, then a HEIV refit on consistent landmarks.

    1. Keep the hypotheses whose own ML cost passes the χ² test (:func:`consistent_hypotheses`),
       drawing more while fewer than ``refine.min_consistent`` pass (adaptive count).
    2. EM-SE(3) (the paper's algorithm, section 3) on those, from the prediction or the robust
       seed, to ``refine.em_tol`` (the refit moves its mean by far more than the plain em's
       ``em.tol``: on KITTI 06 the poses agree to 1e-12 with 27 instead of 44 iterations).
    3. Gate every landmark on its ML residual and refit with HEIV until the inlier set is stable,
       then end with the image-space bundle adjustment (:func:`refine`); the covariance is the
       last fit's (``rotvec_left``).
    With no consistent hypothesis at all, EM runs on all of them.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    allh, ok, n_total = consistent_hypotheses(hyps, lms, config, rng)
    use = allh if ok.sum() < 2 else Hypotheses(allh.motions[ok], allh.samples[ok],
                                                 allh.covs[ok], allh.cost[ok])
    em_cfg = replace(config, em=replace(config.em, tol=config.refine.em_tol))
    base = select_em(use, lms, config=em_cfg, prior=prior, rng=rng)
    est = _refined(base, lms, config, "em-refine")
    w = np.zeros(len(allh))
    w[np.flatnonzero(ok) if ok.sum() >= 2 else slice(None)] = base.weights
    est.diagnostics.update({"n_hypotheses": n_total, "n_consistent": int(ok.sum())})
    return MotionEstimate(est.motion, est.cov, est.cov_convention, w, est.inliers, est.iterations,
                          est.converged, est.method, est.diagnostics)

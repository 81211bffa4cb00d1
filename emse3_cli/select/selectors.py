"""The selectors: hypotheses + landmarks -> one motion estimate with a covariance.

Every selector has the signature ``(hyps, lms, *, config, prior, rng) -> MotionEstimate``:

- ``em``: EM-SE(3) exactly as the paper (section 3): the robust mean of the hypotheses; its
  covariance is Σ_m, the spread of the inlier hypotheses (``half_angle_right``), which is what
  the paper reports, not the uncertainty of the mean.
- ``ransac``: the paper's baseline (Appendix A): the hypothesis with the most landmarks at
  Bhattacharyya distance < 1.5; no refinement; its covariance is the HEIV first-order covariance
  of the winning 6-point set.
- ``em-refine`` / ``ransac-refine`` [ours]: gate all landmarks against the selected motion,
  refit with HEIV on the consistent ones, repeat until the inlier set is stable; the covariance
  is the refit's first-order covariance (``rotvec_left``). ``em-refine`` also adapts the number
  of hypotheses to the outlier ratio the refit reveals (eq. 19 with ε from the data).
"""
from __future__ import annotations

import numpy as np

from ..geometry import SE3
from ..hypotheses import generate_hypotheses, heiv_fit
from ..types import Hypotheses, Landmarks, MotionEstimate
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
    r = em_se3(hyps.motions, config.em, prior, rng)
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


def refine(motion: SE3, lms: Landmarks, config: SelectConfig) -> tuple[SE3, np.ndarray, np.ndarray, int, bool]:
    """Gate landmarks (χ² on the ML residual) and refit with HEIV until the inlier set is stable.

    Returns (motion, cov (6,6) rotvec_left or None, inlier mask (N,), rounds, stable).
    """
    rc = config.refine
    inl = mahalanobis2(motion, lms) < rc.gate_chi2
    cov = None
    stable = False
    rounds = 0
    for rounds in range(1, rc.max_rounds + 1):
        if inl.sum() < max(rc.min_inliers, 3):
            break
        fit = heiv_fit(lms.subset(inl), start=motion)
        motion, cov = fit.motion, fit.cov
        new = mahalanobis2(motion, lms) < rc.gate_chi2
        if np.array_equal(new, inl):
            stable = True
            break
        inl = new
    return motion, cov, inl, rounds, stable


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


def select_em_refine(hyps: Hypotheses, lms: Landmarks, *, config: SelectConfig = SelectConfig(),
                     prior: Prior | None = None,
                     rng: np.random.Generator | None = None) -> MotionEstimate:
    """EM-SE(3), then refit on the consistent landmarks; adaptive hypothesis count [ours].

    After the refit the inlier share 1 - ε̂ of the landmarks is known. If the hypotheses drawn
    hold fewer than ``refine.min_clean`` outlier-free sets in expectation, n (1 - ε̂)^k, more are
    drawn (eq. 19 solved for that expectation, capped at ``refine.max_hypotheses``), EM is run on
    all of them and refined again, and the estimate with more inlier landmarks is kept.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    est = _refined(select_em(hyps, lms, config=config, prior=prior, rng=rng), lms, config,
                   "em-refine")
    rc = config.refine
    k = hyps.samples.shape[1] if len(hyps) else 6
    N = len(lms)
    if not rc.adaptive or N < k:
        return est
    inlier_share = max(est.inliers.sum() / N, 1.0 / N)
    clean = inlier_share ** k
    n_have = len(hyps)
    n_want = int(min(rc.max_hypotheses, np.ceil(rc.min_clean / clean)))
    if n_have * clean >= rc.min_clean or n_want <= n_have:
        est.diagnostics["adaptive_hypotheses"] = n_have
        return est
    extra = generate_hypotheses(lms, n_want - n_have, rng, k=k)
    allh = Hypotheses(SE3(np.concatenate([hyps.motions.quat_wxyz, extra.motions.quat_wxyz]),
                          np.concatenate([hyps.motions.trans, extra.motions.trans])),
                      np.concatenate([hyps.samples, extra.samples]),
                      np.concatenate([hyps.covs, extra.covs]),
                      np.concatenate([hyps.cost, extra.cost]))
    est2 = _refined(select_em(allh, lms, config=config, prior=None, rng=rng), lms, config,
                    "em-refine")
    best = est2 if est2.inliers.sum() > est.inliers.sum() else est
    best.diagnostics["adaptive_hypotheses"] = len(allh)
    return best

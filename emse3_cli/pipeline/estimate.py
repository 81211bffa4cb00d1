"""One frame's motion from its evidence: the configured selector of the registry, the checks its
estimate must pass, and the fallback selector when it fails them (step 4 of
:mod:`.tracker`'s :meth:`~.tracker.Tracker.step`). No printing and no files here.
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from ..geometry import convert_cov
from ..select import Evidence, Prior, get_selector, run_selector
from ..types import Landmarks, Matches, MotionEstimate, StereoCalib
from .config import RunConfig

__all__ = ["estimate", "check_estimate"]


def _finite(*arrays) -> bool:
    return all(np.all(np.isfinite(a)) for a in arrays)


def _psd_or_none(c: np.ndarray) -> np.ndarray | None:
    c = np.asarray(c, float)
    if c.shape != (6, 6) or not _finite(c):
        return None
    c = 0.5 * (c + c.T)
    if np.linalg.eigvalsh(c).min() < -1e-12 * max(1.0, np.abs(c).max()):
        return None
    return c


def check_estimate(est: MotionEstimate,
                   cfg: RunConfig) -> tuple[np.ndarray | None, np.ndarray | None, str]:
    """Validate an estimate.

    Returns (T_prev_curr (4, 4), cov (6, 6) rotvec_left, "") or (None, None, why).
    """
    if est.diagnostics.get("failed"):
        return None, None, f"{est.method}: {est.diagnostics.get('reason', 'failed')}"
    if est.diagnostics.get("refine_failed"):
        return None, None, f"{est.method}: refit found too few consistent landmarks"
    M = est.motion.matrix()
    if not _finite(M):
        return None, None, f"{est.method}: non-finite estimate or covariance"
    try:
        c = _psd_or_none(convert_cov(est.cov, est.motion.quat_wxyz, est.cov_convention,
                                     "rotvec_left"))
    except (np.linalg.LinAlgError, ValueError):
        c = None
    if c is None:
        return None, None, f"{est.method}: non-finite estimate or covariance"
    n_inl = int(np.sum(est.inliers))
    if n_inl < cfg.min_inliers:
        return None, None, f"{est.method}: {n_inl} inliers < min_inliers {cfg.min_inliers}"
    if np.linalg.norm(M[:3, 3]) > cfg.max_trans_m or est.motion.angle() > cfg.max_rot_rad:
        return None, None, (f"{est.method}: implausible motion {np.linalg.norm(M[:3, 3]):.2f} m, "
                            f"{np.degrees(est.motion.angle()):.1f} deg")
    return M, c, ""


def estimate(lms: Landmarks, matches: Matches, calib: StereoCalib, cfg: RunConfig,
             prior: Prior | None, rng: np.random.Generator, t: dict, draw: Callable[[], object],
             keep: dict | None = None):
    """The configured selector, then the fallback selector if the first fails its checks.

    Each selector gets the evidence its registry entry needs: the landmarks and, for the
    hypothesis selectors, the frame's hypotheses (``draw()``, called once, timed as
    ``hypotheses``); for pnp the left image points at t of ``matches`` (the landmarks' rows)
    and ``calib``. The selector draws from ``rng``.

    Returns (estimate or None, T (4, 4) or None, cov (6, 6) or None, n_hypotheses, reason);
    ``reason`` is "" for the configured selector, "fallback after: ..." when the fallback was
    used, or why both failed. ``keep`` (optional) receives ``"hypotheses"``: the Hypotheses
    drawn (absent when no selector needed them), for :class:`Tracker`'s ``on_estimate`` hook.
    """
    t["hypotheses"] = t["select"] = 0.0
    names = [cfg.selector] + ([cfg.fallback_selector] if cfg.fallback_selector
                              and cfg.fallback_selector != cfg.selector else [])
    hyps = None
    reasons = []
    n_h = 0
    pnp = cfg.pnp.settings()
    for name in names:  # at most two selectors
        on_hyps = "hypotheses" in get_selector(name).needs
        ts = time.perf_counter()
        if on_hyps:
            if hyps is None:
                hyps = draw()
                if keep is not None:
                    keep["hypotheses"] = hyps
                t["hypotheses"] = (time.perf_counter() - ts) * 1e3
                ts = time.perf_counter()
            if len(hyps) < 2:
                reasons.append(f"only {len(hyps)} non-degenerate hypotheses")
                continue
        ev = Evidence(lms, hyps, matches.curr[:, :2], calib)
        est = run_selector(name, ev, config=cfg.select, prior=prior, rng=rng, pnp=pnp)
        if on_hyps:
            n_h = int(est.diagnostics.get("adaptive_hypotheses", len(hyps)))
        t["select"] += (time.perf_counter() - ts) * 1e3
        M, c, why = check_estimate(est, cfg)
        if M is not None:
            reason = f"fallback after: {reasons[0]}" if reasons else ""
            return est, M, c, n_h, reason
        reasons.append(why)
    return None, None, None, n_h, "; ".join(reasons)

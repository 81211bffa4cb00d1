"""One trial of the synthetic experiment: a seeded frame pair (:func:`generate_trial`) and every
selector of the registry on it (:func:`run_trial`); the experiment is described in
:mod:`emse3_cli.synth`."""
from __future__ import annotations

import time
import zlib
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from ..geometry import SE3
from ..hypotheses import generate_hypotheses
from ..select import REGISTRY, Evidence, run_selector
from ..stereo import landmarks_from_observations, project
from ..types import Landmarks, MotionEstimate, StereoCalib
from .config import MotionConfig, SynthConfig, VolumeConfig
from ..metrics.motion import estimate_metrics

__all__ = ["SynthTrial", "true_motion", "generate_trial", "trial_seed", "run_trial",
           "TRIAL_COLUMNS"]


@dataclass(frozen=True)
class SynthTrial:
    """One synthetic frame pair.

    Attributes
    ----------
    motion : SE3, shape ()          the true ``T_prev_curr``
    points_prev, points_curr : array, shape (N, 3)   true points, m, left camera at t-1 / t
    obs_prev, obs_curr : array, shape (N, 4)    noisy (x_l, y_l, x_r, y_r), absolute px: the input
    obs_prev_clean, obs_curr_clean : array, shape (N, 4)   noise-free projections, px
    obs_cov : array, shape (N, 2, 2, 2)   σ² I per image point, px²
    inlier : array of bool, shape (N,)    True where ``points_prev = T_true @ points_curr``
    landmarks : Landmarks    triangulated from the noisy observations (eq. 15-17)
    """

    motion: SE3
    points_prev: np.ndarray
    points_curr: np.ndarray
    obs_prev: np.ndarray
    obs_curr: np.ndarray
    obs_prev_clean: np.ndarray
    obs_curr_clean: np.ndarray
    obs_cov: np.ndarray
    inlier: np.ndarray
    landmarks: Landmarks

    def __len__(self) -> int:
        return self.inlier.shape[0]


def true_motion(cfg: MotionConfig, trial: int, trials: int) -> SE3:
    """The true ``T_prev_curr`` of trial ``trial`` (0-based) of ``trials``: the accelerating platform.

    ``s = s0 + (1 - s0) trial / (trials - 1)`` (s = 1 for a single trial); translation
    ``s trans_max_m`` (m) and rotation vector ``s rot_max_deg`` (converted to radians).
    """
    s = 1.0 if trials <= 1 else cfg.start_fraction + (1 - cfg.start_fraction) * trial / (trials - 1)
    return SE3.from_rotvec(np.deg2rad(np.asarray(cfg.rot_max_deg, float)) * s,
                           np.asarray(cfg.trans_max_m, float) * s)


def _visible(obs: np.ndarray, calib: StereoCalib, min_disp: float) -> np.ndarray:
    """(..., N, 4) observations -> (..., N) bool: inside both images with disparity >= min_disp."""
    xl, yl, xr, yr = np.moveaxis(obs, -1, 0)
    w, h = calib.width, calib.height
    return ((xl >= 0) & (xl < w) & (xr >= 0) & (xr < w) & (yl >= 0) & (yl < h)
            & (yr >= 0) & (yr < h) & (xl - xr >= min_disp))


def _draw_visible(n: int, curr_of: Callable[[np.ndarray, np.random.Generator], np.ndarray],
                  calib: StereoCalib, volume: VolumeConfig, sigma: float,
                  rng: np.random.Generator, max_rounds: int = 200):
    """Rejection-sample ``n`` point pairs visible at t-1 and t, in vectorised batches.

    Returns prev (n, 3), curr (n, 3), clean obs prev/curr (n, 4), noisy obs prev/curr (n, 4).
    """
    lo = np.array([volume.x_m[0], volume.y_m[0], volume.z_m[0]])
    hi = np.array([volume.x_m[1], volume.y_m[1], volume.z_m[1]])
    parts: list[tuple[np.ndarray, ...]] = []
    have = 0
    rate = 0.25   # running guess of the acceptance rate, sizes the next batch
    for _ in range(max_rounds):
        if have >= n:
            break
        m = int(np.ceil((n - have) / max(rate, 0.02) * 1.3)) + 16
        prev = rng.uniform(lo, hi, (m, 3))
        curr = curr_of(prev, rng)
        front = (prev[:, 2] > 0.1) & (curr[:, 2] > 0.1)
        # points behind the camera get a harmless depth before projecting; they are rejected
        safe = lambda p: np.where(front[:, None], p, np.array([0.0, 0.0, 1.0]))  # noqa: E731
        clean = project(np.stack([safe(prev), safe(curr)]).reshape(-1, 3), calib).reshape(2, m, 4)
        noisy = clean + rng.normal(0.0, sigma, clean.shape)
        ok = front & _visible(noisy, calib, volume.min_disparity_px).all(0)
        rate = max(ok.mean(), 0.02)
        idx = np.flatnonzero(ok)[: n - have]
        parts.append((prev[idx], curr[idx], clean[0, idx], clean[1, idx], noisy[0, idx],
                      noisy[1, idx]))
        have += idx.size
    if have < n:
        raise ValueError(f"synth: could not find {n} points visible at t-1 and t in the volume; "
                         "check volume, camera and motion")
    return tuple(np.concatenate(c) for c in zip(*parts))


def generate_trial(calib: StereoCalib, motion: SE3, n_landmarks: int, outlier_ratio: float,
                   rng: np.random.Generator, *, volume: VolumeConfig = VolumeConfig(),
                   motion_cfg: MotionConfig = MotionConfig(), sigma_px: float = 0.5,
                   bias_correction: bool = False) -> SynthTrial:
    """Generate one frame pair (METHOD.md section 6).

    Parameters
    ----------
    calib : StereoCalib
    motion : SE3, shape ()
        The true ``T_prev_curr``; inliers get ``curr = motion^-1 @ prev``.
    n_landmarks : int
        N, landmarks visible at t-1 and t (exact).
    outlier_ratio : float in [0, 1)
        ``round(outlier_ratio * N)`` landmarks are outliers, each moved by its own random motion
        (translation uniform in ``[-motion_cfg.outlier_trans_m, +]^3`` m, rotation vector uniform
        in ``[-motion_cfg.outlier_rot_deg, +]^3`` deg).
    rng : numpy.random.Generator
        The only source of randomness.
    volume : VolumeConfig
        Where the points at t-1 are drawn (uniformly), and the minimum disparity.
    sigma_px : float
        σ of the Gaussian noise on each of x_l, y_l, x_r, y_r, px; also the ``Σ_l = Σ_r = σ² I``
        handed to the triangulation (eq. 17).
    bias_correction : bool
        Passed to :func:`emse3_cli.stereo.triangulate`.

    Returns
    -------
    SynthTrial
    """
    n_out = int(round(outlier_ratio * n_landmarks))
    n_in = n_landmarks - n_out
    inv = motion.inverse()
    sets = []
    if n_in:
        sets.append(_draw_visible(n_in, lambda p, r: inv @ p, calib, volume, sigma_px, rng))
    if n_out:
        def outlier_curr(p: np.ndarray, r: np.random.Generator) -> np.ndarray:
            a_t, a_r = motion_cfg.outlier_trans_m, np.deg2rad(motion_cfg.outlier_rot_deg)
            own = SE3.from_rotvec(r.uniform(-a_r, a_r, p.shape), r.uniform(-a_t, a_t, p.shape))
            return own.inverse().apply(p[:, None, :])[:, 0]
        sets.append(_draw_visible(n_out, outlier_curr, calib, volume, sigma_px, rng))
    prev, curr, cp, cc, op, oc = (np.concatenate(c) for c in zip(*sets))
    inlier = np.arange(n_landmarks) < n_in
    perm = rng.permutation(n_landmarks)
    prev, curr, cp, cc, op, oc, inlier = (a[perm] for a in (prev, curr, cp, cc, op, oc, inlier))
    obs_cov = np.broadcast_to(sigma_px ** 2 * np.eye(2), (n_landmarks, 2, 2, 2)).copy()
    # exactly as real frames: triangulated with their image noise kept (eq. 15-17)
    lms = landmarks_from_observations(op, obs_cov, oc, obs_cov, calib,
                                      bias_correction=bias_correction)
    return SynthTrial(motion, prev, curr, op, oc, cp, cc, obs_cov, inlier, lms)


def trial_seed(seed: int, outlier_ratio: float, trial: int, *extra: int) -> np.random.SeedSequence:
    """The seed of (ratio, trial[, extra...]): ``SeedSequence([seed, round(1e6 ratio), trial, ...])``."""
    return np.random.SeedSequence([int(seed), int(round(outlier_ratio * 1_000_000)), int(trial),
                                   *map(int, extra)])


def _failed_estimate(name: str, err: BaseException) -> MotionEstimate:
    return MotionEstimate(SE3.identity(), np.full((6, 6), np.nan), "rotvec_left", np.zeros(0),
                          np.zeros(0, bool), 0, False, name,
                          {"error": f"{type(err).__name__}: {err}"})


TRIAL_COLUMNS = (
    "selector", "outlier_ratio", "trial", "trans_err_pct", "rot_err_pct", "nees", "time_ms",
    "n_landmarks", "n_hypotheses", "n_true_inliers", "n_inliers", "inlier_recall",
    "inlier_precision", "failed", "converged", "iterations", "trans_err_m", "rot_err_deg",
    "true_trans_m", "true_rot_deg", "error",
)


def run_trial(cfg: SynthConfig, outlier_ratio: float, trial: int,
              selectors: Sequence[str]) -> list[dict[str, Any]]:
    """Generate trial ``trial`` at ``outlier_ratio`` and run every selector on it.

    Returns one row (columns :data:`TRIAL_COLUMNS`) per selector, in the order given. A selector
    that raises gets a row with ``failed = 1`` and the exception in ``error`` (a sweep never
    stops on one bad trial).
    """
    calib = cfg.camera.calib()
    ss_data, ss_hyp = trial_seed(cfg.seed, outlier_ratio, trial).spawn(2)
    T = true_motion(cfg.motion, trial, cfg.trials)
    data = generate_trial(calib, T, cfg.landmarks, outlier_ratio, np.random.default_rng(ss_data),
                          volume=cfg.volume, motion_cfg=cfg.motion, sigma_px=cfg.pixel_sigma_px,
                          bias_correction=cfg.bias_correction)
    lms = data.landmarks
    # which selectors read the shared hypotheses (an unknown name: as if, its row says why)
    on_hyps = {s: s not in REGISTRY or "hypotheses" in REGISTRY[s].needs for s in selectors}
    hyps, hyp_ms = None, 0.0
    if any(on_hyps.values()):
        t0 = time.perf_counter()
        hyps = generate_hypotheses(lms, cfg.hypotheses, np.random.default_rng(ss_hyp),
                                   k=cfg.sample_size)
        hyp_ms = 1e3 * (time.perf_counter() - t0)
    n_true = int(data.inlier.sum())
    evidence = Evidence(lms, hyps, data.obs_curr[:, :2], calib, data.inlier)
    pnp = cfg.pnp.settings(cfg.pixel_sigma_px)
    rows = []
    for name in selectors:
        rng = np.random.default_rng(trial_seed(cfg.seed, outlier_ratio, trial,
                                               zlib.crc32(name.encode())))
        t0 = time.perf_counter()
        error = ""
        try:
            est = run_selector(name, evidence, config=cfg.select, prior=None, rng=rng, pnp=pnp)
        except Exception as e:  # noqa: BLE001 - recorded in the row, the sweep goes on
            est, error = _failed_estimate(name, e), f"{type(e).__name__}: {e}"
        ms = 1e3 * (time.perf_counter() - t0) + (hyp_ms if on_hyps[name] else 0.0)
        if not error and est.diagnostics.get("failed"):
            error = str(est.diagnostics.get("reason", "flagged failure"))
        m = estimate_metrics(est, T, cfg.failure_pct)
        inl = np.asarray(est.inliers, bool)
        has_inl = inl.shape == data.inlier.shape
        tp = int((inl & data.inlier).sum()) if has_inl else 0
        rows.append({
            "selector": name, "outlier_ratio": float(outlier_ratio), "trial": int(trial),
            "trans_err_pct": m["trans_err_pct"], "rot_err_pct": m["rot_err_pct"],
            "nees": m["nees"], "time_ms": ms, "n_landmarks": len(data),
            "n_hypotheses": len(hyps) if on_hyps[name] else 0,
            "n_true_inliers": n_true, "n_inliers": int(inl.sum()) if has_inl else -1,
            "inlier_recall": tp / n_true if has_inl and n_true else float("nan"),
            "inlier_precision": tp / int(inl.sum()) if has_inl and inl.any() else float("nan"),
            "failed": m["failed"], "converged": int(bool(est.converged)),
            "iterations": int(est.iterations), "trans_err_m": m["trans_err_m"],
            "rot_err_deg": m["rot_err_deg"], "true_trans_m": float(np.linalg.norm(T.trans)),
            "true_rot_deg": float(np.rad2deg(T.angle())), "error": error,
        })
    return rows

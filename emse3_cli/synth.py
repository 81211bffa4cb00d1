"""The paper's synthetic experiment (METHOD.md section 6; Fig. 2 and 3), seeded and parallel.

One *trial* is one frame pair: uniformly distributed 3D points in front of a KITTI-like stereo
camera at t-1; a share ``1 - outlier_ratio`` of them moved by the true ego-motion, the rest each by
its own random motion; both point sets projected into the stereo camera; Gaussian noise on
(x_l, y_l, x_r, y_r); the *noisy* image points triangulated with covariances exactly as real
frames are (eq. 15-17, ``Σ_l = Σ_r = σ² I``). Every selector of :data:`emse3_cli.select.REGISTRY`
gets the same landmarks and the same shared hypothesis set; three references exist only here:
``oracle`` (HEIV on exactly the true inliers), ``pnp-magsac`` and ``pnp-default`` (OpenCV
``solvePnPRansac``, :mod:`emse3_cli.peers`).

Frames and conventions (METHOD.md section 0): the true motion is ``T_prev_curr`` (maps a point of
the camera frame at t into the camera frame at t-1), so an inlier satisfies
``prev = T_true @ curr``; points at t are made as ``curr = T_true^-1 @ prev``.

Choices [ours], all in :class:`SynthConfig` (and ``configs/synth.yaml``):

- Camera: KITTI odometry 00-02 (f = 718.856 px, cx = 607.1928, cy = 185.2157, b = 0.537 m,
  1241 x 376 px).
- Volume: x in [-20, 20] m, y in [-3, 3] m, z in [5, 60] m at t-1, uniform; a point is kept
  only if it is in front of the camera, inside both images and with noisy disparity >= 1 px at
  both times (rejection sampling in vectorised batches, so the counts are exact).
- Motion: trial k of K (k = 0..K-1) moves by the fraction ``s_k = s0 + (1 - s0) k / (K - 1)`` of
  the full motion (an accelerating platform), s0 = 0.25; full motion translation
  (0.3, -0.15, 2.0) m and rotation vector (1.5, 4.0, 1.0) deg (pitch, heading, roll): it
  translates and rotates along and about all axes.
- Outliers: each point its own motion, translation uniform in [-2, 2]^3 m, rotation vector uniform
  in [-5, 5]^3 deg.
- Image noise σ = 0.5 px on each of x_l, y_l, x_r, y_r independently (METHOD.md section 7).
- Counts: ``round(outlier_ratio * landmarks)`` outliers, the rest true inliers, shuffled.

Seeding: the data of (ratio, trial) come from ``SeedSequence([seed, round(1e6 ratio), trial])``
(children 0: data, 1: hypotheses); a selector's own generator from
``SeedSequence([seed, round(1e6 ratio), trial, crc32(name)])``. So a trial's data do not depend on
the other ratios or selectors asked for, nor on the worker count.

Timing (``time_ms``): wall time of the selector call; for selectors that use hypotheses (every
registered one) plus the time of the shared hypothesis generation. Triangulation is not timed
for anyone (every method needs it, or the 3D points at t-1 for PnP).

This module is numpy only; OpenCV is imported lazily by the PnP references.
"""
from __future__ import annotations

import os
import time
import zlib
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from .checks import at_least, in_open_unit, non_negative, positive, require
from .geometry import SE3
from .metrics.motion import CHI2_6_95, estimate_metrics
from .select import SelectConfig
from .stereo import landmarks_from_observations, project
from .types import Landmarks, MotionEstimate, StereoCalib

__all__ = [
    "CameraConfig", "VolumeConfig", "MotionConfig", "PnpConfig", "TimingConfig", "SynthConfig",
    "SynthTrial", "REFERENCES", "true_motion", "generate_trial", "trial_seed",
    "selector_names", "default_selector",
    "run_trial", "run_sweep", "summarize", "run_timing", "TRIAL_COLUMNS", "SUMMARY_COLUMNS",
    "TIMING_COLUMNS", "n_workers",
]

# ---------------------------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CameraConfig:
    """The modelled rectified stereo camera (default: KITTI odometry sequences 00-02)."""

    f: float = 718.856        # focal length, px
    cx: float = 607.1928      # principal point x, px
    cy: float = 185.2157      # principal point y, px
    baseline: float = 0.537   # m, right camera at +baseline along x
    width: int = 1241         # px
    height: int = 376         # px

    def __post_init__(self) -> None:
        positive(self, "f", "baseline")
        at_least(self, 1, "width", "height")
        require(0 <= self.cx <= self.width, "cx", self.cx, f"a pixel column in 0..width ({self.width})")
        require(0 <= self.cy <= self.height, "cy", self.cy, f"a pixel row in 0..height ({self.height})")

    def calib(self) -> StereoCalib:
        return StereoCalib(self.f, self.cx, self.cy, self.baseline, self.width, self.height)


@dataclass(frozen=True)
class VolumeConfig:
    """Axis-aligned box (left camera frame at t-1) the points are drawn from, uniformly."""

    x_m: tuple[float, ...] = (-20.0, 20.0)   # m, right
    y_m: tuple[float, ...] = (-3.0, 3.0)     # m, down
    z_m: tuple[float, ...] = (5.0, 60.0)     # m, forward
    min_disparity_px: float = 1.0            # a point needs this noisy disparity at t-1 and t

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "z_m"):
            v = getattr(self, name)
            if len(v) != 2 or not v[0] < v[1]:
                raise ValueError(f"volume.{name} must be [low, high] with low < high, got {list(v)}")
        if self.z_m[1] <= 0:
            raise ValueError("volume.z_m must reach in front of the camera (high > 0)")
        positive(self, "min_disparity_px")


@dataclass(frozen=True)
class MotionConfig:
    """True ego-motion (growing trial by trial) and the outliers' own random motions."""

    trans_max_m: tuple[float, ...] = (0.3, -0.15, 2.0)   # m, T_prev_curr translation at s = 1
    rot_max_deg: tuple[float, ...] = (1.5, 4.0, 1.0)     # deg, rotation vector at s = 1
    start_fraction: float = 0.25     # s of the first trial; grows linearly to 1 at the last
    outlier_trans_m: float = 2.0     # outlier translation uniform in [-a, a]^3, m
    outlier_rot_deg: float = 5.0     # outlier rotation vector uniform in [-a, a]^3, deg

    def __post_init__(self) -> None:
        if len(self.trans_max_m) != 3 or len(self.rot_max_deg) != 3:
            raise ValueError("motion.trans_max_m and motion.rot_max_deg need 3 values each")
        if not 0.0 < self.start_fraction <= 1.0:
            raise ValueError(f"motion.start_fraction must be in (0, 1], got {self.start_fraction}")
        if not np.linalg.norm(self.trans_max_m) > 0 or not np.linalg.norm(self.rot_max_deg) > 0:
            raise ValueError("motion: the true motion must translate and rotate (eq. 21, 22 divide "
                             "by its size)")
        non_negative(self, "outlier_trans_m", "outlier_rot_deg")


@dataclass(frozen=True)
class PnpConfig:
    """The OpenCV ``solvePnPRansac`` references (:func:`emse3_cli.peers.pnp_estimate`)."""

    threshold_px: float = 2.0     # RANSAC / MAGSAC reprojection threshold, px (4 σ at 0.5 px)
    iterations: int = 2000        # maximum RANSAC iterations
    confidence: float = 0.999
    refine_lm: bool = True        # Levenberg-Marquardt refine on the inliers

    def __post_init__(self) -> None:
        positive(self, "threshold_px")
        at_least(self, 1, "iterations")
        in_open_unit(self, "confidence")


@dataclass(frozen=True)
class TimingConfig:
    """``--timing``: the Fig. 3 pair, time against hypotheses and against landmarks."""

    hypotheses: tuple[int, ...] = (50, 100, 200, 293, 500, 750, 1000)   # at ``landmarks`` below
    landmarks: tuple[int, ...] = (50, 100, 200, 300, 500, 1000, 2000)   # at SynthConfig.hypotheses
    landmarks_fixed: int = 200       # landmark count of the hypotheses sweep
    outlier_ratio: float = 0.3
    trials: int = 5                  # repetitions per point (the median is plotted)
    trial: int = 25                  # motion of this trial index (of SynthConfig.trials)

    def __post_init__(self) -> None:
        for name in ("hypotheses", "landmarks"):
            v = getattr(self, name)
            require(len(v) > 0 and all(isinstance(n, int) and n >= 1 for n in v), name, list(v),
                    "a non-empty list of integers >= 1")
        require(all(n >= 10 for n in self.landmarks), "landmarks", list(self.landmarks),
                "landmark counts >= 10")
        at_least(self, 10, "landmarks_fixed")
        at_least(self, 1, "trials")
        at_least(self, 0, "trial")
        require(0.0 <= self.outlier_ratio < 1.0, "outlier_ratio", self.outlier_ratio,
                "a ratio in [0, 1)")


@dataclass(frozen=True)
class SynthConfig:
    """Everything of the synthetic experiment; ``configs/synth.yaml`` holds the same defaults."""

    camera: CameraConfig = field(default_factory=CameraConfig)
    volume: VolumeConfig = field(default_factory=VolumeConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    pnp: PnpConfig = field(default_factory=PnpConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    select: SelectConfig = field(default_factory=SelectConfig)   # the core's selector settings
    pixel_sigma_px: float = 0.5          # image noise σ on x_l, y_l, x_r, y_r, px
    bias_correction: bool = False        # stereo.triangulate(bias_correction=...)
    ratios: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7)   # outlier ratios
    trials: int = 50                     # k per ratio
    landmarks: int = 200                 # landmarks per trial (after visibility)
    hypotheses: int = 293                # eq. 19 at p = 0.99, ε = 0.5
    sample_size: int = 6                 # landmarks per minimal set
    seed: int = 2008
    selectors: tuple[str, ...] = ()      # empty: every registered selector and every reference
    workers: int = 0                     # processes; 0: all cores
    failure_pct: float = 10.0            # a trial fails when trans_err_pct > this

    def __post_init__(self) -> None:
        for r in self.ratios:
            if not 0.0 <= r < 1.0:
                raise ValueError(f"ratios: outlier ratio {r} outside [0, 1)")
        if not self.ratios:
            raise ValueError("ratios: need at least one outlier ratio")
        if self.trials < 1:
            raise ValueError(f"trials must be >= 1, got {self.trials}")
        if self.landmarks < 10:
            raise ValueError(f"landmarks must be >= 10, got {self.landmarks}")
        if self.hypotheses < 1:
            raise ValueError(f"hypotheses must be >= 1, got {self.hypotheses}")
        if self.workers < 0:
            raise ValueError(f"workers must be >= 0 (0: all cores), got {self.workers}")
        if not self.pixel_sigma_px > 0:
            raise ValueError(f"pixel_sigma_px must be > 0, got {self.pixel_sigma_px}")
        at_least(self, 0, "seed")
        at_least(self, 3, "sample_size")
        require(self.landmarks >= self.sample_size, "landmarks", self.landmarks,
                f"at least sample_size ({self.sample_size})")
        positive(self, "failure_pct")


# ---------------------------------------------------------------------------------------------
# the generator
# ---------------------------------------------------------------------------------------------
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


# ---------------------------------------------------------------------------------------------
# selectors: the registry of the core plus the synth-only references
# ---------------------------------------------------------------------------------------------
def _oracle(trial: SynthTrial, cfg: SynthConfig, rng: np.random.Generator) -> MotionEstimate:
    """HEIV (METHOD.md section 4) on exactly the true inliers: the floor.

    Same refit as the refined selectors: with ``select.refine.fused_covariances`` the landmark
    covariances are re-evaluated at the fused points of the fit (stereo.covariances_at_fused_points)
    and HEIV refits, twice; only the inlier set differs (the truth instead of a gate).
    """
    from .hypotheses import heiv_fit
    from .stereo import covariances_at_fused_points
    sub = trial.landmarks.subset(trial.inlier)
    fit = heiv_fit(sub)
    if cfg.select.refine.fused_covariances:
        for _ in range(2):
            fit = heiv_fit(covariances_at_fused_points(sub, fit.motion), start=fit.motion)
    return MotionEstimate(fit.motion, fit.cov, "rotvec_left", np.zeros(0), trial.inlier.copy(),
                          int(fit.iterations), bool(fit.converged), "oracle",
                          {"cost": float(fit.cost)})


def _pnp(method: str):
    def run(trial: SynthTrial, cfg: SynthConfig, rng: np.random.Generator) -> MotionEstimate:
        from .peers import pnp_estimate
        p = cfg.pnp
        return pnp_estimate(trial.landmarks.prev, trial.obs_curr[:, :2], cfg.camera.calib(),
                            method=method, seed=int(rng.integers(0, 2 ** 31 - 1)),
                            sigma_px=cfg.pixel_sigma_px, threshold_px=p.threshold_px,
                            iterations=p.iterations, confidence=p.confidence,
                            refine_lm=p.refine_lm)
    run.__doc__ = f"OpenCV solvePnPRansac ({method}) on the 3D points at t-1 and the noisy left image points at t."
    return run


#: synth-only reference estimators, name -> fn(trial, cfg, rng) -> MotionEstimate
REFERENCES: dict[str, Callable[[SynthTrial, SynthConfig, np.random.Generator], MotionEstimate]] = {
    "oracle": _oracle,
    "pnp-magsac": _pnp("magsac"),
    "pnp-default": _pnp("default"),
}


def _registry() -> dict:
    from .select import REGISTRY
    return REGISTRY


def default_selector() -> str:
    """The core's default selector (``emse3_cli.select.DEFAULT_SELECTOR``)."""
    from .select import DEFAULT_SELECTOR
    return DEFAULT_SELECTOR


def selector_names() -> list[str]:
    """Every selector synth can run: the core's registry (in its order), then the references."""
    return [*_registry(), *REFERENCES]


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
    registry = _registry() if any(s not in REFERENCES for s in selectors) else {}
    hyps, hyp_ms = None, 0.0
    if registry:
        from .hypotheses import generate_hypotheses
        from .select import run_selector
        t0 = time.perf_counter()
        hyps = generate_hypotheses(lms, cfg.hypotheses, np.random.default_rng(ss_hyp),
                                   k=cfg.sample_size)
        hyp_ms = 1e3 * (time.perf_counter() - t0)
    n_true = int(data.inlier.sum())
    rows = []
    for name in selectors:
        rng = np.random.default_rng(trial_seed(cfg.seed, outlier_ratio, trial,
                                               zlib.crc32(name.encode())))
        t0 = time.perf_counter()
        error = ""
        try:
            if name in REFERENCES:
                est = REFERENCES[name](data, cfg, rng)
            else:
                est = run_selector(name, hyps, lms, config=cfg.select, prior=None, rng=rng)
        except Exception as e:  # noqa: BLE001 - recorded in the row, the sweep goes on
            est, error = _failed_estimate(name, e), f"{type(e).__name__}: {e}"
        ms = 1e3 * (time.perf_counter() - t0) + (0.0 if name in REFERENCES else hyp_ms)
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
            "n_hypotheses": 0 if name in REFERENCES else len(hyps),
            "n_true_inliers": n_true, "n_inliers": int(inl.sum()) if has_inl else -1,
            "inlier_recall": tp / n_true if has_inl and n_true else float("nan"),
            "inlier_precision": tp / int(inl.sum()) if has_inl and inl.any() else float("nan"),
            "failed": m["failed"], "converged": int(bool(est.converged)),
            "iterations": int(est.iterations), "trans_err_m": m["trans_err_m"],
            "rot_err_deg": m["rot_err_deg"], "true_trans_m": float(np.linalg.norm(T.trans)),
            "true_rot_deg": float(np.rad2deg(T.angle())), "error": error,
        })
    return rows


def _trial_task(args) -> list[dict[str, Any]]:
    cfg, ratio, trial, selectors = args
    return run_trial(cfg, ratio, trial, selectors)


def _dask_trial_task(args) -> list[dict[str, Any]]:
    """:func:`_trial_task` on a Dask worker, set up by :func:`allocator.configure_worker_process`
    (OpenCV single-threaded, as the cluster's processes already use the cores; freed memory
    kept; the results depend on neither)."""
    from .allocator import configure_worker_process
    configure_worker_process()
    return _trial_task(args)


@contextmanager
def _single_threaded_children():
    """BLAS/OpenMP thread counts of 1 for spawned workers (they read it at import)."""
    keys = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    old = {k: os.environ.get(k) for k in keys}
    for k in keys:
        os.environ.setdefault(k, "1")
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def n_workers(requested: int) -> int:
    """``requested``, or all available cores for 0."""
    if requested > 0:
        return requested
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def sort_rows(rows: list[dict[str, Any]], selectors: Sequence[str]) -> list[dict[str, Any]]:
    """``rows`` sorted in place by outlier ratio, trial, then the order of ``selectors``."""
    order = {s: i for i, s in enumerate(selectors)}
    rows.sort(key=lambda r: (r["outlier_ratio"], r["trial"], order.get(r["selector"], 0)))
    return rows


def trial_keys(rows: Iterable[dict[str, Any]]) -> set[tuple[float, int]]:
    """The (outlier_ratio, trial) pairs the rows hold: the finished trials."""
    return {(float(r["outlier_ratio"]), int(r["trial"])) for r in rows}




def run_sweep(cfg: SynthConfig, selectors: Sequence[str], workers: int = 1,
              on_trial: Callable[[list[dict[str, Any]]], None] | None = None,
              skip: Iterable[tuple[float, int]] = (),
              scheduler: str | None = None) -> list[dict[str, Any]]:
    """Run every (ratio, trial) of ``cfg`` with ``selectors``; rows sorted by ratio, trial, selector.

    Parameters
    ----------
    workers : int
        1 runs the trials in this process; more run them as tasks on a Dask LocalCluster of
        that many single-threaded processes (:func:`emse3_cli.cluster.dask_client`). Results do
        not depend on it (seeding per trial, see the module docstring), only ``time_ms`` does.
    on_trial : callable, optional
        Called with the rows of each finished trial as they come in (any order). An exception
        it raises (an interrupt) cancels the trials not started.
    skip : (outlier_ratio, trial) pairs already done (``--resume``): not run, not returned
    scheduler : str, optional
        The address of an existing Dask cluster to run the trials on (``workers`` is then
        ignored); its workers need the same emse3.
    """
    done = {(float(r), int(k)) for r, k in skip}
    tasks = [(cfg, r, k, tuple(selectors)) for r in cfg.ratios for k in range(cfg.trials)
             if (float(r), k) not in done]
    rows: list[dict[str, Any]] = []
    if workers <= 1 and scheduler is None:
        for t in tasks:
            out = _trial_task(t)
            rows.extend(out)
            if on_trial:
                on_trial(out)
        return sort_rows(rows, selectors)
    from .cluster import dask_client
    # the local workers are spawned here with single-threaded BLAS (dask_client has them
    # ignore SIGINT: the parent decides when to stop, at a trial boundary)
    with _single_threaded_children():
        ctx = dask_client(scheduler, None if scheduler else workers)
        client = ctx.__enter__()
    try:
        from distributed import as_completed
        futures = [client.submit(_dask_trial_task, t, pure=False) for t in tasks]
        try:
            for fut in as_completed(futures):
                out = fut.result()
                rows.extend(out)
                if on_trial:
                    on_trial(out)
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        ctx.__exit__(None, None, None)
    return sort_rows(rows, selectors)


# ---------------------------------------------------------------------------------------------
# aggregation
# ---------------------------------------------------------------------------------------------
SUMMARY_COLUMNS = (
    "selector", "outlier_ratio", "n_trials", "trans_err_mean_pct", "rot_err_mean_pct",
    "trans_err_median_pct", "rot_err_median_pct", "failure_rate", "nees_mean", "nees_median",
    "nees_frac_below_95", "nees_n_finite", "time_ms_median", "time_ms_mean", "inlier_recall_mean",
    "inlier_precision_mean", "n_errors",
)


def _nanmean(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else float("nan")


def _nanmedian(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.median(a)) if a.size else float("nan")


def summarize(rows: Iterable[dict[str, Any]], failure_pct: float = 10.0) -> list[dict[str, Any]]:
    """One row per (selector, outlier_ratio), columns :data:`SUMMARY_COLUMNS`.

    Means are over trials (the paper's eq. 21, 22 average); ``failure_rate`` is the share of
    trials with ``trans_err_pct > failure_pct``; ``nees_mean`` / ``nees_median`` over the
    trials with a finite NEES; ``nees_frac_below_95`` the share of *all* trials with NEES below
    :data:`CHI2_6_95` (a missing covariance counts as not below). Selectors keep their first
    appearance order, ratios ascend.
    """
    rows = list(rows)
    sel_order: dict[str, int] = {}
    for r in rows:
        sel_order.setdefault(r["selector"], len(sel_order))
    groups: dict[tuple[str, float], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["selector"], float(r["outlier_ratio"])), []).append(r)
    out = []
    for (sel, ratio) in sorted(groups, key=lambda k: (sel_order[k[0]], k[1])):
        g = groups[(sel, ratio)]
        col = lambda k: np.array([float(x[k]) for x in g], float)  # noqa: E731
        tr, rot, ne, ms = col("trans_err_pct"), col("rot_err_pct"), col("nees"), col("time_ms")
        n = len(g)
        out.append({
            "selector": sel, "outlier_ratio": ratio, "n_trials": n,
            "trans_err_mean_pct": _nanmean(tr), "rot_err_mean_pct": _nanmean(rot),
            "trans_err_median_pct": _nanmedian(tr), "rot_err_median_pct": _nanmedian(rot),
            "failure_rate": float(np.mean(~(tr <= failure_pct))),
            "nees_mean": _nanmean(ne), "nees_median": _nanmedian(ne),
            "nees_frac_below_95": float(np.mean(np.nan_to_num(ne, nan=np.inf) < CHI2_6_95)),
            "nees_n_finite": int(np.isfinite(ne).sum()),
            "time_ms_median": _nanmedian(ms), "time_ms_mean": _nanmean(ms),
            "inlier_recall_mean": _nanmean(col("inlier_recall")) if "inlier_recall" in g[0] else float("nan"),
            "inlier_precision_mean": (_nanmean(col("inlier_precision"))
                                      if "inlier_precision" in g[0] else float("nan")),
            "n_errors": int(sum(1 for x in g if x.get("error"))),
        })
    return out


# ---------------------------------------------------------------------------------------------
# timing (Fig. 3)
# ---------------------------------------------------------------------------------------------
TIMING_COLUMNS = ("sweep", "selector", "n_hypotheses", "n_landmarks", "trial", "select_ms",
                  "hypgen_ms", "total_ms")


def run_timing(cfg: SynthConfig, selectors: Sequence[str],
               on_point: Callable[[], None] | None = None) -> list[dict[str, Any]]:
    """Fig. 3: selector time against the number of hypotheses and of landmarks, in this process.

    The hypotheses sweep uses ``cfg.timing.landmarks_fixed`` landmarks, the landmarks sweep
    ``cfg.hypotheses`` hypotheses; both at ``cfg.timing.outlier_ratio`` with the motion of trial
    ``cfg.timing.trial``. ``select_ms`` is the selector call alone (what the paper times);
    ``hypgen_ms`` the shared hypothesis generation; ``total_ms`` their sum.
    """
    from .hypotheses import generate_hypotheses
    from .select import run_selector
    tc = cfg.timing
    calib = cfg.camera.calib()
    T = true_motion(cfg.motion, min(tc.trial, cfg.trials - 1), cfg.trials)
    points = ([("hypotheses", h, tc.landmarks_fixed) for h in tc.hypotheses]
              + [("landmarks", cfg.hypotheses, n) for n in tc.landmarks])
    rows = []
    for sweep, n_h, n_l in points:
        for k in range(tc.trials):
            ss = trial_seed(cfg.seed, tc.outlier_ratio, k, n_h, n_l)
            s_data, s_hyp, s_sel = ss.spawn(3)
            data = generate_trial(calib, T, n_l, tc.outlier_ratio, np.random.default_rng(s_data),
                                  volume=cfg.volume, motion_cfg=cfg.motion,
                                  sigma_px=cfg.pixel_sigma_px, bias_correction=cfg.bias_correction)
            t0 = time.perf_counter()
            hyps = generate_hypotheses(data.landmarks, n_h, np.random.default_rng(s_hyp),
                                       k=cfg.sample_size)
            hyp_ms = 1e3 * (time.perf_counter() - t0)
            for name in selectors:
                rng = np.random.default_rng(s_sel)
                t0 = time.perf_counter()
                run_selector(name, hyps, data.landmarks, config=cfg.select, prior=None, rng=rng)
                ms = 1e3 * (time.perf_counter() - t0)
                rows.append({"sweep": sweep, "selector": name, "n_hypotheses": len(hyps),
                             "n_landmarks": n_l, "trial": k, "select_ms": ms, "hypgen_ms": hyp_ms,
                             "total_ms": ms + hyp_ms})
        if on_point:
            on_point()
    return rows

"""The synthetic experiment's configuration: frozen dataclasses (``configs/synth.yaml`` holds the
same defaults; the choices are described in :mod:`emse3_cli.synth`)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..checks import at_least, in_open_unit, non_negative, positive, require
from ..select import PnpSettings, SelectConfig
from ..types import StereoCalib

__all__ = ["CameraConfig", "VolumeConfig", "MotionConfig", "PnpConfig", "TimingConfig",
           "SynthConfig"]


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
    """The OpenCV ``solvePnPRansac`` references (:func:`emse3_cli.select.pnp.pnp_estimate`)."""

    threshold_px: float = 2.0     # RANSAC / MAGSAC reprojection threshold, px (4 σ at 0.5 px)
    iterations: int = 2000        # maximum RANSAC iterations
    confidence: float = 0.999
    refine_lm: bool = True        # Levenberg-Marquardt refine on the inliers

    def __post_init__(self) -> None:
        positive(self, "threshold_px")
        at_least(self, 1, "iterations")
        in_open_unit(self, "confidence")

    def settings(self, sigma_px: float) -> PnpSettings:
        """What the pnp references get (:class:`emse3_cli.select.PnpSettings`; their method is
        their own), with the image noise ``sigma_px`` for the covariance."""
        return PnpSettings(threshold_px=self.threshold_px, iterations=self.iterations,
                           confidence=self.confidence, sigma_px=sigma_px,
                           refine_lm=self.refine_lm)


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
    selectors: tuple[str, ...] = ()      # empty: select.SYNTH_SELECTORS (the references too)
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

"""The imperfections of real rigs and streets (the ``hard`` preset), each a switch with a size.

Every key below is off (0, False) by default, so a scene.yaml without them renders the demo's
images bit for bit; ``StreetConfig.hard()``, ``ExposureConfig.hard()``, ``RigErrorConfig.hard()``
and the ``HARD_*`` overrides are the ``hard`` preset's sizes. Where each figure comes from
(docs/hard-world.md has the table):

- *KITTI 00*: measured on KITTI odometry 00 frames 0-99 (``../shared/data``) in this
  repository: ``scripts/measure_kitti_photometry.py`` (noise, exposure steps, left/right gain)
  and ``emse3 run`` (its ``stereo_dy_px`` median 0.103 px, its disparity offset estimate
  -0.16 px);
- *KITTI raw*: the image_00 / image_01 timestamps of KITTI raw 2011_09_26_drive_0001
  (``../shared/data/kitti_raw``): rms difference 1.06 ms (median 0.0005 ms, max 2.7 ms);
- *KITTI paper*: Geiger et al., "Vision meets robotics: the KITTI dataset", IJRR 2013: the
  cameras' shutter time is adjusted dynamically, at most 2 ms; both Flea2 cameras (Sony ICX267
  CCD) are global shutter;
- *EuRoC*: Burri et al., IJRR 2016: the MT9V034 cameras are global shutter, hardware
  triggered (readout 0 for both rigs: the rolling shutter stays off in ``hard``);
- *chosen*: a figure no dataset publishes (calibration errors, street furniture densities); the
  docstring says what it is scaled on.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

from ..checks import non_negative

__all__ = ["StreetConfig", "ExposureConfig", "RigErrorConfig", "HARD_CAMERA", "HARD_CITY",
           "HARD_PHOTOMETRY"]


@dataclass(frozen=True)
class StreetConfig:
    """A street's hard parts: parked cars, trees, shadows, weak texture, repeated windows.

    parked_cars_per_100m : 1 per 100 m of each curb (hard 8: a parallel-parking bay is 5.5-6 m,
        so about half of a curb's 17 bays taken; chosen). Static cars (no motion), the same
        paint and glass as the moving ones.
    trees_per_100m : 1 per 100 m of each sidewalk (hard 6: street trees every 10-20 m;
        chosen). A trunk and a crown of high-frequency leaf texture (repetitive, low-contrast
        features that match ambiguously).
    shadow_darkness : 1, brightness lost in cast shadows (hard 0.6: shade at 0.4 of sunlit, a
        direct-to-diffuse irradiance ratio of 1.5 under a clear sky; chosen); the ground beside
        the facades on the sun's side over ``shadow_width_m`` (varying +-50 % along the street)
        and under each tree's crown.
    shadow_width_m : m, the facades' shadow band on the ground (hard 5: 10-20 m facades at the
        sun's 40 deg elevation cast 12-24 m, cut by the facade's angle to the sun; chosen).
    texture_contrast : 1, scale of the fine texture (noise, stains) of road and facades (hard
        0.8: tuned so that the stereo matches per frame come within 30 % of KITTI 00's median,
        819 (0.45 gave 402); set to match rather than measured).
    repeated_windows : identical windows in identical grids (no per-window tint): matches that
        a descriptor cannot tell apart (hard True).
    """

    parked_cars_per_100m: float = 0.0
    trees_per_100m: float = 0.0
    shadow_darkness: float = 0.0
    shadow_width_m: float = 5.0
    texture_contrast: float = 1.0
    repeated_windows: bool = False

    def __post_init__(self) -> None:
        non_negative(self, "parked_cars_per_100m", "trees_per_100m", "shadow_width_m",
                     "texture_contrast")
        if not 0 <= self.shadow_darkness < 1:
            raise ValueError(f"shadow_darkness is {self.shadow_darkness}; set it to a value "
                             "in [0, 1) (0: no shadows)")

    @property
    def active(self) -> bool:
        return self != StreetConfig()

    @staticmethod
    def hard() -> "StreetConfig":
        return StreetConfig(parked_cars_per_100m=8.0, trees_per_100m=6.0, shadow_darkness=0.6,
                            shadow_width_m=5.0, texture_contrast=0.8, repeated_windows=True)


@dataclass(frozen=True)
class ExposureConfig:
    """Time in the camera: exposure (motion blur), readout (rolling shutter), trigger offset.

    exposure_s : s, shutter open time; each pixel integrates the scene over it (ego-motion blur:
        ``blur_samples`` views spread over the exposure, by the exact poses; moving objects are
        blurred by the ego-motion only). Hard 0.002: KITTI's longest shutter time (KITTI paper).
    blur_samples : 1, views averaged over the exposure (>= 2 when exposure_s > 0).
    readout_s : s, time from the first to the last row (rolling shutter, row v exposed at
        ``t + readout (v - cy) / height``); hard 0: KITTI's and EuRoC's cameras are global
        shutter. 0.03 is a typical CMOS readout (a phone or dashcam sensor; chosen).
    trigger_offset_s : s, the right camera exposes this much after the left one (the images
        and the ground truth are stamped at the left camera's time). Hard 0.001: the rms
        difference of KITTI raw's image_00 / image_01 timestamps (1.06 ms, an upper bound: they
        are recording stamps).

    Frame times are the centre of the exposure and of the readout (the centre row): the ground
    truth poses are exact at those instants; between frames the poses are interpolated
    (translation linearly, rotation by slerp) between the exact frame poses.
    """

    exposure_s: float = 0.0
    blur_samples: int = 5
    readout_s: float = 0.0
    trigger_offset_s: float = 0.0

    def __post_init__(self) -> None:
        non_negative(self, "exposure_s", "readout_s")
        if not 2 <= self.blur_samples <= 16:
            raise ValueError(f"blur_samples is {self.blur_samples}; set it to 2-16")
        if not abs(self.trigger_offset_s) <= 0.05:
            raise ValueError(f"trigger_offset_s is {self.trigger_offset_s}; set it within "
                             "+-0.05 s (a trigger offset, not a frame)")

    @property
    def active(self) -> bool:
        return bool(self.exposure_s or self.readout_s or self.trigger_offset_s)

    @staticmethod
    def hard() -> "ExposureConfig":
        return ExposureConfig(exposure_s=0.002, blur_samples=5, readout_s=0.0,
                              trigger_offset_s=0.001)


@dataclass(frozen=True)
class RigErrorConfig:
    """The calibration written beside the frames (calib.yaml) against the rig that rendered them.

    The images come from the rig of ``camera`` (rotated right camera below); calib.yaml says
    ``baseline (1 + baseline_rel)``, ``f (1 + focal_rel)``, ``cx + cx_px``, ``cy + cy_px`` and
    nothing of the rotation; the disparity bias is ``camera.disparity_bias_px`` (hard -0.16 px:
    the offset ``emse3 run`` estimates on KITTI 00).

    baseline_rel : 1 (hard 0.002: 1 mm of KITTI's 0.54 m; chosen: a checkerboard calibration's
        baseline standard error is of this order).
    focal_rel : 1 (hard 0.001: 0.5 px of 500 px; chosen likewise).
    cx_px, cy_px : px (hard 0.5 and -0.3; chosen: principal points are the worst-determined
        intrinsics, half a pixel is a good calibration).
    rect_pitch_px : px, the right camera turned about its x axis by ``rect_pitch_px / f`` rad:
        its rows sit this much lower, ``stereo_dy`` (y_l - y_r) is -this at the image centre
        (hard -0.12: KITTI 00's stereo_dy_px median, +0.103 px, and 0.02 px more that the turn
        below takes back from the median on this world's features, which sit left of centre
        more often; tuned from the KITTI figure).
    rect_roll_px : px, the right camera turned about its optical axis by ``rect_roll_px /
        (width / 2)`` rad: rows off by +-this at the left and right borders, 0 at the centre
        (hard 0.6; tuned: with the noise and blur it brings stereo_dy_spread_px towards KITTI
        00's 0.36 px; 0.25 and 0.45 gave 0.22-0.24 px).
    """

    baseline_rel: float = 0.0
    focal_rel: float = 0.0
    cx_px: float = 0.0
    cy_px: float = 0.0
    rect_pitch_px: float = 0.0
    rect_roll_px: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            lim = 0.05 if f.name.endswith("_rel") else 5.0
            if not abs(v) <= lim:
                raise ValueError(f"{f.name} is {v}; set it within +-{lim} (a calibration "
                                 "error, not a different rig)")

    @property
    def active(self) -> bool:
        return self != RigErrorConfig()

    @staticmethod
    def hard() -> "RigErrorConfig":
        return RigErrorConfig(baseline_rel=0.002, focal_rel=0.001, cx_px=0.5, cy_px=-0.3,
                              rect_pitch_px=-0.12, rect_roll_px=0.6)


#: the hard preset's camera: KITTI 00's disparity offset (emse3 run's estimate there)
HARD_CAMERA = {"disparity_bias_px": -0.16}
#: the hard preset's city: windows on every building; more open squares and far buildings
#: (a street's depth: many points beyond 40 baselines, 16 m for the 0.4 m rig)
HARD_CITY = {"window_share": 1.0, "open_squares": 4, "far_buildings": 40}
#: the hard preset's sensor, KITTI 00 (scripts/measure_kitti_photometry.py): read noise 1.39
#: DN, shot factor 0.12 DN^0.5, exposure step 0.034 (log, upper bound), left/right gain -0.015
#: (log, median) with a per-frame spread below 0.033 (upper bound; 0.02 kept)
HARD_PHOTOMETRY = {"noise_sigma": 1.39, "shot_noise": 0.12, "gain_sigma": 0.033,
                   "stereo_gain_sigma": 0.015, "stereo_gain_jitter": 0.02}

"""Configuration of ``emse3 render`` (YAML -> frozen dataclasses; every key has a unit and a default).

Two presets share these defaults and differ only in the loop and its length:

- ``demo``: straights of 44 m and 12 m with 10 m corners: a 174.8 m loop, 311 frames at 10 Hz
  (sized so that the whole ``emse3 demo`` fits in about three minutes on 2 cores);
- ``long``: straights of 360 m and 150 m with 15 m corners: a 1114 m loop, 1321 frames.

A third, ``hard`` (and ``hard-long``, its 1.1 km loop), turns on the imperfections of real rigs
and streets of :mod:`.imperfections` (street scene, exposure, calibration errors), each sized
from KITTI, EuRoC or a data sheet there; every one of them off gives the demo's images.

The frame rate defaults to KITTI's 10 Hz rather than the paper's 30 Hz: at urban speeds it gives
KITTI-like motions of about 1 m per frame, and a loop of a few hundred metres in a few hundred
frames, which is what lets the demo (render + run + comparison) finish in minutes. ``rate_hz:
30`` reproduces the paper's rig (three times the frames for the same loop).

World frame: x east, y down (gravity), z north; the ground is the plane y = 0. The camera frame
(METHOD.md section 0): x right, y down, z forward.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

from .imperfections import ExposureConfig, RigErrorConfig, StreetConfig

__all__ = ["CameraConfig", "LoopConfig", "DriveConfig", "CityConfig", "TrafficConfig",
           "MovingObject", "PhotometryConfig", "RenderConfig", "PRESETS", "preset",
           "ExposureConfig", "RigErrorConfig", "StreetConfig"]


@dataclass(frozen=True)
class CameraConfig:
    """A rectified stereo pair (both cameras identical, the right one ``baseline`` along x)."""

    width: int = 640                # px
    height: int = 480               # px
    f: float = 500.0                # px, focal length (horizontal field of view 65 deg)
    cx: float | None = None         # px, principal point (None: (width - 1) / 2)
    cy: float | None = None         # px, principal point (None: (height - 1) / 2)
    baseline: float = 0.40          # m, left to right optical centre (the paper's rig)
    height_m: float = 1.60          # m, left camera above the ground
    supersample: int = 2            # 1, samples per pixel and axis (anti-aliasing)
    near_m: float = 0.3             # m, near clipping distance
    disparity_bias_px: float = 0.0  # px, the right image is shifted right by this: every
    #                                 measured disparity is this much smaller than the true one
    #                                 (a calibration error; ``emse3 run`` should estimate +this)
    vertical_bias_px: float = 0.0   # px, the right image is shifted down by this: every stereo
    #                                 match has y_l - y_r = -this (a rectification error;
    #                                 ``emse3 run`` reports it in report.json's ``rectification``)

    def __post_init__(self) -> None:
        if self.width < 32 or self.height < 32:
            raise ValueError("camera width and height must be >= 32 px")
        if not (self.f > 0 and self.baseline > 0 and self.height_m > 0 and self.near_m > 0):
            raise ValueError("camera f, baseline, height_m and near_m must be > 0")
        if not 1 <= self.supersample <= 4:
            raise ValueError("camera supersample must be 1-4")


@dataclass(frozen=True)
class LoopConfig:
    """The closed street loop: a rounded rectangle driven clockwise (right turns) seen from above."""

    length_x_m: float = 44.0        # m, straight part of the east-west sides
    length_z_m: float = 12.0        # m, straight part of the north-south sides
    corner_radius_m: float = 10.0   # m, radius of the four corners (of the driven lane)
    lane_width_m: float = 3.5       # m, the vehicle drives the centre of the right lane of two
    sidewalk_m: float = 3.0         # m, sidewalk between road edge and facades

    def __post_init__(self) -> None:
        if not (self.length_x_m >= 0 and self.length_z_m >= 0):
            raise ValueError("loop lengths must be >= 0")
        if not self.corner_radius_m > self.lane_width_m + self.sidewalk_m:
            raise ValueError("loop corner_radius_m must exceed lane_width_m + sidewalk_m")


@dataclass(frozen=True)
class DriveConfig:
    """The vehicle's speed profile and body motion along the loop."""

    rate_hz: float = 10.0           # Hz, frame rate (KITTI's; the paper's rig ran at 30 Hz)
    cruise_mps: float = 12.0        # m/s on the straights (43 km/h)
    corner_mps: float = 6.5         # m/s in the corners (lateral acceleration 4 m/s^2 at 10 m)
    accel_mps2: float = 2.5         # m/s^2, largest acceleration
    brake_mps2: float = 3.0         # m/s^2, largest deceleration
    stops_m: tuple[float, ...] = (50.0,)  # m along the loop where the vehicle stops (walkers
    #                                 cross 8 m ahead of each stop)
    stop_s: float = 2.0             # s standing at each stop
    start_standing_s: float = 0.3   # s standing before driving off (and after arriving)
    pitch_per_mps2_deg: float = 0.4  # deg of pitch (nose down) per m/s^2 of deceleration
    roll_per_mps2_deg: float = 0.5  # deg of roll per m/s^2 of lateral acceleration
    bump_deg: float = 0.15          # deg, amplitude of smooth random pitch and roll (road)
    bump_height_m: float = 0.005    # m, amplitude of smooth random heave
    weave_m: float = 0.10           # m, amplitude of smooth lateral wander inside the lane

    def __post_init__(self) -> None:
        if not (self.rate_hz > 0 and self.cruise_mps > 0 and self.corner_mps > 0
                and self.accel_mps2 > 0 and self.brake_mps2 > 0):
            raise ValueError("drive rate, speeds and accelerations must be > 0")


@dataclass(frozen=True)
class CityConfig:
    """Static scene: facades along both sides, open squares with far background, far ring."""

    building_width_m: tuple[float, float] = (8.0, 24.0)   # m, facade width range
    building_height_m: tuple[float, float] = (6.0, 22.0)  # m, height range
    building_depth_m: float = 10.0  # m, depth of each building box
    gap_m: tuple[float, float] = (1.0, 4.0)   # m, alleys between buildings
    open_squares: int = 2           # 1, gaps of ``square_m`` in the outer facades
    square_m: float = 30.0          # m, width of an open square
    far_distance_m: float = 90.0    # m, far buildings beyond the outer facades
    far_buildings: int = 24         # 1, boxes in the far ring
    window_share: float = 0.8       # 1, share of buildings with window grids


@dataclass(frozen=True)
class MovingObject:
    """A box moving in loop coordinates: arc length s (m, along the driving direction) and
    lateral offset l (m, to the left of the driven lane's centre; the oncoming lane is at
    +lane_width): ``s = s0 + speed (t - t_move)``, ``l = lateral + lateral_mps (t - t_move)``
    from ``t_move_s`` on. ``follow_gap_m`` makes it drive ahead of the vehicle at that distance
    (then ``s0_m``/``speed_mps`` are ignored)."""

    kind: str = "car"               # "car" | "truck" | "pedestrian" (sets the size)
    s0_m: float = 0.0               # m, arc length at t = 0
    speed_mps: float = 0.0          # m/s along the loop (negative: oncoming)
    lateral_m: float = 0.0          # m at t = 0
    lateral_mps: float = 0.0        # m/s (crossing pedestrians)
    follow_gap_m: float | None = None  # m ahead of the vehicle, varying by +-30 % slowly
    t_move_s: float = 0.0           # s, standing at (s0_m, lateral_m) until this time
    t_start_s: float = 0.0          # s, the object exists from this time ...
    t_end_s: float = 1e9            # s ... to this one

    def __post_init__(self) -> None:
        if self.kind not in ("car", "truck", "pedestrian"):
            raise ValueError(f"moving object kind {self.kind!r} unknown; use car, truck or "
                             "pedestrian")


@dataclass(frozen=True)
class TrafficConfig:
    """Independently moving objects (the paper's outliers, Fig. 1)."""

    lead_car: bool = True           # a car driving ahead in the same lane
    lead_gap_m: float = 14.0        # m, its mean distance
    oncoming_cars: int = 6          # 1, cars in the oncoming lane spread over the loop
    oncoming_mps: float = 8.0       # m/s
    crossing_pedestrians: int = 3   # 1, pedestrians crossing at the stop(s)
    extra: tuple[MovingObject, ...] = ()  # further objects, explicit


@dataclass(frozen=True)
class PhotometryConfig:
    """Sensor effects after rendering."""

    noise_sigma: float = 1.5        # DN (of 255), Gaussian read noise
    shot_noise: float = 0.02        # DN^0.5: shot noise sigma = shot_noise * sqrt(255 * I) DN
    gain_sigma: float = 0.03        # 1, frame-to-frame step of the exposure gain (log), a
    #                                 mean-reverting walk (auto-exposure): factor 0.9 per frame
    stereo_gain_sigma: float = 0.03  # 1, constant gain difference between the cameras (log)
    vignetting: float = 0.25        # 1, brightness loss at the image corner (cos^4-like)
    sun_azimuth_deg: float = 35.0   # deg, light direction for face shading
    sun_elevation_deg: float = 40.0  # deg
    stereo_gain_jitter: float = 0.0  # 1, per-frame independent gain difference between the
    #                                 cameras (log; each camera's own auto-exposure step)

    def __post_init__(self) -> None:
        for k in ("noise_sigma", "shot_noise", "gain_sigma", "stereo_gain_sigma",
                  "stereo_gain_jitter"):
            if not getattr(self, k) >= 0:
                raise ValueError(f"{k} is {getattr(self, k)}; set it to a value >= 0")
        if not 0 <= self.vignetting < 1:
            raise ValueError(f"vignetting is {self.vignetting}; set it to a value in [0, 1)")


@dataclass(frozen=True)
class RenderConfig:
    """Everything a rendered sequence depends on (written as ``scene.yaml``)."""

    preset: str = "demo"            # name, informational: which preset these values came from
    seed: int = 0                   # 1, seeds textures, buildings, traffic and sensor noise
    frames: int | None = None       # 1, render the first N frames (None: the whole loop)
    camera: CameraConfig = field(default_factory=CameraConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    drive: DriveConfig = field(default_factory=DriveConfig)
    city: CityConfig = field(default_factory=CityConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    photometry: PhotometryConfig = field(default_factory=PhotometryConfig)
    street: StreetConfig = field(default_factory=StreetConfig)
    exposure: ExposureConfig = field(default_factory=ExposureConfig)
    rig_error: RigErrorConfig = field(default_factory=RigErrorConfig)

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if self.frames is not None and self.frames < 2:
            raise ValueError(f"frames must be >= 2, got {self.frames}")


PRESETS: dict[str, RenderConfig] = {
    "demo": RenderConfig(),     # the defaults above
    "long": RenderConfig(
        preset="long",
        loop=LoopConfig(length_x_m=360.0, length_z_m=150.0, corner_radius_m=15.0),
        drive=DriveConfig(corner_mps=5.5, accel_mps2=1.5, brake_mps2=2.5,
                          stops_m=(200.0, 640.0), stop_s=3.0),
        city=CityConfig(open_squares=6),
        traffic=TrafficConfig(oncoming_cars=20, crossing_pedestrians=6)),
}


def _hard(base: RenderConfig, name: str) -> RenderConfig:
    """``base`` (demo or long) with every imperfection of :mod:`.imperfections` at its default."""
    from .imperfections import HARD_CAMERA, HARD_CITY, HARD_PHOTOMETRY
    return replace(base, preset=name, street=StreetConfig.hard(), exposure=ExposureConfig.hard(),
                   rig_error=RigErrorConfig.hard(),
                   camera=replace(base.camera, **HARD_CAMERA),
                   city=replace(base.city, **HARD_CITY),
                   photometry=replace(base.photometry, **HARD_PHOTOMETRY))


PRESETS["hard"] = _hard(PRESETS["demo"], "hard")
PRESETS["hard-long"] = _hard(PRESETS["long"], "hard-long")


def preset(name: str) -> RenderConfig:
    """The named preset (``demo``, ``long``, ``hard``, ``hard-long``); ValueError otherwise."""
    if name not in PRESETS:
        raise ValueError(f"preset {name!r} unknown; known: {', '.join(PRESETS)}")
    return PRESETS[name]


def with_overrides(cfg: RenderConfig, frames: int | None = None, seed: int | None = None,
                   disparity_bias_px: float | None = None) -> RenderConfig:
    """A copy with the command-line overrides applied (None keeps the value)."""
    if frames is not None:
        cfg = replace(cfg, frames=frames)
    if seed is not None:
        cfg = replace(cfg, seed=seed)
    if disparity_bias_px is not None:
        cfg = replace(cfg, camera=replace(cfg.camera, disparity_bias_px=disparity_bias_px))
    return cfg

"""What every feature kind shares: the configuration, the descriptor table, grey conversion (METHOD.md section 1).

:class:`MatcherConfig` holds the parameters of all kinds (one config block, ``matcher:``);
:data:`DETECTORS` the descriptor table of each kind (OpenCV factory, norm, dtype, default
threshold). The data types every kind returns (:class:`~.types.FrameFeatures`,
:class:`~.types.KltTrack`, :class:`~.types.Prediction`) are in :mod:`.types`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

import cv2
import numpy as np

from ..checks import at_least, optional_positive, positive, require
from .types import FrameFeatures

__all__ = ["MatcherConfig", "DETECTORS"]


# ---------------------------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class MatcherConfig:
    """Parameters of the feature matcher (METHOD.md section 1). Every field has a unit comment."""

    detector: str = "sift"               # "sift" (accurate) | "orb" | "klt" (tracked corners,
                                         # fast mode), see DETECTORS
    n_features: int = 2000               # features kept per image (strongest responses)
    ratio: float = 0.8                   # Lowe ratio test: best < ratio * second best (both ways)
    max_descriptor_distance: float | None = None  # absolute threshold in descriptor units
                                         # (SIFT: L2 of OpenCV's 512-norm descriptors, ORB:
                                         # Hamming bits of 256); None = detector default
    epipolar_band_px: float = 2.0        # px, max |y_l - y_r| of a stereo match (rectified)
    epipolar_mad_k: float | None = None  # 1, drop quads whose y_l - y_r lies beyond k robust
                                         # sigmas (1.4826 MAD) of the frame's median
                                         # (stereo.epipolar_gate; 3.5 as published, opt-in:
                                         # README); None = the band only
    epipolar_floor_px: float = 0.25      # px, the gate never cuts closer than this
    min_disparity_px: float = 0.5        # px, smallest accepted disparity x_l - x_r (> 0)
    max_disparity_px: float = 300.0      # px, largest accepted disparity
    subpixel: bool = True                # refine x_r by ZNCC + parabola along the row
    subpixel_patch_radius_px: int = 4    # px, correlation patch is (2h+1) x (2h+1)
    subpixel_search_px: int = 2          # px, integer shifts +-S searched in the first iteration
    subpixel_iterations: int = 3         # Gauss-Newton steps after the parabola (>= 0)
    subpixel_min_zncc: float = 0.5       # 1, drop stereo matches whose best ZNCC is below this
    feature_sigma_px: float = 0.3        # px, σ of a median-size feature with isotropic
                                         # median-strength G (METHOD.md section 1, eq. 18)
    grammian_radius_px: int = 3          # px, Grammian window is (2r+1) x (2r+1) (eq. 18)
    grammian_min_eig_ratio: float = 0.05  # 1, eigenvalue floor of G as a fraction of g_ref
    max_temporal_motion_px: float | None = 300.0  # px, max |p_t - p_{t-1}| of a temporal
                                         # match on the left image; None = no gate
    sift_contrast_threshold: float = 0.04  # 1, OpenCV SIFT contrastThreshold
    sift_detect_scale: float = 1.0       # 1, sift: the image is resized by this factor before
                                         # OpenCV's SIFT (which doubles it for its first octave):
                                         # 1 = OpenCV's own, 0.5 = no octave finer than the image
                                         # (~3x faster, fewer fine-scale features)
    orb_subpixel_radius_px: int = 2      # px, cornerSubPix half-window for ORB keypoints (0: off)
    orb_fast_threshold: int = 20         # intensity levels, OpenCV ORB fastThreshold
    klt_quality_level: float = 0.001     # 1, goodFeaturesToTrack qualityLevel (fraction of the
                                         # strongest corner's min-eigenvalue response)
    klt_min_distance_px: float = 8.0     # px, minimum distance between two corners (spread)
    klt_block_size_px: int = 5           # px, corner-response window; also the constant
                                         # feature size s of eq. 18 for corners
    klt_subpixel_radius_px: int = 3      # px, cornerSubPix half-window (0: off)
    klt_window_px: int = 9               # px, Lucas-Kanade window (odd)
    klt_pyramid_levels: int = 4          # 1, LK pyramid levels above the image (0: single level)
    klt_max_roundtrip_px: float = 0.5    # px, a track (stereo or temporal) must come back within
                                         # this distance when tracked back (left-right check,
                                         # forward-backward consistency)
    klt_bucket_px: float | None = 64.0   # px, klt: side of the square buckets that spread the
                                         # corners (LIBVISO2's bucketing); None = no buckets
    klt_bucket_max: int = 8              # 1, klt: strongest corners kept per bucket
    klt_row_refine: bool = False         # klt: refine LK's x_r by the ZNCC row search of the
                                         # descriptor modes (with ``subpixel``); False = LK's own
                                         # sub-pixel x_r (as accurate on every shared clip)
    klt_temporal_levels: int | None = None  # 1, klt: LK pyramid levels of the temporal track
                                         # (t-1 -> t); None = klt_pyramid_levels
    klt_predicted_levels: int = 2        # 1, klt: LK pyramid levels of the t-1 -> t track when
                                         # it starts from a motion prediction (match_frames)
    klt_lk_iterations: int = 30          # 1, klt: LK iterations per pyramid level at most
    klt_lk_epsilon_px: float = 0.01      # px, klt: LK stops when an update is smaller
    klt_continue_tracks: bool = False    # klt: frame t's points for the next match are its
                                         # tracked points plus fresh corners away from them
                                         # (tracks go on over frames: less drift, a little
                                         # more per-frame error); False: fresh corners only
    parallel_detect: bool = True         # detect left and right in two threads
    stereo_search: str = "descriptors"   # sift/orb: how the right image point is found:
                                         # "descriptors" (detect on both, mutual best) |
                                         # "lk" (detect on the left only, LK along the row)
    stereo_gain_match: bool = True       # left -> right LK (klt, stereo_search "lk") tracks
                                         # into the right image scaled to the left's mean
                                         # and std (cameras with their own exposure)
    min_image_size_px: int = 16          # px, smaller images yield no features

    def __post_init__(self) -> None:
        if self.detector not in DETECTORS:
            raise ValueError(f"detector must be one of {sorted(DETECTORS)}, got {self.detector!r}")
        require(self.stereo_search in ("descriptors", "lk"), "stereo_search",
                self.stereo_search, '"descriptors" or "lk"')
        if self.n_features < 1:
            raise ValueError(f"n_features must be >= 1, got {self.n_features}")
        if not 0 < self.ratio <= 1:
            raise ValueError(f"ratio must be in (0, 1], got {self.ratio}")
        if not 0 < self.min_disparity_px < self.max_disparity_px:
            raise ValueError("need 0 < min_disparity_px < max_disparity_px, got "
                             f"{self.min_disparity_px}, {self.max_disparity_px}")
        if self.epipolar_band_px < 0:
            raise ValueError(f"epipolar_band_px must be >= 0, got {self.epipolar_band_px}")
        optional_positive(self, "epipolar_mad_k")
        if not self.epipolar_floor_px >= 0:
            raise ValueError(f"epipolar_floor_px must be >= 0, got {self.epipolar_floor_px}")
        if self.subpixel_patch_radius_px < 1 or self.subpixel_search_px < 1:
            raise ValueError("subpixel_patch_radius_px and subpixel_search_px must be >= 1")
        if self.subpixel_iterations < 0:
            raise ValueError(f"subpixel_iterations must be >= 0, got {self.subpixel_iterations}")
        if self.feature_sigma_px <= 0:
            raise ValueError(f"feature_sigma_px must be > 0, got {self.feature_sigma_px}")
        if self.grammian_radius_px < 1:
            raise ValueError(f"grammian_radius_px must be >= 1, got {self.grammian_radius_px}")
        if not 0 < self.grammian_min_eig_ratio <= 1:
            raise ValueError("grammian_min_eig_ratio must be in (0, 1], got "
                             f"{self.grammian_min_eig_ratio}")
        if self.max_temporal_motion_px is not None and self.max_temporal_motion_px <= 0:
            raise ValueError("max_temporal_motion_px must be > 0 or None")
        if self.klt_window_px < 3 or self.klt_window_px % 2 == 0:
            raise ValueError(f"klt_window_px must be odd and >= 3, got {self.klt_window_px}")
        if self.klt_pyramid_levels < 0 or self.klt_block_size_px < 1 \
                or self.klt_subpixel_radius_px < 0:
            raise ValueError("klt_pyramid_levels and klt_subpixel_radius_px must be >= 0, "
                             "klt_block_size_px >= 1")
        if not 0 < self.klt_quality_level < 1 or self.klt_min_distance_px < 0:
            raise ValueError("klt_quality_level must be in (0, 1), klt_min_distance_px >= 0")
        if not self.klt_max_roundtrip_px > 0:
            raise ValueError(f"klt_max_roundtrip_px must be > 0, got {self.klt_max_roundtrip_px}")
        optional_positive(self, "klt_bucket_px")
        at_least(self, 1, "klt_bucket_max", "klt_lk_iterations")
        at_least(self, 0, "klt_predicted_levels")
        if self.klt_temporal_levels is not None:
            at_least(self, 0, "klt_temporal_levels")
        positive(self, "klt_lk_epsilon_px")
        optional_positive(self, "max_descriptor_distance")
        positive(self, "sift_contrast_threshold")
        require(0.25 <= self.sift_detect_scale <= 1.0, "sift_detect_scale",
                self.sift_detect_scale, "a factor between 0.25 and 1")
        require(-1.0 <= self.subpixel_min_zncc <= 1.0, "subpixel_min_zncc", self.subpixel_min_zncc,
                "a correlation between -1 and 1")
        at_least(self, 0, "orb_subpixel_radius_px")
        at_least(self, 1, "orb_fast_threshold", "min_image_size_px")

    @property
    def descriptor_threshold(self) -> float:
        """The absolute descriptor-distance threshold in effect (config or detector default)."""
        if self.max_descriptor_distance is not None:
            return float(self.max_descriptor_distance)
        return DETECTORS[self.detector].default_max_distance


class _Detector(NamedTuple):
    create: Callable[[MatcherConfig], "cv2.Feature2D"]
    norm: int                 # cv2 norm type of the descriptor
    dist_dtype: int           # cv2 depth of batchDistance output
    desc_dtype: type          # numpy dtype of the descriptors
    desc_dim: int             # descriptor length (elements)
    default_max_distance: float


DETECTORS: dict[str, _Detector] = {
    "sift": _Detector(
        lambda c: cv2.SIFT_create(nfeatures=c.n_features,
                                  contrastThreshold=c.sift_contrast_threshold),
        cv2.NORM_L2, cv2.CV_32F, np.float32, 128, 300.0),
    "orb": _Detector(
        lambda c: cv2.ORB_create(nfeatures=c.n_features, fastThreshold=c.orb_fast_threshold),
        cv2.NORM_HAMMING, cv2.CV_32S, np.uint8, 32, 64.0),
    # tracked corners: no descriptors (desc is (K, 0)); see klt.extract_klt / klt.match_klt
    "klt": _Detector(None, cv2.NORM_L2, cv2.CV_32F, np.float32, 0, float("inf")),
}


def _grey(image: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        a = cv2.cvtColor(np.ascontiguousarray(a, dtype=np.uint8),
                         cv2.COLOR_BGR2GRAY if a.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if a.ndim != 2:
        raise ValueError(f"{name} image must be (H, W) grey or (H, W, 3) BGR, got {a.shape}")
    if a.dtype != np.uint8:
        if a.dtype == np.uint16:
            a = (a >> 8).astype(np.uint8)
        elif np.issubdtype(a.dtype, np.floating) and a.size and np.nanmax(a) <= 1.0:
            a = np.clip(np.nan_to_num(a) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        else:
            a = np.clip(np.nan_to_num(a.astype(np.float64)), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(a)



def _empty_frame(det: _Detector, n_left: int, n_right: int, timings: dict) -> FrameFeatures:
    return FrameFeatures(np.zeros((0, 4)), np.zeros((0, 2, 2, 2)),
                         np.zeros((0, det.desc_dim), det.desc_dtype), n_left, n_right, timings)

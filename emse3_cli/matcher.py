"""Feature matching: rectified stereo images -> stereo matches -> quad matches (METHOD.md section 1).

Pipeline stage 1. Each stereo frame is processed once by :func:`extract_frame` (detect on the left
and the right image, stereo-match, refine the disparity to sub-pixel, attach eq. 18 covariances);
the resulting :class:`FrameFeatures` is matched against the previous frame's by
:func:`match_frames`, which returns LIBVISO2-style quad matches (:class:`~emse3_cli.types.Matches`).

Conventions (METHOD.md section 0): absolute pixel coordinates of the rectified images, x right,
y down; an observation row is (x_l, y_l, x_r, y_r); disparity d = x_l - x_r > 0.

Matching rules
--------------
* Stereo (one frame): candidates are restricted to the epipolar band |y_l - y_r| <= band and to
  min_disparity <= x_l - x_r <= max_disparity *before* the descriptor search (a sparse candidate
  mask built from the y-sorted right features, then a masked k-NN in OpenCV's ``batchDistance``).
  A match must pass the descriptor-distance threshold and Lowe's ratio test in both directions and
  be the mutual best (left-right consistency).
* Temporal (left images of t-1 and t): the same mutual-best + two-sided ratio test on the left
  descriptors of the stereo matches (back-and-forth consistency), optionally gated by the image
  displacement.
* SIFT reports one location several times with different orientations. Keypoints at the same
  location form a *group*; the second-best neighbour of the ratio test is the best one outside
  the best neighbour's group, and quads are made unique per group (see :func:`match_frames`).

Tracked corners, ``detector="klt"`` [ours] (the fast mode): no descriptors. Each frame detects
its own corners on the left image (``cv2.goodFeaturesToTrack`` with a minimum distance for spread,
refined by ``cv2.cornerSubPix``); stereo matches by pyramidal Lucas-Kanade left -> right, kept when
the right -> left track returns within ``klt_max_roundtrip_px`` (left-right consistency), inside
the epipolar band and the disparity range, then x_r is refined on the row y_l as below (search
+-1 px, minimum ZNCC). Temporal: the stereo points of t-1 are tracked prev-left -> curr-left by LK
with the forward-backward round trip (back-and-forth consistency), and each tracked point gets its
stereo observation at t by the same left -> right LK, started at the t-1 disparity; the quad is
(stereo obs at t-1, stereo obs at t). FrameFeatures.tracking carries the images and the eq. 18
normalisation the next frame needs; ``desc`` is (K, 0). LK is batched by OpenCV (no loop).
Feature size s of eq. 18 is the constant ``klt_block_size_px``; the strength reference g_ref is
the frame's own (the tracked points at t use frame t's).

Sub-pixel disparity [ours]: x_r is re-estimated by zero-mean normalised cross-correlation (ZNCC)
of a (2h+1)^2 left patch around (x_l, y_l) against right patches on the same rectified row y_l:
integer shifts around the keypoint's x_r, a 1-D parabola through the cost 1 - ZNCC at the best
shift and its neighbours, then a few 1-D Gauss-Newton (Lucas-Kanade) steps on the normalised
patches (:func:`refine_disparity`). All patches of all features are sampled in one bilinear
``cv2.remap`` call per image and step; no Python loop over features.

Covariance (eq. 18) [ours normalisation]: Σ_i = c s_i G_i^-1, s_i the keypoint size (diameter in
px, OpenCV ``KeyPoint.size``), G_i the gradient Grammian sum_w ∇I ∇I^T over a
(2r+1)^2 window (Sobel 3x3 gradients in intensity levels per px). The constant is
c = σ0^2 g_ref / s_ref with σ0 = ``feature_sigma_px``, s_ref the median size and g_ref the median
of tr(G_i)/2 (the mean eigenvalue, the "strength") over all stereo-matched features of the frame,
left and right pooled; so a feature of median size whose G is isotropic with median strength gets
Σ = σ0^2 I. Eigenvalues of G are clamped from below at ``grammian_min_eig_ratio`` g_ref.

This is the only core module that imports cv2.
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import cv2
import numpy as np

from .checks import at_least, optional_positive, positive, require
from .errors import UserError
from .types import Matches, StereoCalib

__all__ = ["MatcherConfig", "FrameFeatures", "extract_frame", "match_frames",
           "structure_tensor", "sample_grammian", "grammian_at", "grammian_covariance", "refine_disparity",
           "DETECTORS", "KltTrack"]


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
    orb_subpixel_radius_px: int = 2      # px, cornerSubPix half-window for ORB keypoints (0: off)
    orb_fast_threshold: int = 20         # intensity levels, OpenCV ORB fastThreshold
    klt_quality_level: float = 0.001     # 1, goodFeaturesToTrack qualityLevel (fraction of the
                                         # strongest corner's min-eigenvalue response)
    klt_min_distance_px: float = 8.0     # px, minimum distance between two corners (spread)
    klt_block_size_px: int = 5           # px, corner-response window; also the constant
                                         # feature size s of eq. 18 for corners
    klt_subpixel_radius_px: int = 3      # px, cornerSubPix half-window (0: off)
    klt_window_px: int = 11              # px, Lucas-Kanade window (odd)
    klt_pyramid_levels: int = 4          # 1, LK pyramid levels above the image (0: single level)
    klt_max_roundtrip_px: float = 0.5    # px, a track (stereo or temporal) must come back within
                                         # this distance when tracked back (left-right check,
                                         # forward-backward consistency)
    parallel_detect: bool = True         # detect left and right in two threads
    min_image_size_px: int = 16          # px, smaller images yield no features

    def __post_init__(self) -> None:
        if self.detector not in DETECTORS:
            raise ValueError(f"detector must be one of {sorted(DETECTORS)}, got {self.detector!r}")
        if self.n_features < 1:
            raise ValueError(f"n_features must be >= 1, got {self.n_features}")
        if not 0 < self.ratio <= 1:
            raise ValueError(f"ratio must be in (0, 1], got {self.ratio}")
        if not 0 < self.min_disparity_px < self.max_disparity_px:
            raise ValueError("need 0 < min_disparity_px < max_disparity_px, got "
                             f"{self.min_disparity_px}, {self.max_disparity_px}")
        if self.epipolar_band_px < 0:
            raise ValueError(f"epipolar_band_px must be >= 0, got {self.epipolar_band_px}")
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
        optional_positive(self, "max_descriptor_distance")
        positive(self, "sift_contrast_threshold")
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
    # tracked corners: no descriptors (desc is (K, 0)); see _extract_klt / _match_klt
    "klt": _Detector(None, cv2.NORM_L2, cv2.CV_32F, np.float32, 0, float("inf")),
}


# ---------------------------------------------------------------------------------------------
# data
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class FrameFeatures:
    """The stereo matches of one rectified frame; reused as ``prev`` for the next pair.

    Attributes
    ----------
    obs : array, shape (K, 4)
        (x_l, y_l, x_r, y_r) absolute px; x_r is sub-pixel refined when ``config.subpixel``
        (y_r stays the right keypoint's y). A SIFT location detected with two orientations can
        appear twice, with different descriptors; :func:`match_frames` makes quads unique.
    cov : array, shape (K, 2, 2, 2)
        2x2 image covariances in px^2, [:, 0] left and [:, 1] right feature (eq. 18).
    desc : array, shape (K, D)
        Left descriptors of the stereo matches (float32, D = 128 for SIFT; uint8, D = 32 for ORB;
        float32, D = 0 for KLT).
    n_left, n_right : int
        Raw feature counts detected in the left and right image (KLT: left corners, and the
        corners tracked into the right image that passed the stereo checks).
    timings_ms : dict of str to float
        Wall time per stage: ``detect``, ``stereo``, ``subpixel``, ``covariance``, ``total``.
    tracking : KltTrack or None
        Only for ``detector="klt"``: what the next frame's temporal tracking needs (the LK
        pyramids of both images and the eq. 18 normalisation of this frame). None otherwise.
    """

    obs: np.ndarray
    cov: np.ndarray
    desc: np.ndarray
    n_left: int
    n_right: int
    timings_ms: dict[str, float] = field(default_factory=dict)
    tracking: "KltTrack | None" = None

    def __post_init__(self) -> None:
        for name in ("obs", "cov", "desc"):
            a = np.array(getattr(self, name))
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        k = self.obs.shape[0]
        if self.obs.shape != (k, 4) or self.cov.shape != (k, 2, 2, 2) or self.desc.shape[0] != k:
            raise ValueError(f"FrameFeatures: obs (K,4), cov (K,2,2,2), desc (K,D) expected, got "
                             f"{self.obs.shape}, {self.cov.shape}, {self.desc.shape}")

    def __len__(self) -> int:
        return self.obs.shape[0]


# ---------------------------------------------------------------------------------------------
# small kernels
# ---------------------------------------------------------------------------------------------

def _location_groups(pts: np.ndarray) -> np.ndarray:
    """Group id per point; points at the same location (to 1e-3 px) share an id. (N, 2) -> (N,)."""
    if len(pts) == 0:
        return np.zeros(0, dtype=np.int64)
    key = np.round(np.asarray(pts, dtype=np.float64) * 1e3).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    return inv.reshape(-1)


def _knn(q: np.ndarray, t: np.ndarray, det: _Detector, k: int,
         mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Masked k nearest neighbours of each query descriptor among the train descriptors.

    Returns dist (Nq, k) float64 (inf where fewer than k allowed candidates) and idx (Nq, k)
    int64 (-1 there).
    """
    if len(q) == 0 or len(t) == 0:
        return np.full((len(q), k), np.inf), np.full((len(q), k), -1, dtype=np.int64)
    kk = min(k, len(t))
    kwargs = {} if mask is None else {"mask": mask}
    dist, idx = cv2.batchDistance(q, t, det.dist_dtype, normType=det.norm, K=kk, **kwargs)
    dist = dist.astype(np.float64)
    idx = idx.astype(np.int64)
    dist[idx < 0] = np.inf
    if kk < k:
        dist = np.pad(dist, ((0, 0), (0, k - kk)), constant_values=np.inf)
        idx = np.pad(idx, ((0, 0), (0, k - kk)), constant_values=-1)
    return dist, idx


def _best_with_ratio(dist: np.ndarray, idx: np.ndarray, groups_t: np.ndarray, ratio: float,
                     max_dist: float) -> tuple[np.ndarray, np.ndarray]:
    """Best neighbour per query and whether it passes the threshold and the ratio test.

    The second-best distance is the best one whose train feature lies outside the best one's
    location group (duplicated SIFT orientations are not competitors). (Nq, k) -> (Nq,), (Nq,).
    """
    best = idx[:, 0]
    d1 = dist[:, 0]
    if len(groups_t) == 0:
        return best, np.zeros(len(best), dtype=bool)
    g = np.where(idx >= 0, groups_t[np.maximum(idx, 0)], -1)
    other = (g != g[:, :1]) & (idx >= 0)
    other[:, 0] = False
    d2 = np.where(other, dist, np.inf).min(axis=1)
    ok = (best >= 0) & (d1 <= max_dist) & (d1 < ratio * d2)
    return best, ok


def _mutual_matches(dq: np.ndarray, dt: np.ndarray, mask: np.ndarray | None,
                    groups_q: np.ndarray, groups_t: np.ndarray, det: _Detector,
                    config: MatcherConfig, k: int = 4, mask_t: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mutual-best matches passing the distance threshold and the ratio test in both directions.

    Parameters
    ----------
    dq, dt : array, shape (Nq, D), (Nt, D)   query and train descriptors
    mask : array of uint8, shape (Nq, Nt) or None   allowed pairs (1) for the search
    mask_t : array of uint8, shape (Nt, Nq), optional   ``mask.T`` in C order, if at hand
    groups_q, groups_t : array of int, shape (Nq,), (Nt,)   location groups

    Returns
    -------
    iq, it : array of int, shape (M,)   matched query and train indices
    dist : array, shape (M,)            their descriptor distances
    """
    fd, fi = _knn(dq, dt, det, k, mask)
    if mask is not None and mask_t is None:
        mask_t = np.ascontiguousarray(mask.T)
    bd, bi = _knn(dt, dq, det, k, mask_t)
    thr = config.descriptor_threshold
    fbest, fok = _best_with_ratio(fd, fi, groups_t, config.ratio, thr)
    bbest, bok = _best_with_ratio(bd, bi, groups_q, config.ratio, thr)
    iq = np.nonzero(fok)[0]
    it = fbest[iq]
    keep = bok[it] & (bbest[it] == iq)
    iq, it = iq[keep], it[keep]
    return iq, it, fd[iq, 0]


# ---------------------------------------------------------------------------------------------
# eq. 18: structure tensor and covariances
# ---------------------------------------------------------------------------------------------

def structure_tensor(image: np.ndarray, radius: int) -> np.ndarray:
    """Per-pixel gradient Grammian summed over a (2r+1)^2 box (eq. 18).

    Parameters
    ----------
    image : array, shape (H, W)   grey image (any real dtype), intensity levels
    radius : int                  box radius r in px

    Returns
    -------
    array of float32, shape (3, H, W)
        (Gxx, Gxy, Gyy) = sum_w (Ix^2, Ix Iy, Iy^2), in (intensity levels / px)^2, with Ix, Iy
        the 3x3 Sobel derivatives scaled to levels per px.
    """
    img = np.asarray(image, dtype=np.float32)
    ix = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3, scale=0.125, borderType=cv2.BORDER_REFLECT)
    iy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3, scale=0.125, borderType=cv2.BORDER_REFLECT)
    ks = (2 * radius + 1, 2 * radius + 1)
    box = lambda a: cv2.boxFilter(a, -1, ks, normalize=False, borderType=cv2.BORDER_REFLECT)
    return np.stack([box(ix * ix), box(ix * iy), box(iy * iy)])


def sample_grammian(tensor: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """The Grammian at the nearest pixel of each point: (3, H, W), (N, 2) px -> (N, 2, 2)."""
    _, h, w = tensor.shape
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    c = np.clip(np.rint(p[:, 0]).astype(np.int64), 0, w - 1)
    r = np.clip(np.rint(p[:, 1]).astype(np.int64), 0, h - 1)
    gxx, gxy, gyy = (tensor[i, r, c].astype(np.float64) for i in range(3))
    return np.stack([np.stack([gxx, gxy], -1), np.stack([gxy, gyy], -1)], -2)


def grammian_at(image: np.ndarray, pts: np.ndarray, radius: int) -> np.ndarray:
    """The gradient Grammian (eq. 18) at the nearest pixel of each point, from gathered patches.

    Same numbers as ``sample_grammian(structure_tensor(image, radius), pts)`` (the full-image
    reference) for points at least r + 1 px inside the image (at the border this reflects the
    image, the reference reflects the gradient products), but only (2r+3)^2 pixels per point are
    touched: the patches are gathered with
    one fancy index from the reflect-padded image and differentiated with the 3x3 Sobel kernel.

    Parameters
    ----------
    image : array, shape (H, W)   grey image, intensity levels
    pts : array, shape (N, 2)     (x, y) px
    radius : int                  window radius r, px

    Returns
    -------
    array, shape (N, 2, 2)   (levels / px)^2
    """
    img = np.asarray(image, dtype=np.float32)
    h, w = img.shape
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    if len(p) == 0:
        return np.zeros((0, 2, 2))
    m = radius + 1
    pad = np.pad(img, m, mode="symmetric") if min(h, w) > m else np.pad(img, m, mode="edge")
    c = np.clip(np.rint(p[:, 0]).astype(np.int64), 0, w - 1)
    r = np.clip(np.rint(p[:, 1]).astype(np.int64), 0, h - 1)
    o = np.arange(-m, m + 1)
    P = pad[(r + m)[:, None, None] + o[None, :, None], (c + m)[:, None, None] + o[None, None, :]]
    # 3x3 Sobel / 8 on the interior (2r+1)^2 of each (2r+3)^2 patch
    sy = P[:, :-2, :] + 2.0 * P[:, 1:-1, :] + P[:, 2:, :]       # smooth along y
    ix = (sy[:, :, 2:] - sy[:, :, :-2]) * 0.125
    sx = P[:, :, :-2] + 2.0 * P[:, :, 1:-1] + P[:, :, 2:]       # smooth along x
    iy = (sx[:, 2:, :] - sx[:, :-2, :]) * 0.125
    gxx = (ix * ix).sum(axis=(1, 2), dtype=np.float64)
    gxy = (ix * iy).sum(axis=(1, 2), dtype=np.float64)
    gyy = (iy * iy).sum(axis=(1, 2), dtype=np.float64)
    return np.stack([np.stack([gxx, gxy], -1), np.stack([gxy, gyy], -1)], -2)


def grammian_covariance(G: np.ndarray, sizes: np.ndarray, sigma_px: float, min_eig_ratio: float,
                        size_ref: float | None = None,
                        strength_ref: float | None = None) -> np.ndarray:
    """Image-feature covariance Σ = c s G^-1 (eq. 18), normalised as in the module docstring.

    Parameters
    ----------
    G : array, shape (N, 2, 2)   gradient Grammians, (levels / px)^2
    sizes : array, shape (N,)    feature scale s (keypoint diameter), px
    sigma_px : float             σ0, px: Σ = σ0^2 I for s = size_ref and G = strength_ref I
    min_eig_ratio : float        eigenvalue floor of G, as a fraction of strength_ref
    size_ref, strength_ref : float, optional
        s_ref (px) and g_ref (levels^2/px^2); default: the medians of ``sizes`` and of tr(G)/2.

    Returns
    -------
    array, shape (N, 2, 2)   px^2, symmetric positive definite
    """
    G = np.asarray(G, dtype=np.float64).reshape(-1, 2, 2)
    s = np.asarray(sizes, dtype=np.float64).reshape(-1)
    if len(s) == 0:
        return np.zeros((0, 2, 2))
    if size_ref is None:
        size_ref = float(np.median(s))
    if strength_ref is None:
        strength_ref = float(np.median(0.5 * (G[:, 0, 0] + G[:, 1, 1])))
    size_ref = max(size_ref, 1e-6)
    strength_ref = max(strength_ref, 1e-9)
    lam, vec = np.linalg.eigh(G)
    lam = np.maximum(lam, min_eig_ratio * strength_ref)
    c = sigma_px ** 2 * strength_ref / size_ref
    inv = (vec / lam[:, None, :]) @ np.swapaxes(vec, -1, -2)
    return (c * s)[:, None, None] * inv


# ---------------------------------------------------------------------------------------------
# sub-pixel disparity
# ---------------------------------------------------------------------------------------------

def _patches(image: np.ndarray, x: np.ndarray, y: np.ndarray, h: int) -> np.ndarray:
    """Bilinear (2h+1)^2 patches centred at (x, y) (any equal leading shape) -> (..., P, P)."""
    u = np.arange(-h, h + 1, dtype=np.float32)
    shape = x.shape
    mx = (x.reshape(-1, 1, 1).astype(np.float32) + u[None, None, :])
    my = (y.reshape(-1, 1, 1).astype(np.float32) + u[None, :, None])
    mx, my = np.broadcast_arrays(mx, my)
    p = 2 * h + 1
    # remap is pointwise: lay all samples out as one (rows, 1024) map (cv2 needs rows < 32767)
    total = mx.size
    cols = 1024
    rows = -(-total // cols)
    fx = np.zeros(rows * cols, np.float32)
    fy = np.zeros(rows * cols, np.float32)
    fx[:total] = mx.reshape(-1)
    fy[:total] = my.reshape(-1)
    out = cv2.remap(image, fx.reshape(rows, cols), fy.reshape(rows, cols), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE).reshape(-1)[:total]
    return out.reshape(*shape, p, p)


def _normalised(p: np.ndarray) -> np.ndarray:
    """Zero-mean, unit-norm patches (..., P, P) (flat patches stay ~0)."""
    p = p - p.mean(axis=(-1, -2), keepdims=True)
    return p / np.maximum(np.sqrt((p * p).sum(axis=(-1, -2), keepdims=True)), 1e-6)


def _zncc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """ZNCC of patches a (N, 1, P, P) and b (N, S, P, P) -> (N, S), -1 for flat patches."""
    a = a - a.mean(axis=(-1, -2), keepdims=True)
    b = b - b.mean(axis=(-1, -2), keepdims=True)
    num = (a * b).sum(axis=(-1, -2))
    den = np.sqrt((a * a).sum(axis=(-1, -2)) * (b * b).sum(axis=(-1, -2)))
    return np.where(den > 1e-6, num / np.maximum(den, 1e-6), -1.0)


def refine_disparity(left: np.ndarray, right: np.ndarray, obs: np.ndarray, patch_radius: int,
                     search: int, iterations: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sub-pixel x_r along the rectified row: ZNCC search + parabola, then Gauss-Newton [ours].

    1. Integer shifts -S..S around the starting x_r; the cost 1 - ZNCC gets a 1-D parabola
       through the best shift and its two neighbours (needs an interior minimum).
    2. ``iterations`` Gauss-Newton (1-D Lucas-Kanade) steps on the zero-mean, unit-norm patches:
       ``δ = Σ g (a - b) / Σ g^2`` with a the left patch, b the right patch at x_r and g its
       x-derivative (difference of the normalised patches at x_r ± 0.5). This removes the
       parabola's model error (about 0.03 px median, 0.3 px worst on random texture, against
       0.01 / 0.08 px after three steps; see tests).

    Parameters
    ----------
    left, right : array of float32, shape (H, W)   rectified grey images
    obs : array, shape (N, 4)   (x_l, y_l, x_r, y_r) px; x_r is the starting estimate
    patch_radius : int   h, px: patches are (2h+1)^2, sampled bilinearly on the row y_l
    search : int         S, px: integer shifts of step 1
    iterations : int     Gauss-Newton steps (0 = parabola only)

    Returns
    -------
    x_r : array, shape (N,)     refined right x, px
    zncc : array, shape (N,)    correlation at the final x_r, in [-1, 1]
    ok : array of bool, (N,)    interior minimum in step 1 and Gauss-Newton moved < 1 px
    """
    obs = np.asarray(obs, dtype=np.float64)
    n = len(obs)
    if n == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool)
    xl, yl, xr = obs[:, 0], obs[:, 1], obs[:, 2].copy()
    pl = _patches(left, xl, yl, patch_radius)[:, None]            # (N, 1, P, P)
    sh = np.arange(-search, search + 1, dtype=np.float64)
    xs = xr[:, None] + sh[None, :]
    pr = _patches(right, xs, np.broadcast_to(yl[:, None], xs.shape), patch_radius)
    cost = 1.0 - _zncc(pl, pr)                                    # (N, 2S+1)
    k = np.argmin(cost, axis=1)
    ok = (k > 0) & (k < 2 * search)
    kc = np.clip(k, 1, 2 * search - 1)
    rows = np.arange(n)
    cm, c0, cp = cost[rows, kc - 1], cost[rows, kc], cost[rows, kc + 1]
    den = cm - 2.0 * c0 + cp
    delta = np.where(den > 1e-12, 0.5 * (cm - cp) / np.where(den > 1e-12, den, 1.0), 0.0)
    xr = xr + np.where(ok, sh[kc] + np.clip(delta, -0.5, 0.5), sh[k])
    an = _normalised(pl[:, 0])
    x_gn = xr.copy()
    half = np.array([-0.5, 0.0, 0.5])
    for _ in range(iterations):
        xs = x_gn[:, None] + half[None, :]
        b = _normalised(_patches(right, xs, np.broadcast_to(yl[:, None], xs.shape),
                                 patch_radius))                   # (N, 3, P, P)
        g = b[:, 2] - b[:, 0]
        step = ((an - b[:, 1]) * g).sum(axis=(1, 2)) / np.maximum((g * g).sum(axis=(1, 2)), 1e-9)
        x_gn = x_gn + np.clip(step, -0.5, 0.5)
    ok &= np.abs(x_gn - xr) < 1.0
    xr = np.where(ok, x_gn, xr)
    z = _zncc(pl, _patches(right, xr, yl, patch_radius)[:, None])[:, 0]
    return xr, z, ok


# ---------------------------------------------------------------------------------------------
# public API
# ---------------------------------------------------------------------------------------------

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


def _detect(det: _Detector, config: MatcherConfig, img: np.ndarray):
    """Keypoints of one image -> (pts (N, 2) float64, sizes (N,), desc (N, D))."""
    if min(img.shape) < config.min_image_size_px or int(img.max()) == int(img.min()):
        return (np.zeros((0, 2)), np.zeros(0), np.zeros((0, det.desc_dim), det.desc_dtype))
    kps, desc = det.create(config).detectAndCompute(img, None)
    if desc is None or len(kps) == 0:
        return (np.zeros((0, 2)), np.zeros(0), np.zeros((0, det.desc_dim), det.desc_dtype))
    pts = cv2.KeyPoint_convert(kps).astype(np.float64).reshape(-1, 2)
    if config.detector == "orb" and config.orb_subpixel_radius_px > 0:
        # ORB keypoints sit on the pixel grid of their pyramid level: refine them to sub-pixel
        # corner positions (the temporal and stereo geometry need it; SIFT is sub-pixel already)
        r = int(config.orb_subpixel_radius_px)
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 10, 0.01)
        ref = cv2.cornerSubPix(img, pts.astype(np.float32).reshape(-1, 1, 2), (r, r), (-1, -1),
                               crit).reshape(-1, 2).astype(np.float64)
        moved = np.linalg.norm(ref - pts, axis=1) <= r  # keep the refinement only within the window
        pts = np.where(moved[:, None], ref, pts)
    # cv2 exposes KeyPoint.size only per object: one attribute read each (no array accessor).
    sizes = np.fromiter((kp.size for kp in kps), dtype=np.float64, count=len(kps))
    return pts, sizes, np.ascontiguousarray(desc, dtype=det.desc_dtype)


def _stereo_mask(pl: np.ndarray, pr: np.ndarray, band: float, dmin: float,
                 dmax: float) -> tuple[np.ndarray, np.ndarray]:
    """Allowed stereo pairs as (Nl, Nr) and (Nr, Nl) uint8 masks, built sparsely (y-sorted)."""
    nl, nr = len(pl), len(pr)
    mask = np.zeros((nl, nr), dtype=np.uint8)
    mask_t = np.zeros((nr, nl), dtype=np.uint8)
    if nl == 0 or nr == 0:
        return mask, mask_t
    order = np.argsort(pr[:, 1], kind="stable")
    ys = pr[order, 1]
    lo = np.searchsorted(ys, pl[:, 1] - band, side="left")
    hi = np.searchsorted(ys, pl[:, 1] + band, side="right")
    cnt = hi - lo
    total = int(cnt.sum())
    if total == 0:
        return mask, mask_t
    i = np.repeat(np.arange(nl), cnt)
    start = np.cumsum(cnt) - cnt
    j = order[lo[i] + np.arange(total) - start[i]]
    d = pl[i, 0] - pr[j, 0]
    keep = (d >= dmin) & (d <= dmax)
    mask[i[keep], j[keep]] = 1
    mask_t[j[keep], i[keep]] = 1
    return mask, mask_t


def _empty_frame(det: _Detector, n_left: int, n_right: int, timings: dict) -> FrameFeatures:
    return FrameFeatures(np.zeros((0, 4)), np.zeros((0, 2, 2, 2)),
                         np.zeros((0, det.desc_dim), det.desc_dtype), n_left, n_right, timings)


# ---------------------------------------------------------------------------------------------
# tracked corners (detector "klt")
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class KltTrack:
    """What frame t+1 needs of frame t in the ``klt`` mode (:attr:`FrameFeatures.tracking`).

    left, right : array of uint8, shape (H, W)   the grey images
    left_f, right_f : array of float32, shape (H, W) or None   for the row refinement of x_r
    size_ref, strength_ref : float   the eq. 18 normalisation of this frame (px, levels^2/px^2)
    """

    left: np.ndarray
    right: np.ndarray
    left_f: np.ndarray | None
    right_f: np.ndarray | None
    size_ref: float
    strength_ref: float


_GUIDED_LEVELS = 2   # LK levels of the stereo track started at the t-1 disparity (it moves little)


def _lk_criteria() -> tuple:
    return (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)


def _round_trip(img_a: np.ndarray, img_b: np.ndarray, pts: np.ndarray, guess: np.ndarray,
                config: MatcherConfig, levels: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pyramidal LK a -> b from ``guess`` and back b -> a (``levels``: default the config's); (N, 2) -> pts in b (N, 2), ok (N,).

    ok: both tracks converged and the backward track returns within ``klt_max_roundtrip_px``
    of the start (left-right / forward-backward consistency). One batched OpenCV call each way.
    (OpenCV's Python binding takes images only, not prebuilt pyramids: each call builds them.)
    """
    n = len(pts)
    if n == 0:
        return np.zeros((0, 2)), np.zeros(0, dtype=bool)
    w = int(config.klt_window_px)
    kw = dict(winSize=(w, w), maxLevel=int(config.klt_pyramid_levels if levels is None else levels), criteria=_lk_criteria(),
              flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    a = np.ascontiguousarray(pts, dtype=np.float32).reshape(-1, 1, 2)
    g = np.ascontiguousarray(guess, dtype=np.float32).reshape(-1, 1, 2)
    b, st, _ = cv2.calcOpticalFlowPyrLK(img_a, img_b, a, g.copy(), **kw)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(img_b, img_a, b, a.copy(), **kw)
    b = b.reshape(-1, 2).astype(np.float64)
    err = np.linalg.norm(back.reshape(-1, 2).astype(np.float64) - pts, axis=1)
    ok = (st.reshape(-1) == 1) & (st2.reshape(-1) == 1) & np.all(np.isfinite(b), axis=1) \
        & (err <= config.klt_max_roundtrip_px)
    return b, ok


def _klt_stereo(tr: KltTrack, pl: np.ndarray, guess_xr: np.ndarray, config: MatcherConfig,
                width: int, levels: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Stereo observations of left points (N, 2): LK left -> right along the rectified row.

    Returns obs (N, 4) (x_l, y_l, x_r, y_r) and ok (N,): round trip, |y_l - y_r| <= band,
    disparity within [min, max], optional row refinement of x_r (``config.subpixel``, as the
    descriptor modes: ZNCC + Gauss-Newton on the row y_l, minimum ZNCC).
    """
    n = len(pl)
    if n == 0:
        return np.zeros((0, 4)), np.zeros(0, dtype=bool)
    guess = np.column_stack([guess_xr, pl[:, 1]])
    pr, ok = _round_trip(tr.left, tr.right, pl, guess, config, levels)
    obs = np.concatenate([pl, pr], axis=1)
    if config.subpixel and ok.any():
        xr, z, sub_ok = refine_disparity(tr.left_f, tr.right_f, obs[ok],
                                         config.subpixel_patch_radius_px, 1,
                                         config.subpixel_iterations)
        idx = np.flatnonzero(ok)
        obs[idx, 2] = xr
        ok[idx] = np.abs(xr - pr[idx, 0]) < 1.0
        ok[idx] &= z >= config.subpixel_min_zncc
    d = obs[:, 0] - obs[:, 2]
    ok &= (np.abs(obs[:, 1] - obs[:, 3]) <= config.epipolar_band_px) \
        & (d >= config.min_disparity_px) & (d <= config.max_disparity_px) \
        & (obs[:, 2] >= 0) & (obs[:, 2] <= width - 1)
    return obs, ok


def _klt_cov(tr: KltTrack, obs: np.ndarray, config: MatcherConfig) -> np.ndarray:
    """Eq. 18 covariances (K, 2, 2, 2) of stereo observations, with the frame's normalisation."""
    r = config.grammian_radius_px
    k = len(obs)
    G = np.concatenate([grammian_at(tr.left, obs[:, 0:2], r), grammian_at(tr.right, obs[:, 2:4], r)])
    cov = grammian_covariance(G, np.full(2 * k, tr.size_ref), config.feature_sigma_px,
                              config.grammian_min_eig_ratio, tr.size_ref, tr.strength_ref)
    return np.stack([cov[:k], cov[k:]], axis=1)


def _extract_klt(L: np.ndarray, R: np.ndarray, config: MatcherConfig, t0: float) -> FrameFeatures:
    """Corners on the left image, LK stereo matches (see :func:`extract_frame`)."""
    det = DETECTORS["klt"]
    h, w = L.shape
    timings = {}
    if min(L.shape) < config.min_image_size_px or int(L.max()) == int(L.min()) \
            or int(R.max()) == int(R.min()):
        timings.update(detect=(time.perf_counter() - t0) * 1e3, stereo=0.0, subpixel=0.0,
                       covariance=0.0)
        timings["total"] = timings["detect"]
        return _empty_frame(det, 0, 0, timings)

    def corners():
        c = cv2.goodFeaturesToTrack(L, maxCorners=int(config.n_features),
                                    qualityLevel=float(config.klt_quality_level),
                                    minDistance=float(config.klt_min_distance_px),
                                    blockSize=int(config.klt_block_size_px))
        if c is None or len(c) == 0:
            return np.zeros((0, 2))
        r = int(config.klt_subpixel_radius_px)
        if r > 0:
            crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 10, 0.01)
            c0 = c.copy()
            c = cv2.cornerSubPix(L, c, (r, r), (-1, -1), crit)
            moved = np.linalg.norm((c - c0).reshape(-1, 2), axis=1) <= r
            c = np.where(moved[:, None], c.reshape(-1, 2), c0.reshape(-1, 2))
        return c.reshape(-1, 2).astype(np.float64)

    pl = corners()
    sub = config.subpixel
    tr = KltTrack(L, R, L.astype(np.float32) if sub else None,
                  R.astype(np.float32) if sub else None, float(config.klt_block_size_px), 1.0)
    t1 = time.perf_counter()
    timings["detect"] = (t1 - t0) * 1e3
    n_left = len(pl)
    obs, ok = _klt_stereo(tr, pl, pl[:, 0] - config.min_disparity_px, config, w)
    obs = obs[ok]
    t2 = time.perf_counter()
    timings["stereo"] = (t2 - t1) * 1e3
    timings["subpixel"] = 0.0           # part of "stereo" (LK is sub-pixel)
    if len(obs) == 0:
        timings["covariance"] = 0.0
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return FrameFeatures(np.zeros((0, 4)), np.zeros((0, 2, 2, 2)), np.zeros((0, 0), np.float32),
                             n_left, 0, timings, tr)
    r = config.grammian_radius_px
    G = np.concatenate([grammian_at(L, obs[:, 0:2], r), grammian_at(R, obs[:, 2:4], r)])
    strength = float(np.median(0.5 * (G[:, 0, 0] + G[:, 1, 1])))
    tr = KltTrack(tr.left, tr.right, tr.left_f, tr.right_f, tr.size_ref, max(strength, 1e-9))
    cov = _klt_cov(tr, obs, config)
    t3 = time.perf_counter()
    timings["covariance"] = (t3 - t2) * 1e3
    timings["total"] = (t3 - t0) * 1e3
    return FrameFeatures(obs, cov, np.zeros((len(obs), 0), np.float32), n_left, len(obs),
                         timings, tr)


def _match_klt(prev: FrameFeatures, curr: FrameFeatures, config: MatcherConfig,
               empty: Matches) -> Matches:
    """Quads by tracking: prev-left points -> curr-left (LK, forward-backward), then curr-right
    by LK along the row from the tracked point (started at the previous disparity)."""
    a, b = prev.tracking, curr.tracking
    if a is None or b is None or len(prev) == 0 or len(curr) == 0:
        return empty
    if a.left.shape != b.left.shape:
        raise ValueError(f"prev and curr images differ in size: {a.left.shape} vs {b.left.shape}")
    h, w = b.left.shape
    p0 = np.asarray(prev.obs[:, :2], dtype=np.float64)
    p1, ok = _round_trip(a.left, b.left, p0, p0, config)
    ok &= (p1[:, 0] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= h - 1)
    if config.max_temporal_motion_px is not None:
        ok &= np.linalg.norm(p1 - p0, axis=1) <= config.max_temporal_motion_px
    idx = np.flatnonzero(ok)
    disp0 = prev.obs[idx, 0] - prev.obs[idx, 2]
    obs, sok = _klt_stereo(b, p1[idx], p1[idx, 0] - disp0, config, w,
                           min(int(config.klt_pyramid_levels), _GUIDED_LEVELS))
    idx, obs = idx[sok], obs[sok]
    if len(idx) == 0:
        return empty
    # two tracks converging on one location: keep neither (ambiguous)
    _, inv, cnt = np.unique(np.round(obs[:, :2] * 2.0), axis=0, return_inverse=True,
                            return_counts=True)
    uniq = cnt[inv.reshape(-1)] == 1
    idx, obs = idx[uniq], obs[uniq]
    if len(idx) == 0:
        return empty
    return Matches(prev.obs[idx], obs, prev.cov[idx], _klt_cov(b, obs, config))


def extract_frame(left: np.ndarray, right: np.ndarray, calib: StereoCalib,
                  config: MatcherConfig = MatcherConfig()) -> FrameFeatures:
    """Detect, stereo-match and refine the features of one rectified stereo frame (section 1).

    Parameters
    ----------
    left, right : array, shape (H, W) uint8 (or (H, W, 3) BGR; uint16 and float are converted)
        Rectified left and right images; H, W must equal ``calib.height``, ``calib.width``.
    calib : StereoCalib
    config : MatcherConfig

    Returns
    -------
    FrameFeatures
        K stereo matches with |y_l - y_r| <= band, min <= x_l - x_r <= max disparity, mutual best
        and ratio-tested, sub-pixel x_r, eq. 18 covariances. A blank or tiny image gives K = 0.

    Raises
    ------
    UserError   when the image size differs from the calibration or left and right differ.
    """
    t0 = time.perf_counter()
    L = _grey(left, "left")
    R = _grey(right, "right")
    if L.shape != R.shape:
        raise UserError(f"left and right images differ in size: {L.shape} vs {R.shape}")
    if L.shape != (calib.height, calib.width):
        raise UserError(f"image size {L.shape[1]}x{L.shape[0]} differs from the calibration "
                        f"{calib.width}x{calib.height}; use the calibration of this sequence")
    if config.detector == "klt":
        return _extract_klt(L, R, config, t0)
    det = DETECTORS[config.detector]
    if config.parallel_detect:
        with ThreadPoolExecutor(max_workers=2) as ex:
            fl = ex.submit(_detect, det, config, L)
            fr = ex.submit(_detect, det, config, R)
            (pl, sl, dl), (pr, sr, dr) = fl.result(), fr.result()
    else:
        pl, sl, dl = _detect(det, config, L)
        pr, sr, dr = _detect(det, config, R)
    t1 = time.perf_counter()
    timings = {"detect": (t1 - t0) * 1e3}

    # stereo matching in the band; raw keypoint disparities get the sub-pixel search as margin
    margin = float(config.subpixel_search_px) if config.subpixel else 0.0
    mask, mask_t = _stereo_mask(pl, pr, config.epipolar_band_px,
                        max(config.min_disparity_px - margin, 1e-3),
                        config.max_disparity_px + margin)
    il, ir, _ = _mutual_matches(dl, dr, mask, _location_groups(pl), _location_groups(pr),
                                det, config, mask_t=mask_t)
    obs = np.concatenate([pl[il], pr[ir]], axis=1) if len(il) else np.zeros((0, 4))
    t2 = time.perf_counter()
    timings["stereo"] = (t2 - t1) * 1e3

    keep = np.ones(len(obs), dtype=bool)
    if config.subpixel and len(obs):
        Lf = L.astype(np.float32)
        Rf = R.astype(np.float32)
        xr, z, ok = refine_disparity(Lf, Rf, obs, config.subpixel_patch_radius_px,
                                     config.subpixel_search_px, config.subpixel_iterations)
        obs = obs.copy()
        obs[:, 2] = xr
        keep = ok & (z >= config.subpixel_min_zncc)
    disp = obs[:, 0] - obs[:, 2]
    keep &= (disp >= config.min_disparity_px) & (disp <= config.max_disparity_px)
    obs, il, ir = obs[keep], il[keep], ir[keep]
    t3 = time.perf_counter()
    timings["subpixel"] = (t3 - t2) * 1e3
    if len(obs) == 0:
        timings["covariance"] = 0.0
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return _empty_frame(det, len(pl), len(pr), timings)

    # eq. 18 covariances, one normalisation per frame (left and right pooled)
    r = config.grammian_radius_px
    G = np.concatenate([grammian_at(L, obs[:, 0:2], r), grammian_at(R, obs[:, 2:4], r)])
    sizes = np.concatenate([sl[il], sr[ir]])
    cov = grammian_covariance(G, sizes, config.feature_sigma_px, config.grammian_min_eig_ratio)
    k = len(obs)
    cov = np.stack([cov[:k], cov[k:]], axis=1)
    t4 = time.perf_counter()
    timings["covariance"] = (t4 - t3) * 1e3
    timings["total"] = (t4 - t0) * 1e3
    return FrameFeatures(obs, cov, dl[il], len(pl), len(pr), timings)


def match_frames(prev: FrameFeatures, curr: FrameFeatures,
                 config: MatcherConfig = MatcherConfig()) -> Matches:
    """Quad matches between two frames: temporal mutual-best matching of the left descriptors.

    A quad is kept when the left features of t-1 and t are each other's best neighbour, both
    directions pass the descriptor threshold and the ratio test (back-and-forth consistency), and
    the left-image displacement is at most ``max_temporal_motion_px``. Each location group of
    either frame ends up in at most one quad: a group matched to two different groups is dropped,
    and repeats of the same group pair keep the smallest descriptor distance. The procedure is
    symmetric: ``match_frames(curr, prev)`` yields the same quads with prev and curr swapped.

    Parameters
    ----------
    prev, curr : FrameFeatures   frames t-1 and t, from :func:`extract_frame` with ``config``
    config : MatcherConfig

    Returns
    -------
    Matches
        prev, curr (N, 4) px and cov_prev, cov_curr (N, 2, 2, 2) px^2 (eq. 18).
    """
    det = DETECTORS[config.detector]
    for name, f in (("prev", prev), ("curr", curr)):
        if f.desc.dtype != det.desc_dtype or f.desc.shape[1] != det.desc_dim:
            raise ValueError(f"{name}.desc is {f.desc.dtype} (K, {f.desc.shape[1]}), expected "
                             f"{np.dtype(det.desc_dtype)} (K, {det.desc_dim}) for detector "
                             f"{config.detector!r}")
    empty = Matches(np.zeros((0, 4)), np.zeros((0, 4)), np.zeros((0, 2, 2, 2)),
                    np.zeros((0, 2, 2, 2)))
    if config.detector == "klt":
        return _match_klt(prev, curr, config, empty)
    if len(prev) == 0 or len(curr) == 0:
        return empty
    pp, pc = prev.obs[:, :2], curr.obs[:, :2]
    mask = None
    if config.max_temporal_motion_px is not None:
        pp32, pc32 = pp.astype(np.float32), pc.astype(np.float32)
        dx = np.subtract.outer(pp32[:, 0], pc32[:, 0])
        dy = np.subtract.outer(pp32[:, 1], pc32[:, 1])
        dx *= dx
        dy *= dy
        dx += dy
        mask = (dx <= np.float32(config.max_temporal_motion_px ** 2)).view(np.uint8)
    gp, gc = _location_groups(pp), _location_groups(pc)
    ip, ic, dist = _mutual_matches(prev.desc, curr.desc, mask, gp, gc, det, config)
    if len(ip) == 0:
        return empty
    # one quad per group pair: smallest distance, ties broken by a swap-symmetric key
    tie = (prev.obs[ip] + curr.obs[ic]).sum(axis=1)
    order = np.lexsort((tie, dist))
    ip, ic = ip[order], ic[order]
    _, first = np.unique(np.stack([gp[ip], gc[ic]], 1), axis=0, return_index=True)
    first = np.sort(first)
    ip, ic = ip[first], ic[first]
    # a group matched to more than one other group is ambiguous: drop all its quads
    _, inv_p, cnt_p = np.unique(gp[ip], return_inverse=True, return_counts=True)
    _, inv_c, cnt_c = np.unique(gc[ic], return_inverse=True, return_counts=True)
    keep = (cnt_p[inv_p.reshape(-1)] == 1) & (cnt_c[inv_c.reshape(-1)] == 1)
    ip, ic = ip[keep], ic[keep]
    return Matches(prev.obs[ip], curr.obs[ic], prev.cov[ip], curr.cov[ic])

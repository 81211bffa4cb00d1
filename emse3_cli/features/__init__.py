"""Feature matching: rectified stereo images -> stereo matches -> quad matches (METHOD.md section 1).

Pipeline stage 1. Each stereo frame is processed once by :func:`extract_frame` (detect, stereo-match,
refine the disparity to sub-pixel, attach eq. 18 covariances); the resulting :class:`FrameFeatures`
is matched against the previous frame's by :func:`match_frames`, which returns LIBVISO2-style quad
matches (:class:`~emse3_cli.types.Matches`).

Conventions (METHOD.md section 0): absolute pixel coordinates of the rectified images, x right,
y down; an observation row is (x_l, y_l, x_r, y_r); disparity d = x_l - x_r > 0.

One module per feature kind behind this one interface (:data:`KINDS`: detector name -> its
``extract`` and ``match``):

* :mod:`.descriptors`  SIFT and ORB: detect on both images, match by descriptors;
* :mod:`.klt`          tracked corners (the fast mode): corners on the left image, Lucas-Kanade;
* :mod:`.subpixel`     the ZNCC sub-pixel disparity every kind uses;
* :mod:`.covariance`   eq. 18 (gradient Grammian -> image covariance) every kind uses;
* :mod:`.common`       :class:`MatcherConfig`, the descriptor table, grey conversion;
* :mod:`.types`        :class:`FrameFeatures`, :class:`KltTrack`, :class:`Prediction` (numpy only).

These are the only core modules that import cv2.
"""
from __future__ import annotations

import time
from typing import Callable, NamedTuple

import numpy as np

from ..errors import UserError
from ..types import Matches, StereoCalib
from .common import DETECTORS, MatcherConfig, _grey
from .covariance import grammian_at, grammian_covariance, sample_grammian, structure_tensor
from .descriptors import extract_descriptors, match_descriptors
from .klt import continue_tracks, extract_klt, match_klt
from .subpixel import refine_disparity
from .types import FrameFeatures, KltTrack, Prediction

__all__ = ["MatcherConfig", "FrameFeatures", "extract_frame", "match_frames", "carry_forward",
           "structure_tensor", "sample_grammian", "grammian_at", "grammian_covariance", "refine_disparity",
           "DETECTORS", "KINDS", "FeatureKind", "KltTrack", "Prediction"]


class FeatureKind(NamedTuple):
    """One feature kind: how a frame is extracted and how two frames are matched."""

    extract: Callable[[np.ndarray, np.ndarray, MatcherConfig, float], FrameFeatures]
    # (grey left (H, W) uint8, grey right, config, perf_counter at the start) -> FrameFeatures
    match: Callable[[FrameFeatures, FrameFeatures, MatcherConfig, Matches, "Prediction | None"],
                    Matches]
    # (prev, curr, config, the empty Matches to return when nothing matches, an optional motion
    # prediction) -> Matches


#: detector name (``MatcherConfig.detector``) -> its feature kind; the keys equal DETECTORS'.
KINDS: dict[str, FeatureKind] = {
    "sift": FeatureKind(extract_descriptors, match_descriptors),
    "orb": FeatureKind(extract_descriptors, match_descriptors),
    "klt": FeatureKind(extract_klt, match_klt),
}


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
    return KINDS[config.detector].extract(L, R, config, t0)


def match_frames(prev: FrameFeatures, curr: FrameFeatures,
                 config: MatcherConfig = MatcherConfig(),
                 prediction: Prediction | None = None) -> Matches:
    """Quad matches between two frames: by descriptors (SIFT, ORB) or by tracking (KLT).

    Descriptor kinds (:mod:`.descriptors`): a quad is kept when the left features of t-1 and t
    are each other's best neighbour, both directions pass the descriptor threshold and the ratio test (back-and-forth consistency), and
    the left-image displacement is at most ``max_temporal_motion_px``. Each location group of
    either frame ends up in at most one quad: a group matched to two different groups is dropped,
    and repeats of the same group pair keep the smallest descriptor distance. The procedure is
    symmetric: ``match_frames(curr, prev)`` yields the same quads with prev and curr swapped.
    KLT (:mod:`.klt`): the stereo points of t-1 tracked into t (forward-backward), each with its
    stereo observation at t; the track starts where ``prediction`` (e.g. the constant-velocity
    motion) puts each point, or at its t-1 position without one.

    Parameters
    ----------
    prev, curr : FrameFeatures   frames t-1 and t, from :func:`extract_frame` with ``config``
    config : MatcherConfig
    prediction : Prediction, optional   the predicted motion T_prev_curr and the calibration
        (used by KLT to start its tracks; the descriptor kinds ignore it)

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
    return KINDS[config.detector].match(prev, curr, config, empty, prediction)


def carry_forward(curr: FrameFeatures, matches: Matches,
                  config: MatcherConfig = MatcherConfig()) -> FrameFeatures:
    """What frame t hands on as ``prev`` to the match t -> t+1, given its quads with t-1
    (``matches``, from :func:`match_frames`): ``curr`` itself, or with ``klt_continue_tracks``
    the tracked points plus fresh corners (:func:`.klt.continue_tracks`)."""
    if config.detector == "klt" and config.klt_continue_tracks:
        return continue_tracks(curr, matches, config)
    return curr

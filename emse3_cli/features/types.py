"""The data types every feature kind returns or takes (METHOD.md section 1): numpy only.

:class:`FrameFeatures` is what :func:`emse3_cli.features.extract_frame` returns and
:func:`emse3_cli.features.match_frames` consumes, for every kind; :class:`KltTrack` what the
``klt`` kind carries from frame t to t+1; :class:`Prediction` the motion prediction a kind may
start its temporal tracks from. :mod:`.common` and every kind import them from here.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ..types import StereoCalib

__all__ = ["FrameFeatures", "KltTrack", "Prediction"]


@dataclass(frozen=True, eq=False)
class KltTrack:
    """What frame t+1 needs of frame t in the ``klt`` mode (:attr:`FrameFeatures.tracking`).

    left, right : array of uint8, shape (H, W)   the grey images
    left_f, right_f : array of float32, shape (H, W) or None   for the row refinement of x_r
    right_lk : array of uint8, shape (H, W) or None   the right image with the left's gain and
        offset (:func:`.klt.match_gain`), which the left -> right LK tracks into; None = ``right``
    size_ref, strength_ref : float   the eq. 18 normalisation of this frame (px, levels^2/px^2)
    """

    left: np.ndarray
    right: np.ndarray
    left_f: np.ndarray | None
    right_f: np.ndarray | None
    size_ref: float
    strength_ref: float
    right_lk: np.ndarray | None = None   # uint8 (H, W): the right image LK tracks into
                                         # (:func:`match_gain`), None = ``right``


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


class Prediction(NamedTuple):
    """A motion prediction for :func:`emse3_cli.features.match_frames` (e.g. the constant-velocity
    prior: the previous frame's motion).

    T_prev_curr : array, shape (4, 4)   predicted pose of the camera at t in the camera frame at
                                        t-1 (rectified left camera), metres
    calib : StereoCalib                 to triangulate the t-1 points and project them into t
    """

    T_prev_curr: np.ndarray
    calib: StereoCalib

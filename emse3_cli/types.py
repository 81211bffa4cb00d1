"""Frozen data types that flow between the pipeline stages.

Frames and units (METHOD.md section 0): camera frame x right, y down, z forward, the left camera
is the reference and the right one sits at +baseline along x; metres, radians, pixels.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .geometry import SE3

__all__ = ["StereoCalib", "Matches", "ImageNoise", "Landmarks", "Hypotheses", "MotionEstimate"]


def frozen_array(a, dtype=float) -> np.ndarray:
    """A read-only copy of ``a`` (the arrays inside the frozen types are never shared or written)."""
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class StereoCalib:
    """A rectified stereo pair.

    Attributes
    ----------
    f : float        focal length in pixels (fx = fy after rectification)
    cx, cy : float   principal point in pixels
    baseline : float distance between the optical centres in metres (> 0)
    width, height : int  image size in pixels
    """

    f: float
    cx: float
    cy: float
    baseline: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if not all(np.isfinite(v) for v in (self.f, self.cx, self.cy, self.baseline)):
            raise ValueError(f"invalid stereo calibration: f={self.f}, cx={self.cx}, cy={self.cy}, "
                             f"baseline={self.baseline} (all must be finite numbers)")
        if not (self.f > 0 and self.baseline > 0 and self.width > 0 and self.height > 0):
            raise ValueError(f"invalid stereo calibration: f={self.f}, baseline={self.baseline}, "
                             f"size={self.width}x{self.height} (all must be > 0)")


@dataclass(frozen=True)
class Matches:
    """Quad matches: a stereo match at t-1 and at t, linked by a temporal match (LIBVISO2 style).

    Attributes
    ----------
    prev, curr : array, shape (N, 4)
        (x_l, y_l, x_r, y_r) in pixels, absolute image coordinates, at t-1 and at t.
    cov_prev, cov_curr : array, shape (N, 2, 2, 2)
        2x2 image covariances in px^2, [:, 0] left and [:, 1] right feature (eq. 18).
    """

    prev: np.ndarray
    curr: np.ndarray
    cov_prev: np.ndarray
    cov_curr: np.ndarray

    def __post_init__(self) -> None:
        for name in ("prev", "curr", "cov_prev", "cov_curr"):
            object.__setattr__(self, name, frozen_array(getattr(self, name)))
        n = self.prev.shape[0]
        if self.prev.shape != (n, 4) or self.curr.shape != (n, 4):
            raise ValueError(f"Matches prev/curr must be (N,4), got {self.prev.shape}, {self.curr.shape}")
        if self.cov_prev.shape != (n, 2, 2, 2) or self.cov_curr.shape != (n, 2, 2, 2):
            raise ValueError("Matches covariances must be (N,2,2,2)")

    def __len__(self) -> int:
        return self.prev.shape[0]

    def subset(self, idx) -> "Matches":
        """The quads ``idx`` (a boolean mask (N,) or an index array)."""
        return Matches(self.prev[idx], self.curr[idx], self.cov_prev[idx], self.cov_curr[idx])


@dataclass(frozen=True)
class ImageNoise:
    """The image-space noise behind a :class:`Landmarks` set, kept so that the 3-D covariances
    can be re-evaluated at better point estimates than the raw triangulations.

    cov_prev, cov_curr : array, shape (N, 2, 2, 2)   2x2 px^2 covariances, [:, 0] left, [:, 1] right
    calib : StereoCalib
    obs_prev, obs_curr : array, shape (N, 4), optional   the stereo observations themselves,
        (x_l, y_l, x_r, y_r) absolute px (any disparity offset applied), for the image-space
        refit (``select.bundle``)
    """

    cov_prev: np.ndarray
    cov_curr: np.ndarray
    calib: StereoCalib
    obs_prev: np.ndarray | None = None
    obs_curr: np.ndarray | None = None

    def subset(self, idx) -> "ImageNoise":
        obs = [None if o is None else o[idx] for o in (self.obs_prev, self.obs_curr)]
        return ImageNoise(self.cov_prev[idx], self.cov_curr[idx], self.calib, *obs)


@dataclass(frozen=True)
class Landmarks:
    """Triangulated landmark pairs for one frame-to-frame motion ``T_prev_curr``.

    The model is ``prev = R curr + t`` for inliers (METHOD.md section 4: y = prev, x = curr).

    Attributes
    ----------
    prev, curr : array, shape (N, 3)   points in metres, left camera frame at t-1 and at t
    cov_prev, cov_curr : array, shape (N, 3, 3)   their covariances in m^2 (eq. 16, 17)
    noise : ImageNoise, optional   the image covariances they were propagated from
    """

    prev: np.ndarray
    curr: np.ndarray
    cov_prev: np.ndarray
    cov_curr: np.ndarray
    noise: "ImageNoise | None" = None

    def __post_init__(self) -> None:
        for name in ("prev", "curr", "cov_prev", "cov_curr"):
            object.__setattr__(self, name, frozen_array(getattr(self, name)))
        n = self.prev.shape[0]
        if self.prev.shape != (n, 3) or self.curr.shape != (n, 3):
            raise ValueError(f"Landmarks points must be (N,3), got {self.prev.shape}, {self.curr.shape}")
        if self.cov_prev.shape != (n, 3, 3) or self.cov_curr.shape != (n, 3, 3):
            raise ValueError(f"Landmarks covariances must be (N,3,3), got {self.cov_prev.shape}, "
                             f"{self.cov_curr.shape}")

    def __len__(self) -> int:
        return self.prev.shape[0]

    def subset(self, idx) -> "Landmarks":
        noise = None if self.noise is None else self.noise.subset(idx)
        return Landmarks(self.prev[idx], self.curr[idx], self.cov_prev[idx], self.cov_curr[idx],
                         noise)


@dataclass(frozen=True)
class Hypotheses:
    """Minimal-set motion hypotheses ``T_prev_curr``.

    Attributes
    ----------
    motions : SE3, shape (M,)
    samples : array of int, shape (M, k)   landmark indices of each minimal set
    covs : array, shape (M, 6, 6)   first-order HEIV covariance, convention ``"rotvec_left"``
    cost : array, shape (M,)   the ML cost J at each estimate (METHOD.md section 4)
    """

    motions: SE3
    samples: np.ndarray
    covs: np.ndarray
    cost: np.ndarray

    def __len__(self) -> int:
        return self.samples.shape[0]


@dataclass(frozen=True)
class MotionEstimate:
    """The result of a selector.

    Attributes
    ----------
    motion : SE3, shape ()      the estimate of T_prev_curr
    cov : array, shape (6, 6)   its covariance in ``cov_convention`` (see geometry.covariance)
    cov_convention : str
    weights : array, shape (M,)  per-hypothesis weight (EM inlier probability, RANSAC 0/1 winner)
    inliers : array of bool, shape (N,)  landmarks consistent with the estimate
    iterations : int
    converged : bool
    method : str
    diagnostics : dict  selector-specific numbers (p_I, p_O, scores, ...), JSON-serialisable
    """

    motion: SE3
    cov: np.ndarray
    cov_convention: str
    weights: np.ndarray
    inliers: np.ndarray
    iterations: int
    converged: bool
    method: str
    diagnostics: dict[str, Any] = field(default_factory=dict)

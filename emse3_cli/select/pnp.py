"""The ``pnp`` selectors: OpenCV ``solvePnPRansac``, the peer estimator most pipelines use.

The peer most users would reach for: 3D points triangulated at t-1 and their left image points at
t, a robust PnP (``cv2.USAC_MAGSAC`` or OpenCV's default RANSAC), then a Levenberg-Marquardt
refine on the inliers. OpenCV returns ``T_curr_prev`` (object = camera at t-1, into the camera at
t); we return its inverse, ``T_prev_curr`` (METHOD.md section 0).

Its covariance is first order from the reprojection Jacobian on the inliers with the configured
pixel noise σ: ``Σ = σ² (Σ_i J_i^T J_i)^-1`` in the ``rotvec_left`` convention of ``T_prev_curr``.
It treats the 3D points as exact, so at stereo ranges it is overconfident (their depth error is
large); that is the covariance such a pipeline would report.

OpenCV is imported on first use (the rest of :mod:`emse3_cli.select` is numpy only). The
registry entries (:mod:`.registry`) call :func:`pnp_estimate` with a :class:`PnpSettings`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..checks import at_least, in_open_unit, positive, require
from ..geometry import SE3
from ..geometry import quaternion as Q
from ..types import MotionEstimate, StereoCalib

__all__ = ["PNP_METHODS", "PnpSettings", "pnp_estimate", "pnp_covariance"]

#: the robust methods, each a solvePnPRansac ``flags`` constant (:func:`_flags`)
PNP_METHODS = ("magsac", "default")


def _flags(method: str) -> int:
    """solvePnPRansac ``flags`` of ``method`` (named constants: their values moved in OpenCV 5)."""
    import cv2
    return {"magsac": cv2.USAC_MAGSAC, "default": cv2.SOLVEPNP_ITERATIVE}[method]


@dataclass(frozen=True)
class PnpSettings:
    """The parameters of one :func:`pnp_estimate` call, as a pnp selector gets them (the run's
    ``pnp:`` block and synth's ``pnp:`` block with its ``pixel_sigma_px`` both map onto it).

    method : {"magsac", "default"}   used by the ``pnp`` entry; ``pnp-magsac`` / ``pnp-default``
        fix their own
    threshold_px : float   reprojection threshold at t, px
    iterations : int   robust-estimator iterations at most
    confidence : float   RANSAC confidence
    sigma_px : float   image noise σ for the first-order covariance, px
    refine_lm : bool   Levenberg-Marquardt refine on the inliers
    """

    method: str = "magsac"
    threshold_px: float = 2.0
    iterations: int = 2000
    confidence: float = 0.999
    sigma_px: float = 0.5
    refine_lm: bool = True

    def __post_init__(self) -> None:
        require(self.method in PNP_METHODS, "method", self.method, "'magsac' or 'default'")
        positive(self, "threshold_px", "sigma_px")
        at_least(self, 1, "iterations")
        in_open_unit(self, "confidence")

_MIN_POINTS = 6


def pnp_covariance(motion: SE3, points_prev: np.ndarray, calib: StereoCalib,
                   sigma_px: float) -> np.ndarray:
    """First-order covariance (6, 6) of ``T_prev_curr`` from the reprojection at t.

    With ``T_prev_curr = (R, t)`` perturbed on the left (``R <- Exp(δφ) R``, ``t <- t + δt``),
    a point X_p at t-1 lands at ``X_c = R^T (X_p - t)`` in the camera at t and

        dX_c / dδt = -R^T,      dX_c / dδφ = R^T [X_p - t]_x,

    chained with the pinhole Jacobian ``(f / Z) [[1, 0, -X/Z], [0, 1, -Y/Z]]``. Returns
    ``σ² (Σ_i J_i^T J_i)^-1``, order (δt, δφ): convention ``"rotvec_left"``.

    Parameters
    ----------
    motion : SE3, shape ()   T_prev_curr
    points_prev : array, shape (N, 3)   m, left camera at t-1 (the inliers)
    sigma_px : float   image noise σ, px
    """
    R = motion.rotation
    d = np.asarray(points_prev, float) - motion.trans          # X_p - t, (N, 3)
    Xc = d @ R                                                  # R^T (X_p - t), row form
    z = Xc[:, 2]
    Jp = np.zeros((len(z), 2, 3))
    Jp[:, 0, 0] = Jp[:, 1, 1] = calib.f / z
    Jp[:, 0, 2] = -calib.f * Xc[:, 0] / z ** 2
    Jp[:, 1, 2] = -calib.f * Xc[:, 1] / z ** 2
    dX = np.concatenate([np.broadcast_to(-R.T, (len(z), 3, 3)), R.T @ Q.skew(d)], -1)  # (N,3,6)
    J = Jp @ dX                                                 # (N, 2, 6)
    info = np.einsum("nki,nkj->ij", J, J)
    return sigma_px ** 2 * np.linalg.inv(info)


def _failed(method: str, reason: str, n: int) -> MotionEstimate:
    return MotionEstimate(SE3.identity(), np.full((6, 6), np.nan), "rotvec_left", np.zeros(0),
                          np.zeros(n, bool), 0, False, f"pnp-{method}",
                          {"failed": True, "reason": reason})


def pnp_estimate(points_prev: np.ndarray, image_left_curr: np.ndarray, calib: StereoCalib,
                 method: str = "magsac", seed: int = 0, *, sigma_px: float = 0.5,
                 threshold_px: float = 2.0, iterations: int = 2000, confidence: float = 0.999,
                 refine_lm: bool = True) -> MotionEstimate:
    """Robust PnP ego-motion with OpenCV: ``T_prev_curr`` from 3D points at t-1 and pixels at t.

    Parameters
    ----------
    points_prev : array, shape (N, 3)
        Landmarks in metres in the left camera frame at t-1.
    image_left_curr : array, shape (N, 2)
        Their left image points at t, absolute pixels (x, y).
    calib : StereoCalib
        Pinhole ``K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]``, no distortion.
    method : {"magsac", "default"}
        ``flags=cv2.USAC_MAGSAC``, or OpenCV's default (RANSAC with EPnP minimal sets, then
        ``SOLVEPNP_ITERATIVE`` on the inliers).
    seed : int
        Seeds ``cv2.setRNGSeed`` before the call (the classic RANSAC draws from OpenCV's RNG).
    sigma_px : float
        Image noise σ in px, for the covariance.
    threshold_px, iterations, confidence
        The robust estimator's reprojection threshold (px), maximum iterations and confidence.
    refine_lm : bool
        ``cv2.solvePnPRefineLM`` on the inliers, then the inliers re-taken at ``threshold_px``.

    Returns
    -------
    MotionEstimate
        ``motion`` = T_prev_curr, ``cov`` (6, 6) ``"rotvec_left"`` (:func:`pnp_covariance` on the
        inliers), ``inliers`` (N,) bool, ``method`` ``"pnp-<method>"``. On failure (too few points,
        OpenCV error, no solution) the identity with a NaN covariance, ``converged = False`` and
        ``diagnostics = {"failed": True, "reason": ...}``; it never raises for data problems.
    """
    if method not in PNP_METHODS:
        raise ValueError(f"pnp method {method!r} unknown; known: {', '.join(PNP_METHODS)}")
    obj = np.ascontiguousarray(points_prev, dtype=np.float64).reshape(-1, 3)
    img = np.ascontiguousarray(image_left_curr, dtype=np.float64).reshape(-1, 2)
    n = obj.shape[0]
    if img.shape[0] != n:
        raise ValueError(f"points_prev has {n} rows, image_left_curr {img.shape[0]}")
    finite = np.isfinite(obj).all(1) & np.isfinite(img).all(1) & (obj[:, 2] > 0)
    if finite.sum() < _MIN_POINTS:
        return _failed(method, f"{int(finite.sum())} usable points, need {_MIN_POINTS}", n)
    import cv2
    K = np.array([[calib.f, 0.0, calib.cx], [0.0, calib.f, calib.cy], [0.0, 0.0, 1.0]])
    idx = np.flatnonzero(finite)
    cv2.setRNGSeed(int(seed))
    try:
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            obj[idx], img[idx], K, None, iterationsCount=int(iterations),
            reprojectionError=float(threshold_px), confidence=float(confidence),
            flags=_flags(method))
    except cv2.error as e:
        return _failed(method, f"OpenCV: {str(e).strip().splitlines()[-1]}", n)
    if not ok or inl is None or len(inl) < _MIN_POINTS:
        return _failed(method, "solvePnPRansac found no pose with enough inliers", n)
    inl_idx = idx[np.asarray(inl).ravel()]
    iters = 0
    if refine_lm:
        try:
            rvec, tvec = cv2.solvePnPRefineLM(obj[inl_idx], img[inl_idx], K, None, rvec, tvec)
            iters = 1
        except cv2.error as e:
            return _failed(method, f"OpenCV refine: {str(e).strip().splitlines()[-1]}", n)
    T_curr_prev = SE3.from_rotvec(np.asarray(rvec, float).ravel(), np.asarray(tvec, float).ravel())
    if not (np.isfinite(T_curr_prev.quat_wxyz).all() and np.isfinite(T_curr_prev.trans).all()):
        return _failed(method, "non-finite pose", n)
    # inliers at the final pose (reprojection at t below the threshold, in front of the camera)
    Xc = T_curr_prev @ obj
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = calib.f * Xc[:, :2] / Xc[:, 2:3] + np.array([calib.cx, calib.cy])
        err = np.linalg.norm(uv - img, axis=1)
    inliers = finite & (Xc[:, 2] > 0) & (err < threshold_px)
    if inliers.sum() < _MIN_POINTS:
        return _failed(method, "fewer than 6 inliers after refinement", n)
    motion = T_curr_prev.inverse()
    try:
        cov = pnp_covariance(motion, obj[inliers], calib, sigma_px)
    except np.linalg.LinAlgError:
        cov = np.full((6, 6), np.nan)
    return MotionEstimate(motion, cov, "rotvec_left", np.zeros(0), inliers, iters, True,
                          f"pnp-{method}",
                          {"n_inliers": int(inliers.sum()), "n_ransac_inliers": int(len(inl)),
                           "rms_px": float(np.sqrt(np.mean(err[inliers] ** 2)))})

"""Stereo calibrations: the emse3 calibration YAML, rectification, projection matrices (the
datasets' own files, KITTI ``calib*.txt`` and EuRoC ``sensor.yaml``, are read by
:mod:`emse3_cli.io.dataset_calibration`).

Everything downstream works on a *rectified* pair described by a :class:`StereoCalib` (f, cx, cy
in pixels, baseline in metres, image size). Unrectified input (EuRoC, or an emse3 YAML in the
unrectified form) is rectified once here with ``cv2.stereoRectify`` (``alpha=0``, so the rectified
image has no black border, and ``CALIB_ZERO_DISPARITY``, so both cameras share cx) and
``cv2.initUndistortRectifyMap``; the resulting :class:`Rectifier` remaps each raw image pair.

Frames (METHOD.md section 0): camera x right, y down, z forward; ``T_a_b`` maps points in frame b
into frame a. The rectified left camera frame is ``R1`` times the raw left camera frame:
``p_rect = R1 @ p_raw`` (``R1`` from ``cv2.stereoRectify``).

The emse3 calibration YAML (see ``configs/calib_*.yaml`` for commented examples) comes in two
forms; unknown keys are errors.

Rectified form::

    f: 707.0912          # px (or fx and fy, equal within 1e-6 relative)
    cx: 601.8873         # px
    cy: 183.1104         # px
    baseline: 0.53716    # m, left to right optical centre, > 0
    width: 1226          # px
    height: 370          # px
    rate_hz: 10          # optional, Hz: timestamps = index / rate_hz when a dataset has none

Unrectified form (rectified here, rectified size = raw size)::

    width: 752
    height: 480
    left:  {intrinsics: [fx, fy, cx, cy], distortion: [k1, k2, p1, p2]}   # px; radial-tangential
    right: {intrinsics: [fx, fy, cx, cy], distortion: [k1, k2, p1, p2]}
    T_left_right: [[...], [...], [...], [0, 0, 0, 1]]   # 4x4 (or 16 numbers, row-major), metres:
                                                         # p_left = T_left_right @ p_right
    rate_hz: 20          # optional
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..config import from_dict, read_yaml_mapping
from ..errors import UserError
from ..errors import shown as _shown
from ..types import StereoCalib, frozen_array

__all__ = [
    "Rectifier", "CalibrationFile", "load_calibration", "read_calibration", "stereo_rectify",
    "check_calibration", "calibration_warnings", "BASELINE_PLAUSIBLE_M", "calib_from_projections",
]


#: (low, high) m: a baseline outside is accepted with a warning (a unit mistake, mm or cm for m?)
BASELINE_PLAUSIBLE_M = (0.01, 5.0)


def check_calibration(calib: StereoCalib, where: str) -> None:
    """UserError when the principal point lies outside the image (a calibration of other images,
    or the size and the intrinsics in different units)."""
    if not (0.0 <= calib.cx <= calib.width and 0.0 <= calib.cy <= calib.height):
        raise UserError(f"{_shown(where)}: principal point ({calib.cx:g}, {calib.cy:g}) px lies "
                        f"outside the {calib.width}x{calib.height} image (use the calibration of "
                        "these images; cx, cy are in pixels)")


def calibration_warnings(calib: StereoCalib, where: str) -> list[str]:
    """One-line warnings for an accepted but implausible calibration (the baseline's size)."""
    lo, hi = BASELINE_PLAUSIBLE_M
    if calib.baseline > hi or calib.baseline < lo:
        return [f"{_shown(where)}: baseline {calib.baseline:g} m is outside the plausible "
                f"{lo:g}..{hi:g} m (is it in metres? check the calibration)"]
    return []


# --------------------------------------------------------------------------------------------
# Rectification
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Rectifier:
    """Undistort-and-rectify maps for a raw stereo pair, computed once.

    Attributes
    ----------
    K_left, K_right : array, shape (3, 3)
        raw camera matrices, px.
    D_left, D_right : array, shape (k,)
        radial-tangential distortion (OpenCV order k1, k2, p1, p2[, k3]).
    R1, R2 : array, shape (3, 3)
        rectification rotations: ``p_rect_left = R1 @ p_raw_left`` (and R2 for the right camera).
    P1, P2 : array, shape (3, 4)
        rectified projection matrices (``P2[0, 3] = -f * baseline``).
    T_left_right : array, shape (4, 4)
        raw extrinsics, metres: ``p_raw_left = T_left_right @ p_raw_right``.
    size : tuple (width, height)
        raw and rectified image size, px.
    maps : tuple of 4 arrays, shape (height, width), float32
        (left x, left y, right x, right y) for ``cv2.remap``.
    """

    K_left: np.ndarray
    D_left: np.ndarray
    K_right: np.ndarray
    D_right: np.ndarray
    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    T_left_right: np.ndarray
    size: tuple[int, int]
    maps: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] = field(repr=False)

    def rectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Remap a raw pair (H, W) uint8 into the rectified pair (H, W) uint8 (bilinear)."""
        m = self.maps
        return (cv2.remap(left, m[0], m[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT),
                cv2.remap(right, m[2], m[3], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT))

    @property
    def T_rawleft_rectleft(self) -> np.ndarray:
        """(4, 4) pose of the rectified left camera in the raw left camera frame (rotation R1^T)."""
        T = np.eye(4)
        T[:3, :3] = self.R1.T
        return T


def stereo_rectify(K_left: np.ndarray, D_left: np.ndarray, K_right: np.ndarray,
                   D_right: np.ndarray, T_left_right: np.ndarray, size: tuple[int, int],
                   where: str = "calibration") -> tuple[StereoCalib, Rectifier]:
    """Rectify a raw horizontal stereo pair (OpenCV ``stereoRectify``, alpha=0, zero disparity).

    Parameters
    ----------
    K_left, K_right : array, shape (3, 3)   raw camera matrices, px
    D_left, D_right : array, shape (4,) or (5,)   radial-tangential distortion (k1, k2, p1, p2[, k3])
    T_left_right : array, shape (4, 4)   ``p_left = T_left_right @ p_right``, metres
    size : (width, height)   raw image size, px; the rectified images keep it
    where : str   file name for error messages

    Returns
    -------
    calib : StereoCalib   the rectified pair (f, cx, cy px; baseline m; size px)
    rectifier : Rectifier
    """
    K_left, K_right = np.asarray(K_left, float), np.asarray(K_right, float)
    D_left, D_right = np.asarray(D_left, float).ravel(), np.asarray(D_right, float).ravel()
    T_lr = np.asarray(T_left_right, float)
    for name, a in (("left intrinsics", K_left), ("right intrinsics", K_right),
                    ("left distortion", D_left), ("right distortion", D_right),
                    ("T_left_right", T_lr)):
        if not np.all(np.isfinite(a)):
            raise UserError(f"{_shown(where)}: {name} hold NaN or inf (give finite numbers)")
    if T_lr.shape != (4, 4) or not np.allclose(T_lr[3], [0, 0, 0, 1]):
        raise UserError(f"{where}: T_left_right must be a 4x4 rigid transform with last row 0 0 0 1")
    Rm = T_lr[:3, :3]
    if not np.allclose(Rm @ Rm.T, np.eye(3), atol=1e-5) or np.linalg.det(Rm) < 0:
        raise UserError(f"{where}: the rotation of T_left_right is not orthonormal; fix the extrinsics")
    T_rl = np.linalg.inv(T_lr)          # p_right = T_rl @ p_left: OpenCV's (R, T) from cam 1 to 2
    w, h = int(size[0]), int(size[1])
    R1, R2, P1, P2, _Q, _r1, _r2 = cv2.stereoRectify(
        K_left, D_left, K_right, D_right, (w, h), T_rl[:3, :3].copy(), T_rl[:3, 3].reshape(3, 1).copy(),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=0.0, newImageSize=(w, h))
    if abs(P2[1, 3]) > 1e-9 * max(1.0, abs(P2[0, 3])) or abs(P2[0, 3]) < 1e-12:
        raise UserError(f"{where}: the cameras are not side by side (vertical or zero baseline); "
                        "emse3 needs a horizontal stereo pair")
    f = float(P1[0, 0])
    baseline = float(-P2[0, 3] / P2[0, 0])
    if baseline <= 0:
        raise UserError(f"{where}: the right camera is to the left of the left one "
                        f"(baseline {baseline:.4f} m); swap left and right")
    calib = StereoCalib(f=f, cx=float(P1[0, 2]), cy=float(P1[1, 2]), baseline=baseline,
                        width=w, height=h)
    m1x, m1y = cv2.initUndistortRectifyMap(K_left, D_left, R1, P1, (w, h), cv2.CV_32FC1)
    m2x, m2y = cv2.initUndistortRectifyMap(K_right, D_right, R2, P2, (w, h), cv2.CV_32FC1)
    maps = tuple(frozen_array(m, np.float32) for m in (m1x, m1y, m2x, m2y))
    rect = Rectifier(K_left=frozen_array(K_left), D_left=frozen_array(D_left), K_right=frozen_array(K_right),
                     D_right=frozen_array(D_right), R1=frozen_array(R1), R2=frozen_array(R2), P1=frozen_array(P1),
                     P2=frozen_array(P2), T_left_right=frozen_array(T_lr), size=(w, h), maps=maps)
    return calib, rect


# --------------------------------------------------------------------------------------------
# emse3 calibration YAML
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _CameraYaml:
    intrinsics: tuple[float, ...]            # fx, fy, cx, cy in px
    distortion: tuple[float, ...] = ()       # k1, k2, p1, p2[, k3]; empty = no distortion


@dataclass(frozen=True)
class _CalibYaml:
    width: int
    height: int
    f: float | None = None
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    baseline: float | None = None
    rate_hz: float | None = None
    left: _CameraYaml | None = None
    right: _CameraYaml | None = None
    T_left_right: Any = None


@dataclass(frozen=True)
class CalibrationFile:
    """A parsed calibration: the rectified pair, its rectifier (None if already rectified).

    Attributes
    ----------
    calib : StereoCalib   the rectified pair actually used
    rectifier : Rectifier or None   maps raw images to rectified ones; None for rectified input
    rate_hz : float or None   frame rate given in the file, Hz
    source : str   the file it came from
    """

    calib: StereoCalib
    rectifier: Rectifier | None
    rate_hz: float | None
    source: str

    @property
    def raw_size(self) -> tuple[int, int]:
        """(width, height) of the images as stored (before rectification), px."""
        return (self.rectifier.size if self.rectifier is not None
                else (self.calib.width, self.calib.height))

    @property
    def T_rawleft_rectleft(self) -> np.ndarray:
        """(4, 4) the rectified left camera in the stored (raw) left camera's frame (I when the
        images are rectified)."""
        return self.rectifier.T_rawleft_rectleft if self.rectifier is not None else np.eye(4)


_RECTIFIED_KEYS = ("f", "fx", "fy", "cx", "cy", "baseline")
_RAW_KEYS = ("left", "right", "T_left_right")


def _camera_matrix(cam: _CameraYaml, where: str) -> tuple[np.ndarray, np.ndarray]:
    if len(cam.intrinsics) != 4:
        raise UserError(f"{where}.intrinsics: expected [fx, fy, cx, cy] in px, got "
                        f"{len(cam.intrinsics)} numbers")
    if len(cam.distortion) not in (0, 4, 5):
        raise UserError(f"{where}.distortion: expected radial-tangential [k1, k2, p1, p2] or "
                        f"[k1, k2, p1, p2, k3], got {len(cam.distortion)} numbers")
    fx, fy, cx, cy = cam.intrinsics
    if not np.all(np.isfinite(list(cam.intrinsics) + list(cam.distortion))):
        raise UserError(f"{where}: intrinsics and distortion must be finite numbers")
    if fx <= 0 or fy <= 0:
        raise UserError(f"{where}.intrinsics: fx and fy must be > 0")
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    D = np.array(cam.distortion if cam.distortion else (0.0, 0.0, 0.0, 0.0), float)
    return K, D


def _as_transform(value: Any, where: str) -> np.ndarray:
    try:
        T = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise UserError(f"{where}: expected 4x4 numbers (or 16, row-major)") from None
    if T.size == 16:
        T = T.reshape(4, 4)
    elif T.shape == (3, 4) or T.size == 12:
        T = np.vstack([T.reshape(3, 4), [0, 0, 0, 1]])
    else:
        raise UserError(f"{where}: expected 4x4 numbers (or 16, row-major), got shape {T.shape}")
    return T


def read_calibration(path: str | Path) -> CalibrationFile:
    """Read an emse3 calibration YAML (rectified or unrectified form, see the module docstring).

    Parameters
    ----------
    path : str or Path   the YAML file

    Returns
    -------
    CalibrationFile

    Raises
    ------
    UserError   missing file, bad YAML, unknown keys, missing or inconsistent values, a
        principal point outside the image (:func:`check_calibration`).
    """
    p = Path(path)
    where = str(p)
    if not p.is_file():
        raise UserError(f"{p}: calibration file not found; pass an emse3 calibration YAML "
                        "(see configs/calib_*.yaml)")
    data = read_yaml_mapping(p)
    missing = [k for k in ("width", "height") if k not in data]
    if missing:
        raise UserError(f"{where}: missing {', '.join(missing)} (the image size in px)")
    cfg = from_dict(_CalibYaml, data, where=where)
    if cfg.width <= 0 or cfg.height <= 0:
        raise UserError(f"{where}: width and height must be > 0 px")
    if cfg.rate_hz is not None and cfg.rate_hz <= 0:
        raise UserError(f"{where}: rate_hz must be > 0")
    given_rect = [k for k in _RECTIFIED_KEYS if k in data]
    given_raw = [k for k in _RAW_KEYS if k in data]
    if given_rect and given_raw:
        raise UserError(f"{where}: mixes the rectified form ({', '.join(given_rect)}) and the "
                        f"unrectified form ({', '.join(given_raw)}); use one of them")
    if given_raw:
        missing = [k for k in _RAW_KEYS if getattr(cfg, k) is None]
        if missing:
            raise UserError(f"{where}: unrectified calibration needs {', '.join(missing)}")
        K0, D0 = _camera_matrix(cfg.left, f"{where}: left")
        K1, D1 = _camera_matrix(cfg.right, f"{where}: right")
        T = _as_transform(cfg.T_left_right, f"{where}: T_left_right")
        calib, rect = stereo_rectify(K0, D0, K1, D1, T, (cfg.width, cfg.height), where)
        check_calibration(calib, where)
        return CalibrationFile(calib, rect, cfg.rate_hz, where)
    f = cfg.f
    if f is None:
        if cfg.fx is None or cfg.fy is None:
            raise UserError(f"{where}: needs the focal length f (px), or both fx and fy")
        if abs(cfg.fx - cfg.fy) > 1e-6 * abs(cfg.fx):
            raise UserError(f"{where}: fx={cfg.fx} and fy={cfg.fy} differ; a rectified pair has "
                            "fx = fy (give the unrectified form to rectify it)")
        f = cfg.fx
    elif cfg.fx is not None or cfg.fy is not None:
        raise UserError(f"{where}: give either f or fx/fy, not both")
    missing = [k for k in ("cx", "cy", "baseline") if getattr(cfg, k) is None]
    if missing:
        raise UserError(f"{where}: missing {', '.join(missing)} (rectified calibration needs "
                        "f, cx, cy, baseline, width, height)")
    if not cfg.baseline > 0:
        raise UserError(f"{where}: baseline is {cfg.baseline:g}; set it to the distance from the "
                        "left to the right optical centre in metres (> 0)")
    if not f > 0:
        raise UserError(f"{where}: f is {f:g}; set it to the focal length in pixels (> 0)")
    try:
        calib = StereoCalib(f=float(f), cx=float(cfg.cx), cy=float(cfg.cy),
                            baseline=float(cfg.baseline), width=cfg.width, height=cfg.height)
    except ValueError as e:
        raise UserError(f"{where}: {e}") from None
    check_calibration(calib, where)
    return CalibrationFile(calib, None, cfg.rate_hz, where)


def load_calibration(path: str | Path) -> tuple[StereoCalib, Rectifier | None]:
    """Load an emse3 calibration YAML: the rectified pair and, for raw input, its rectifier.

    Parameters
    ----------
    path : str or Path   emse3 calibration YAML (see ``configs/calib_*.yaml``)

    Returns
    -------
    calib : StereoCalib   rectified f, cx, cy (px), baseline (m), width, height (px)
    rectifier : Rectifier or None   None when the file is already in the rectified form
    """
    c = read_calibration(path)
    return c.calib, c.rectifier


# --------------------------------------------------------------------------------------------
# Projection matrices (KITTI P0/P1, a bag's CameraInfo P)
# --------------------------------------------------------------------------------------------

def calib_from_projections(P0: np.ndarray, P1: np.ndarray, width: int, height: int,
                           where: str) -> StereoCalib:
    """Rectified calibration from the left and right 3x4 projection matrices (KITTI P0/P1).

    ``f = P0[0, 0]``, ``cx = P0[0, 2]``, ``cy = P0[1, 2]``,
    ``baseline = -(P1[0, 3] - P0[0, 3]) / P1[0, 0]`` metres (``-P1[0,3]/P1[0,0]`` when P0[0,3] = 0).
    """
    if not (np.isclose(P0[0, 0], P1[0, 0]) and np.isclose(P0[1, 1], P1[1, 1])
            and np.isclose(P0[0, 0], P0[1, 1]) and np.isclose(P0[1, 2], P1[1, 2])):
        raise UserError(f"{where}: the projection matrices are not of a rectified pair "
                        "(f or cy differ between the cameras)")
    baseline = float(-(P1[0, 3] - P0[0, 3]) / P1[0, 0])
    if baseline <= 0:
        raise UserError(f"{where}: baseline {baseline:.4f} m from the right projection matrix is "
                        "not positive; check the P1 entry")
    return StereoCalib(f=float(P0[0, 0]), cx=float(P0[0, 2]), cy=float(P0[1, 2]),
                       baseline=baseline, width=int(width), height=int(height))

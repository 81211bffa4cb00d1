"""The stereo calibration of a bag from its two cameras' ``sensor_msgs/CameraInfo`` (rectified
images: ``P`` as is; raw images: rectification maps from ``K``, ``D``, ``R``, ``P`` as ROS
image_proc makes them; package docstring: :mod:`emse3_cli.io.bags`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import UserError
from .topics import namespace

__all__ = ["CameraInfo", "calib_from_infos"]


def _info_field(msg, name: str):
    """A CameraInfo field by its ROS 2 name (``k``) or its ROS 1 one (``K``)."""
    return getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.upper())


@dataclass(frozen=True)
class CameraInfo:
    """One camera's CameraInfo (the first message), px."""

    K: np.ndarray          # (3, 3)
    D: np.ndarray          # (k,)
    R: np.ndarray          # (3, 3)
    P: np.ndarray          # (3, 4)
    model: str
    size: tuple[int, int]  # (width, height); (0, 0) when unset

    @staticmethod
    def of(msg) -> "CameraInfo":
        return CameraInfo(np.array(_info_field(msg, "k"), float).reshape(3, 3),
                     np.array(_info_field(msg, "d"), float).ravel(),
                     np.array(_info_field(msg, "r"), float).reshape(3, 3),
                     np.array(_info_field(msg, "p"), float).reshape(3, 4),
                     str(msg.distortion_model), (int(msg.width), int(msg.height)))

    def same(self, other: "CameraInfo") -> bool:
        return (self.model == other.model and self.size == other.size
                and all(np.array_equal(a, b) for a, b in ((self.K, other.K), (self.D, other.D),
                                                          (self.R, other.R), (self.P, other.P))))

    @property
    def rectified(self) -> bool:
        return not np.any(self.D) and np.allclose(self.R, np.eye(3), atol=1e-9)


def calib_from_infos(li: CameraInfo, ri: CameraInfo, lt: str, rt: str, size: tuple[int, int],
                      where: str, rectified_name: bool):
    """(CalibrationFile, 'rectified' | 'raw') from the two cameras' CameraInfo."""
    import cv2
    from ...types import frozen_array
    from ..calibration import CalibrationFile, Rectifier, calib_from_projections
    for t, info in ((lt, li), (rt, ri)):
        for name, a in (("K", info.K), ("D", info.D), ("R", info.R), ("P", info.P)):
            if not np.all(np.isfinite(a)):
                raise UserError(f"{where}: {t}: CameraInfo {name} holds NaN or inf; pass --calib")
        if info.P[0, 0] <= 0:
            raise UserError(f"{where}: {namespace(t)}/camera_info has no projection matrix P "
                            "(P[0,0] = 0: the camera is not calibrated); pass --calib")
        if info.size != (0, 0) and info.size != tuple(size):
            raise UserError(f"{where}: {namespace(t)}/camera_info is for {info.size[0]}x"
                            f"{info.size[1]} images but {t} holds {size[0]}x{size[1]}; pass "
                            "--calib")
    src = f"{where}: {namespace(lt)}/camera_info, {namespace(rt)}/camera_info"
    if abs(ri.P[0, 3] - li.P[0, 3]) < 1e-12:
        raise UserError(f"{where}: {namespace(rt)}/camera_info has P[0,3] = {ri.P[0, 3]:g}: no "
                        "stereo baseline (the cameras were calibrated one by one); pass --calib "
                        "with the stereo calibration")
    b = -(ri.P[0, 3] - li.P[0, 3]) / ri.P[0, 0]
    if b <= 0:
        raise UserError(f"{where}: by their CameraInfo {rt} is the left camera and {lt} the right "
                        f"(baseline {b:.4f} m); swap them with --left-topic {rt} --right-topic "
                        f"{lt}")
    calib = calib_from_projections(li.P, ri.P, size[0], size[1], src)
    if rectified_name or (li.rectified and ri.rectified):
        return CalibrationFile(calib, None, None, src), "rectified"
    maps = []
    for t, info in ((lt, li), (rt, ri)):
        if info.model in ("plumb_bob", "rational_polynomial", ""):
            mx, my = cv2.initUndistortRectifyMap(info.K, info.D, info.R, info.P[:, :3], size,
                                                 cv2.CV_32FC1)
        elif info.model == "equidistant":
            mx, my = cv2.fisheye.initUndistortRectifyMap(info.K, info.D[:4], info.R,
                                                         info.P[:, :3], size, cv2.CV_32FC1)
        else:
            raise UserError(f"{where}: {namespace(t)}/camera_info: distortion model "
                            f"{info.model!r} is not read (plumb_bob, rational_polynomial, "
                            "equidistant); pass --calib")
        maps += [mx, my]
    # p_rect_left = R_l p_raw_left, p_rect_right = R_r p_raw_right, p_rect_left = p_rect_right
    # + (b, 0, 0): so p_raw_left = R_l^T (R_r p_raw_right + b e_x)
    T_lr = np.eye(4)
    T_lr[:3, :3] = li.R.T @ ri.R
    T_lr[:3, 3] = li.R.T @ np.array([calib.baseline, 0.0, 0.0])
    rect = Rectifier(K_left=frozen_array(li.K), D_left=frozen_array(li.D),
                     K_right=frozen_array(ri.K), D_right=frozen_array(ri.D),
                     R1=frozen_array(li.R), R2=frozen_array(ri.R), P1=frozen_array(li.P),
                     P2=frozen_array(ri.P), T_left_right=frozen_array(T_lr), size=tuple(size),
                     maps=tuple(frozen_array(m, np.float32) for m in maps))
    return CalibrationFile(calib, rect, None, src), "raw"

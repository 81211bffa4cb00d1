"""The calibration files of the datasets: KITTI ``KEY: numbers`` text files (``calib.txt`` of the
odometry benchmark, ``calib_cam_to_cam.txt`` of the raw data) and EuRoC ASL ``sensor.yaml``.
They are turned into a rectified pair by :mod:`emse3_cli.io.calibration`
(:func:`~emse3_cli.io.calibration.calib_from_projections`,
:func:`~emse3_cli.io.calibration.stereo_rectify`).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from ..config import read_text_file, safe_load_yaml
from ..errors import UserError
from ..types import frozen_array

__all__ = ["read_kitti_calib_file", "kitti_calib_matrix", "read_euroc_sensor", "EurocCamera"]


# --------------------------------------------------------------------------------------------
# KITTI
# --------------------------------------------------------------------------------------------

def read_kitti_calib_file(path: str | Path) -> dict[str, str]:
    """Read a KITTI ``KEY: values`` calibration text file into {key: value string}.

    Values are kept as text (``calib_cam_to_cam.txt`` has a date in ``calib_time``); convert the
    keys you need with :func:`kitti_calib_matrix`.
    """
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: calibration file not found")
    out: dict[str, str] = {}
    for line in p.read_text(errors="replace").splitlines():
        if not line.strip():
            continue
        key, sep, value = line.partition(":")
        if not sep:
            raise UserError(f"{p}: line {line[:40]!r} is not 'KEY: numbers'; fix the file")
        out[key.strip()] = value.strip()
    return out


def kitti_calib_matrix(entries: dict[str, str], key: str, shape: tuple[int, ...],
                       where: str) -> np.ndarray:
    """The numeric value of ``key`` in a KITTI calibration, reshaped to ``shape``."""
    if key not in entries:
        raise UserError(f"{where}: missing {key}; the file needs '{key}:' followed by "
                        f"{int(np.prod(shape))} numbers")
    try:
        vals = np.array([float(v) for v in entries[key].split()])
    except ValueError:
        raise UserError(f"{where}: {key} is not numeric; it needs {int(np.prod(shape))} numbers") \
            from None
    if vals.size != int(np.prod(shape)) or not np.all(np.isfinite(vals)):
        raise UserError(f"{where}: {key} has {vals.size} values, expected {int(np.prod(shape))} "
                        "finite numbers")
    return vals.reshape(shape)


# --------------------------------------------------------------------------------------------
# EuRoC
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class EurocCamera:
    """One EuRoC ``sensor.yaml`` camera.

    Attributes
    ----------
    K : array, shape (3, 3)   raw camera matrix, px
    D : array, shape (4,)     radial-tangential distortion k1, k2, p1, p2
    T_BS : array, shape (4, 4)   pose of the sensor in the body (IMU) frame, metres
    size : (width, height)    px
    rate_hz : float or None
    """

    K: np.ndarray
    D: np.ndarray
    T_BS: np.ndarray
    size: tuple[int, int]
    rate_hz: float | None


def read_euroc_sensor(path: str | Path) -> EurocCamera:
    """Read an EuRoC ASL camera ``sensor.yaml`` (pinhole, radial-tangential)."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: EuRoC camera calibration missing; each mav0/camN needs sensor.yaml")
    text = "\n".join(ln for ln in read_text_file(p, "EuRoC sensor.yaml").splitlines()
                     if not ln.startswith("%YAML"))
    try:
        d = safe_load_yaml(text)
        K_vals = [float(v) for v in d["intrinsics"]]
        D_vals = [float(v) for v in d["distortion_coefficients"]]
        T = np.array(d["T_BS"]["data"], float).reshape(4, 4)
        size = (int(d["resolution"][0]), int(d["resolution"][1]))
        model = str(d.get("camera_model", "pinhole"))
        dmodel = str(d.get("distortion_model", "radial-tangential"))
        rate = float(d["rate_hz"]) if "rate_hz" in d else None
    except (yaml.YAMLError, KeyError, TypeError, ValueError, IndexError) as e:
        detail = " ".join(str(e).split())         # yaml's messages span lines; ours is one
        raise UserError(f"{p}: not a valid EuRoC sensor.yaml ({type(e).__name__}: {detail}); it "
                        "needs intrinsics, distortion_coefficients, T_BS and resolution") from None
    if model != "pinhole" or dmodel not in ("radial-tangential", "radtan"):
        raise UserError(f"{p}: camera model {model}/{dmodel} is not supported; emse3 reads "
                        "pinhole + radial-tangential")
    if len(K_vals) != 4 or len(D_vals) not in (4, 5):
        raise UserError(f"{p}: intrinsics must be [fu, fv, cu, cv] and distortion_coefficients "
                        "[k1, k2, p1, p2]")
    if not np.all(np.isfinite(K_vals + D_vals)) or not np.all(np.isfinite(T)):
        raise UserError(f"{p}: intrinsics, distortion_coefficients and T_BS must be finite numbers")
    fx, fy, cx, cy = K_vals
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return EurocCamera(K=frozen_array(K), D=frozen_array(D_vals), T_BS=frozen_array(T), size=size,
                       rate_hz=rate)

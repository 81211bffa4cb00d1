"""Input/output at the edges: calibrations and stereo sequences (folders, ROS bags, videos; cv2,
yaml and rosbags live here).

The names below are loaded on first use (PEP 562), so that importing a light submodule such as
``emse3_cli.io.output`` does not import cv2 with the calibration and sequence readers.
"""
from __future__ import annotations

import importlib

#: public name -> the submodule that defines it
_WHERE = {
    "CalibrationFile": "calibration", "Rectifier": "calibration", "load_calibration": "calibration",
    "read_calibration": "calibration", "stereo_rectify": "calibration",
    "LAYOUTS": "folders", "Sequence": "sequence", "open_sequence": "open",
    "read_kitti": "trajectory", "read_tum": "trajectory", "write_kitti": "trajectory",
    "write_tum": "trajectory",
    "FrameSource": "frames", "ImageFiles": "frames", "open_bag": "bags.open",
    "BagFrames": "bags.frames", "open_video": "video", "VideoFrames": "video",
}

__all__ = ["Sequence", "open_sequence", "load_calibration", "read_calibration", "Rectifier",
           "CalibrationFile", "stereo_rectify", "read_kitti", "read_tum", "write_kitti",
           "write_tum", "LAYOUTS", "FrameSource", "ImageFiles", "open_bag", "BagFrames",
           "open_video", "VideoFrames"]


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

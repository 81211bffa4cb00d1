"""Tiny sequence folders of every layout :func:`emse3_cli.io.open.open_sequence` reads (KITTI
odometry, KITTI raw, EuRoC, generic left/right), written from scratch with OpenCV, for tests that
run over every layout (:data:`BUILDERS` has one entry per :data:`emse3_cli.io.folders.LAYOUTS`).

Every builder writes ``n`` frames of 64x48 noise per camera and returns a :class:`Built`: the
path to open, the image folders (left, right) and the frame file names of each.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

W, H = 64, 48
#: rectified projections of a 64x48 pair: f 50 px, baseline 0.5 m
P_LEFT = "50 0 32 0 0 50 24 0 0 0 1 0"
P_RIGHT = "50 0 32 -25 0 50 24 0 0 0 1 0"
EUROC_T0_NS = 1403715273262142976       # a V1_01 camera stamp
EUROC_STEP_NS = 50_000_000              # 20 Hz


@dataclass(frozen=True)
class Built:
    path: Path                          # what open_sequence takes
    image_dirs: tuple[Path, Path]       # left, right camera folders
    names: tuple[str, ...]              # the frame files' names (the same in both cameras)


def _images(folder: Path, names, seed: int) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for n in names:
        cv2.imwrite(str(folder / n), rng.integers(0, 256, (H, W), dtype=np.uint8))


def kitti_odometry(root: Path, n: int = 3) -> Built:
    seq = root / "sequences" / "00"
    names = tuple(f"{i:06d}.png" for i in range(n))
    dirs = (seq / "image_0", seq / "image_1")
    for k, d in enumerate(dirs):
        _images(d, names, k)
    (seq / "calib.txt").write_text(f"P0: {P_LEFT}\nP1: {P_RIGHT}\n")
    return Built(seq, dirs, names)


def kitti_raw(root: Path, n: int = 3) -> Built:
    date = root / "2011_09_26"
    drive = date / "2011_09_26_drive_0001_sync"
    names = tuple(f"{i:010d}.png" for i in range(n))
    dirs = (drive / "image_00" / "data", drive / "image_01" / "data")
    for k, d in enumerate(dirs):
        _images(d, names, k)
    (date / "calib_cam_to_cam.txt").write_text(f"P_rect_00: {P_LEFT}\nP_rect_01: {P_RIGHT}\n")
    return Built(drive, dirs, names)


def _sensor_yaml(tx: float) -> str:
    T = [1, 0, 0, tx, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]
    return ("%YAML:1.0\nsensor_type: camera\nrate_hz: 20\n"
            f"resolution: [{W}, {H}]\ncamera_model: pinhole\nintrinsics: [50, 50, 32, 24]\n"
            "distortion_model: radial-tangential\ndistortion_coefficients: [0, 0, 0, 0]\n"
            f"T_BS:\n  cols: 4\n  rows: 4\n  data: {T}\n")


def euroc(root: Path, n: int = 3, csv: bool = True) -> Built:
    seq = root / "V1_01_easy"
    stamps = [EUROC_T0_NS + i * EUROC_STEP_NS for i in range(n)]
    names = tuple(f"{t}.png" for t in stamps)
    dirs = (seq / "mav0" / "cam0" / "data", seq / "mav0" / "cam1" / "data")
    for k, d in enumerate(dirs):
        _images(d, names, k)
        (d.parent / "sensor.yaml").write_text(_sensor_yaml(0.1 * k))
        if csv:
            (d.parent / "data.csv").write_text("#timestamp [ns],filename\n" + "".join(
                f"{t},{name}\n" for t, name in zip(stamps, names)))
    return Built(seq, dirs, names)


def generic(root: Path, n: int = 3) -> Built:
    seq = root / "clip"
    names = tuple(f"frame_{i:03d}.png" for i in range(n))
    dirs = (seq / "left", seq / "right")
    for k, d in enumerate(dirs):
        _images(d, names, k)
    (seq / "calib.yaml").write_text(f"f: 50.0\ncx: 32.0\ncy: 24.0\nbaseline: 0.5\nwidth: {W}\n"
                                    f"height: {H}\nrate_hz: 10\n")
    return Built(seq, dirs, names)


#: layout name -> builder (root folder, frames) -> Built
BUILDERS = {"kitti_odometry": kitti_odometry, "kitti_raw": kitti_raw, "euroc": euroc,
            "generic": generic}

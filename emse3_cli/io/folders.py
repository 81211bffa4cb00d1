"""Stereo sequences in folders: KITTI odometry, KITTI raw, EuRoC ASL and a generic left/right
layout. :func:`open_folder` detects the layout (:data:`LAYOUTS`) and returns a
:class:`~emse3_cli.io.sequence.Sequence` whose frames are the image files present in both
cameras (:class:`~emse3_cli.io.frames.ImageFiles`).

Files that operating systems and editors leave in folders are not frames: in every image folder,
names starting with ``.`` (AppleDouble ``._000002.png`` copied from a Mac, ``.DS_Store``, editor
swap files) and ``Thumbs.db``, ``desktop.ini`` (:data:`OS_FILES`) are skipped and listed in
``Sequence.skipped_files``. A folder holding only such files has no frames.

Layouts (tried in this order)
-----------------------------
``kitti_odometry``  ``sequences/XX/{image_0, image_1, calib.txt, times.txt?}``. Calibration from
    the ``P0:`` / ``P1:`` lines of calib.txt (other keys ignored), ``baseline = -P1[0,3]/P1[0,0]``;
    image size from the first image. Timestamps from times.txt, else frame number / 10 Hz
    (``KITTI_RATE_HZ``). Ground truth from ``poses/XX.txt`` beside ``sequences/`` when present
    (line = frame number).
``kitti_raw``  a drive folder ``..._sync/{image_00, image_01}/data/*.png`` with
    ``image_00/timestamps.txt`` (date-time strings, seconds relative to the first frame; if
    missing, frame number / 10 Hz) and ``calib_cam_to_cam.txt`` in the date folder above it
    (``P_rect_00`` / ``P_rect_01``). No ground truth.
``euroc``  the sequence folder holding ``mav0`` or ``mav0`` itself, with ``cam0`` (left) and
    ``cam1`` (right), each ``sensor.yaml``, ``data.csv`` and ``data/<ns>.png``. Only frames listed
    in both ``data.csv`` files *and* present on disk in both cameras are used (pairs by the
    nanosecond timestamp). The raw pair is rectified (see ``calibration.stereo_rectify``).
    Timestamps: the nanosecond file names in seconds (absolute, float64). Ground truth from the
    one ``groundtruth_*.txt`` (TUM ``t tx ty tz qx qy qz qw``, body frame in the world) in the
    sequence folder: ``T_W_C0 = T_W_B @ T_BS(cam0)``, then the rectified left camera
    ``T_W_rect = T_W_C0 @ [R1^T | 0]``, then relative to frame 0.
``generic``  ``left/`` and ``right/`` image folders (png, jpg, pgm, ppm, bmp, tif; sorted by name;
    the names must pair up one to one) and an emse3 calibration YAML (``calib_path`` or
    ``calib.yaml`` in the folder). Timestamps = index / ``rate_hz`` of the YAML; without
    ``rate_hz`` the timestamps are the frame indices (1 Hz). Ground truth from
    ``groundtruth_kitti.txt`` (line = frame index) or else ``groundtruth_tum.txt`` in the folder
    when present (``emse3 render`` writes both), left camera poses.

Ground truth files are read and associated by :mod:`emse3_cli.io.groundtruth`.
"""
from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..config import read_text_file
from ..errors import UserError
from ..errors import shown as _shown
from .calibration import (CalibrationFile, calib_from_projections, check_calibration,
                          read_calibration, stereo_rectify)
from .dataset_calibration import kitti_calib_matrix, read_euroc_sensor, read_kitti_calib_file
from .frames import ImageFiles, read_gray
from .groundtruth import gt_from_file
from .sequence import Sequence, check_size, check_times

__all__ = ["open_folder", "LAYOUTS", "IMAGE_EXTENSIONS", "OS_FILES", "is_os_file",
           "KITTI_RATE_HZ", "GENERIC_GT_FILES", "EXPECTED"]

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".bmp", ".tif", ".tiff")
#: names (compared in lower case) of files Windows leaves in folders; with every name starting
#: with "." (macOS .DS_Store and AppleDouble ._*, editor swap and backup files) never a frame
OS_FILES = ("thumbs.db", "desktop.ini")
#: ground-truth files the generic layout picks up from its folder, first found wins
GENERIC_GT_FILES = ("groundtruth_kitti.txt", "groundtruth_tum.txt")
KITTI_RATE_HZ = 10.0        # Hz, KITTI camera rate, used when a sequence has no times file


def is_os_file(name: str) -> bool:
    """True for a file an operating system or an editor leaves in a folder (a dotfile, AppleDouble
    ``._*`` included, ``Thumbs.db``, ``desktop.ini``): never a frame."""
    return name.startswith(".") or name.lower() in OS_FILES


def _read_gray(path: Path, size: tuple[int, int] | None = None, calib_source: str = "") -> np.ndarray:
    """An image file as gray uint8 (:func:`emse3_cli.io.frames.read_gray`), its size checked
    against ``size`` when given."""
    img = read_gray(path)
    if size is not None:
        check_size(img, size, _shown(path), calib_source)
    return img


def _natural_key(p: Path) -> tuple:
    """Sort key of a frame's file name with its numbers compared as numbers: ``frame2`` before
    ``frame10`` and ``9.png`` before ``10.png`` (a plain string sort puts 10 before 9)."""
    parts = re.split(r"(\d+)", p.name)
    return tuple((0, int(t), "") if t.isdigit() else (1, 0, t) for t in parts if t)


def _scan(folder: Path) -> tuple[list[Path], list[Path]]:
    """(image files in no particular order, skipped OS and editor files) of a camera folder."""
    images, skipped = [], []
    for p in folder.iterdir():
        if not p.is_file():
            continue
        if is_os_file(p.name):
            skipped.append(p)
        elif p.suffix.lower() in IMAGE_EXTENSIONS:
            images.append(p)
    return images, sorted(skipped)


def _list_images(folder: Path) -> tuple[list[Path], list[Path]]:
    """The frames of a camera folder in their natural order (numbers in names as numbers), and
    the OS and editor files skipped."""
    if not folder.is_dir():
        raise UserError(f"{folder}: image folder not found")
    images, skipped = _scan(folder)
    files = sorted(images, key=_natural_key)
    if not files:
        also = (f" ({len(skipped)} operating-system or editor files such as {skipped[0].name} "
                "skipped)" if skipped else "")
        raise UserError(f"{folder}: no images ({', '.join(e[1:] for e in IMAGE_EXTENSIONS)}) "
                        f"found{also}; point to a folder with the frames")
    return files, skipped


def _pair_by_name(left_dir: Path, right_dir: Path) -> tuple[list[Path], list[Path], list[Path]]:
    """Left/right images paired by file name (every name must appear in both folders), and the
    OS and editor files skipped in both."""
    (left, skip_l), (right, skip_r) = _list_images(left_dir), _list_images(right_dir)
    ln, rn = {p.name for p in left}, {p.name for p in right}
    if ln != rn:
        only_l, only_r = sorted(ln - rn), sorted(rn - ln)
        first = (f"{left_dir / only_l[0]} has no partner in {right_dir}" if only_l
                 else f"{right_dir / only_r[0]} has no partner in {left_dir}")
        raise UserError(f"{left_dir}: {len(left)} left and {len(right)} right images do not pair "
                        f"up by name ({first}); give both cameras the same frames")
    return left, [right_dir / p.name for p in left], skip_l + skip_r


def _frame_numbers(paths: list[Path]) -> np.ndarray:
    """Frame numbers from numeric file stems (KITTI ``000042.png``), else positions."""
    stems = [p.stem for p in paths]
    if all(s.isdigit() for s in stems):
        nums = np.array([int(s) for s in stems], dtype=np.int64)
        dup = np.flatnonzero(np.diff(nums) == 0)
        if dup.size:
            a, b = paths[dup[0]], paths[dup[0] + 1]
            raise UserError(f"{_shown(b)}: frame number {nums[dup[0]]} again (also {a.name}); "
                            "give every frame its own number")
        return nums
    return np.arange(len(paths), dtype=np.int64)


def _image_size(path: Path) -> tuple[int, int]:
    img = _read_gray(path)
    return img.shape[1], img.shape[0]


def _loadtxt(path: Path, **kw) -> np.ndarray:
    """``np.loadtxt`` without its "input contained no data" warning (an empty file is an empty
    array, which the caller refuses with a message of its own)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return np.loadtxt(path, **kw)


@dataclass(frozen=True)
class _Found:
    """What a layout reader found, before the overrides of open_folder."""

    name: str
    root: Path
    cal: CalibrationFile | None
    left: list[Path]
    right: list[Path]
    frames: np.ndarray
    timestamps: np.ndarray | None       # None -> index / rate
    gt_path: Path | None
    T_gtpose_rawcam: np.ndarray         # (4, 4) the raw left camera in the frame the GT describes
    rate_hz: float | None = None        # Hz, the layout's frame rate when it has no timestamps
    skipped: tuple[Path, ...] = ()      # OS and editor files of the image folders


def _kitti_calib(cpath: Path, key_left: str, key_right: str, first_left: Path):
    """The rectified calibration of a KITTI calibration file (3x4 projections of the left and
    right camera under the given keys; image size from the first left image), or None."""
    if not cpath.is_file():
        return None
    entries = read_kitti_calib_file(cpath)
    P0 = kitti_calib_matrix(entries, key_left, (3, 4), str(cpath))
    P1 = kitti_calib_matrix(entries, key_right, (3, 4), str(cpath))
    w, h = _image_size(first_left)
    return CalibrationFile(calib_from_projections(P0, P1, w, h, str(cpath)), None,
                           KITTI_RATE_HZ, str(cpath))


def _kitti_odometry(p: Path) -> _Found:
    left, right, skipped = _pair_by_name(p / "image_0", p / "image_1")
    frames = _frame_numbers(left)
    cal = _kitti_calib(p / "calib.txt", "P0", "P1", left[0])
    ts = None
    tpath = p / "times.txt"
    if tpath.is_file():
        try:
            t_all = _loadtxt(tpath, ndmin=1)
        except ValueError:
            raise UserError(f"{tpath}: not a list of seconds, one a line; fix or delete it") from None
        if t_all.ndim != 1 or frames.max() >= len(t_all):
            raise UserError(f"{tpath}: {t_all.size} times for frames up to {int(frames.max())}; "
                            "it needs one time a line for every frame")
        ts = t_all[frames]
        check_times(ts, tpath)
    gt = p.parent.parent / "poses" / f"{p.name}.txt"
    gt_path = gt if p.parent.name == "sequences" and gt.is_file() else None
    return _Found(p.name, p, cal, left, right, frames, ts, gt_path, np.eye(4), KITTI_RATE_HZ,
                  tuple(skipped))


def _kitti_raw(p: Path) -> _Found:
    left, right, skipped = _pair_by_name(p / "image_00" / "data", p / "image_01" / "data")
    frames = _frame_numbers(left)
    cal = _kitti_calib(p.parent / "calib_cam_to_cam.txt", "P_rect_00", "P_rect_01", left[0])
    ts = None
    tpath = p / "image_00" / "timestamps.txt"
    if tpath.is_file():
        lines = [ln.strip() for ln in read_text_file(tpath, "timestamps file").splitlines()
                 if ln.strip()]
        try:
            t = np.array([np.datetime64(ln.replace(" ", "T"), "ns") for ln in lines])
        except ValueError:
            raise UserError(f"{tpath}: expected one 'YYYY-MM-DD hh:mm:ss.fffffffff' a line") \
                from None
        if frames.max() >= len(t):
            raise UserError(f"{tpath}: {len(t)} timestamps for frames up to {int(frames.max())}; "
                            "it needs one line for every frame")
        ts = (t - t[0]).astype(np.int64)[frames] * 1e-9
        check_times(ts, tpath)
    return _Found(p.name, p, cal, left, right, frames, ts, None, np.eye(4), KITTI_RATE_HZ,
                  tuple(skipped))


def _read_euroc_list(cam: Path) -> tuple[dict[int, Path], list[Path]]:
    """{timestamp ns: image path} of one EuRoC camera: data.csv rows whose file exists on disk
    (all images of data/ when there is no data.csv); and the OS and editor files skipped."""
    data = cam / "data"
    if not data.is_dir():
        raise UserError(f"{data}: image folder not found; an EuRoC camera needs data/<ns>.png")
    images, skipped = _scan(data)
    on_disk = {p.name for p in images}
    csv = cam / "data.csv"
    if csv.is_file():
        names = []
        for ln in read_text_file(csv, "EuRoC data.csv").splitlines():
            if not ln.strip() or ln.lstrip().startswith("#"):
                continue
            parts = [s.strip() for s in ln.split(",")]
            if len(parts) < 2:
                raise UserError(f"{csv}: line {ln[:40]!r} is not 'timestamp,filename'")
            names.append(parts[1])
        names = [n for n in names if n in on_disk]
    else:
        names = sorted(on_disk)
    out = {}
    for n in names:
        stem = Path(n).stem
        if not stem.isdigit():
            raise UserError(f"{data / n}: EuRoC image names must be nanosecond timestamps")
        out[int(stem)] = data / n
    return out, skipped


def _euroc_mav0(p: Path) -> Path:
    return p / "mav0" if (p / "mav0").is_dir() else p


def _euroc(p: Path) -> _Found:
    mav0 = _euroc_mav0(p)
    seq_dir = mav0.parent if mav0.name == "mav0" else mav0
    c0, c1 = mav0 / "cam0", mav0 / "cam1"
    (l0, skip0), (l1, skip1) = _read_euroc_list(c0), _read_euroc_list(c1)
    both = sorted(set(l0) & set(l1))
    if not both:
        also = (f"; {len(skip0) + len(skip1)} operating-system or editor files such as "
                f"{(skip0 + skip1)[0].name} skipped" if skip0 or skip1 else "")
        raise UserError(f"{mav0}: no frame has an image in both cam0 and cam1 "
                        f"({len(l0)} and {len(l1)} images{also}); check the data folders")
    s0, s1 = read_euroc_sensor(c0 / "sensor.yaml"), read_euroc_sensor(c1 / "sensor.yaml")
    if s0.size != s1.size:
        raise UserError(f"{c1 / 'sensor.yaml'}: resolution {s1.size} differs from cam0 {s0.size}")
    T_left_right = np.linalg.inv(s0.T_BS) @ s1.T_BS           # T_cam0_cam1
    calib, rect = stereo_rectify(s0.K, s0.D, s1.K, s1.D, T_left_right, s0.size,
                                 str(c1 / "sensor.yaml"))
    cal = CalibrationFile(calib, rect, s0.rate_hz, f"{c0 / 'sensor.yaml'}, {c1 / 'sensor.yaml'}")
    gts = sorted(seq_dir.glob("groundtruth_*.txt"))
    if len(gts) > 1:
        raise UserError(f"{seq_dir}: several ground-truth files ({', '.join(g.name for g in gts)}); "
                        "keep one or pass the one to use as gt_path")
    t_ns = np.array(both, dtype=np.int64)
    return _Found(seq_dir.name, seq_dir, cal, [l0[t] for t in both], [l1[t] for t in both],
                  np.arange(len(both)), t_ns * 1e-9, gts[0] if gts else None,
                  np.array(s0.T_BS), None, tuple(skip0 + skip1))


def _generic(p: Path) -> _Found:
    left, right, skipped = _pair_by_name(p / "left", p / "right")
    cpath = p / "calib.yaml"
    cal = read_calibration(cpath) if cpath.is_file() else None
    gt = next((p / n for n in GENERIC_GT_FILES if (p / n).is_file()), None)
    return _Found(p.name, p, cal, left, right, np.arange(len(left)), None, gt, np.eye(4), None,
                  tuple(skipped))


def _is_euroc(p: Path) -> bool:
    m = _euroc_mav0(p)
    return (m / "cam0").is_dir() and (m / "cam1").is_dir()


#: layout name -> (detector, reader), tried in this order
LAYOUTS: dict[str, tuple[Callable[[Path], bool], Callable[[Path], _Found]]] = {
    "kitti_odometry": (lambda p: (p / "image_0").is_dir() or (p / "image_1").is_dir(),
                       _kitti_odometry),
    "kitti_raw": (lambda p: (p / "image_00").is_dir() or (p / "image_01").is_dir(), _kitti_raw),
    "euroc": (_is_euroc, _euroc),
    "generic": (lambda p: (p / "left").is_dir() or (p / "right").is_dir(), _generic),
}

#: the folder layouts, for messages
EXPECTED = ("KITTI odometry sequences/XX/{image_0,image_1,calib.txt}; KITTI raw "
             "<drive>_sync/{image_00,image_01}/data; EuRoC <seq>/mav0/{cam0,cam1}; "
             "or generic {left,right}/ + calib.yaml")

_CALIB_HINT = {
    "kitti_odometry": "calib.txt with P0:/P1: lines in the sequence folder",
    "kitti_raw": "calib_cam_to_cam.txt in the date folder above the drive",
    "euroc": "sensor.yaml in cam0 and cam1",
    "generic": "calib.yaml in the folder",
}


def _relative_name(path: Path, root: Path) -> str:
    """``path`` relative to ``root`` when it lies inside, else as is."""
    try:
        return str(path.relative_to(root))
    except ValueError:
        return str(path)


def open_folder(p: Path, calib_path: str | Path | None = None,
                gt_path: str | Path | None = None) -> Sequence:
    """Open a stereo sequence folder, its layout detected (module docstring).

    Parameters
    ----------
    p : Path   an existing folder: KITTI ``sequences/XX``, a KITTI raw drive folder, an EuRoC
        sequence folder or its ``mav0``, or a folder with ``left/`` and ``right/``
    calib_path, gt_path : as for :func:`emse3_cli.io.open.open_sequence`

    Returns
    -------
    Sequence   frames :class:`~emse3_cli.io.frames.ImageFiles`; ``skipped_files`` the OS and
        editor files of the image folders

    Raises
    ------
    UserError   unknown layout, missing or malformed calibration, mismatched left/right images,
        no images, unreadable first image, ground truth not covering the frames.
    """
    p = p.resolve()
    layout = next((name for name, (detect, _) in LAYOUTS.items() if detect(p)), None)
    if layout is None:
        raise UserError(f"{p}: no known stereo layout; expected {EXPECTED}")
    found = LAYOUTS[layout][1](p)
    cal = read_calibration(calib_path) if calib_path is not None else found.cal
    if cal is None:
        raise UserError(f"{p}: calibration missing; expected {_CALIB_HINT[layout]}, "
                        "or pass an emse3 calibration YAML (configs/calib_*.yaml) as calib_path")
    check_calibration(cal.calib, cal.source)
    _read_gray(found.left[0], cal.raw_size, cal.source)
    if found.timestamps is not None:
        ts = np.asarray(found.timestamps, float)
        check_times(ts, found.root)
    else:
        rate = cal.rate_hz or found.rate_hz or 1.0
        ts = found.frames / rate
    gt_file = Path(gt_path).expanduser() if gt_path is not None else found.gt_path
    gt = None
    if gt_file is not None:
        gt = gt_from_file(gt_file, found.frames, ts,
                          found.T_gtpose_rawcam @ cal.T_rawleft_rectleft)
    return Sequence(name=found.name, layout=layout, root=found.root, calib=cal.calib,
                    frames=ImageFiles(found.left, found.right), timestamps=ts,
                    gt_poses=gt, calib_source=cal.source, rectifier=cal.rectifier,
                    gt_source=str(gt_file) if gt_file is not None else None,
                    skipped_files=tuple(_relative_name(f, found.root) for f in found.skipped))

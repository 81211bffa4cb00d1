"""Stereo sequences: KITTI odometry, KITTI raw, EuRoC ASL and a generic left/right folder layout,
ROS bags (:mod:`emse3_cli.io.bags`) and stereo video (:mod:`emse3_cli.io.video`).

:func:`open_sequence` detects the layout of a folder (or takes a bag or a video) and returns a
:class:`Sequence`: its frames (a :class:`~emse3_cli.io.frames.FrameSource`: for a folder the
image files of the frames present in both cameras), the calibration of the *rectified* pair,
timestamps and (when available) ground-truth poses of the rectified left camera.
``Sequence.load(i)`` reads frame i as rectified gray uint8 images.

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

Ground truth association (TUM files): each frame takes the ground-truth sample nearest in time
if it is within ``GT_MATCH_TOL_S`` = 1e-3 s; otherwise the pose is interpolated (linear in
translation, slerp in rotation) between the two samples around it if they are at most
``GT_MAX_GAP_S`` = 0.1 s apart; a frame outside that is a UserError (no partial ground truth).

Poses (METHOD.md section 0): ``gt_poses[k] = T_cam0_camk``, the rectified left camera at frame k
in the rectified left camera frame of frame 0, metres; ``gt_poses[0] = I``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..config import read_text_file
from ..errors import UserError
from ..errors import shown as _shown
from ..geometry.quaternion import matrix_to_q, q_to_matrix, qcanon, qconj, qexp, qlog, qmul
from ..types import StereoCalib, frozen_array
from .frames import FrameSource, ImageFiles, read_gray
from .trajectory import read_kitti
from .calibration import (CalibrationFile, Rectifier, calib_from_projections, check_calibration,
                          kitti_calib_matrix,
                          read_calibration, read_euroc_sensor, read_kitti_calib_file,
                          stereo_rectify)

__all__ = ["Sequence", "open_sequence", "SOURCE_OPTIONS", "read_kitti_poses", "read_tum", "LAYOUTS",
           "IMAGE_EXTENSIONS", "KITTI_RATE_HZ", "GT_MATCH_TOL_S", "GT_MAX_GAP_S"]

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".bmp", ".tif", ".tiff")
#: ground-truth files the generic layout picks up from its folder, first found wins
GENERIC_GT_FILES = ("groundtruth_kitti.txt", "groundtruth_tum.txt")
KITTI_RATE_HZ = 10.0        # Hz, KITTI camera rate, used when a sequence has no times file
GT_MATCH_TOL_S = 1e-3       # s, nearest ground-truth sample accepted as is
GT_MAX_GAP_S = 0.1          # s, largest gap between two samples we interpolate across


@dataclass(frozen=True, eq=False)
class Sequence:
    """A rectified stereo sequence: its frames (files, a ROS bag or a video), calibration, times
    and ground truth.

    Attributes
    ----------
    name : str   sequence name (KITTI "06", the drive folder, the EuRoC folder, the bag's name, ...)
    layout : str   "kitti_odometry" | "kitti_raw" | "euroc" | "generic" | "rosbag1" |
        "rosbag2" | "video"
    root : Path   the folder or file the sequence was opened from (resolved)
    calib : StereoCalib   of the rectified pair that ``load`` returns (f, cx, cy px; baseline m)
    frames : FrameSource, length N   where the images come from (:mod:`emse3_cli.io.frames`)
    timestamps : array, shape (N,)   seconds (the dataset's own clock; see the module docstring)
    gt_poses : array, shape (N, 4, 4), or None   T_cam0_camk of the rectified left camera, metres,
        ``gt_poses[0] = I``
    calib_source : str   the file (or bag topics) the calibration came from
    rectifier : Rectifier or None   raw -> rectified maps (None if the images are rectified)
    gt_source : str or None   the file (or bag topic) the ground truth came from
    notes : tuple of str   one-line warnings about the input (e.g. unpaired frames of a bag)
    source_options : dict   how the frames were selected (bag topics, video layout), as given to
        :func:`open_sequence`, so that a resumed run opens the same frames
    """

    name: str
    layout: str
    root: Path
    calib: StereoCalib
    frames: FrameSource
    timestamps: np.ndarray
    gt_poses: np.ndarray | None
    calib_source: str
    rectifier: Rectifier | None = None
    gt_source: str | None = None
    notes: tuple[str, ...] = ()
    source_options: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "timestamps", frozen_array(self.timestamps))
        n = len(self.frames)
        if self.timestamps.shape != (n,):
            raise ValueError(f"Sequence: {n} frames and {self.timestamps.shape} timestamps must "
                             "agree")
        if self.gt_poses is not None:
            object.__setattr__(self, "gt_poses", frozen_array(self.gt_poses))
            if self.gt_poses.shape != (n, 4, 4):
                raise ValueError(f"Sequence: gt_poses must be ({n}, 4, 4), got {self.gt_poses.shape}")

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def left(self) -> tuple[Path, ...]:
        """The left image files (folder layouts only; a bag or a video has none)."""
        return self._files().left

    @property
    def right(self) -> tuple[Path, ...]:
        """The right image files (folder layouts only)."""
        return self._files().right

    def _files(self) -> ImageFiles:
        if not isinstance(self.frames, ImageFiles):
            raise AttributeError(f"{self.name}: a {self.layout} sequence has no image files")
        return self.frames

    @property
    def raw_size(self) -> tuple[int, int]:
        """(width, height) of the images as stored, px."""
        return self.rectifier.size if self.rectifier is not None else (self.calib.width,
                                                                       self.calib.height)

    def load(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame ``i`` as rectified gray images.

        Returns
        -------
        left, right : array, shape (height, width), uint8   rectified, size ``calib.width/height``

        Raises
        ------
        IndexError   i out of range
        UserError    an image is missing, unreadable or of the wrong size (names the file, or
            the bag and topic)
        """
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame {i} out of range for {self.name} ({n} frames)")
        i = i % n
        left, right = self.frames.read(i)
        for side, img in (("left", left), ("right", right)):
            _check_size(img, self.raw_size, self.frames.frame_name(i, side), self.calib_source)
        if self.rectifier is not None:
            left, right = self.rectifier.rectify(left, right)
        return left, right

    def close(self) -> None:
        """Close the files the frame source holds open (a bag, a video); reading reopens them."""
        self.frames.close()

    def __enter__(self) -> "Sequence":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _check_size(img: np.ndarray, size, where: str, calib_source: str) -> None:
    if (img.shape[1], img.shape[0]) != tuple(size):
        raise UserError(f"{where}: image is {img.shape[1]}x{img.shape[0]} but the calibration "
                        f"{calib_source} is for {size[0]}x{size[1]}; use the calibration of "
                        "this sequence")


def _read_gray(path: Path, size: tuple[int, int] | None = None, calib_source: str = "") -> np.ndarray:
    """An image file as gray uint8 (:func:`emse3_cli.io.frames.read_gray`), its size checked
    against ``size`` when given."""
    img = read_gray(path)
    if size is not None:
        _check_size(img, size, _shown(path), calib_source)
    return img


def _natural_key(p: Path) -> tuple:
    """Sort key of a frame's file name with its numbers compared as numbers: ``frame2`` before
    ``frame10`` and ``9.png`` before ``10.png`` (a plain string sort puts 10 before 9)."""
    import re
    parts = re.split(r"(\d+)", p.name)
    return tuple((0, int(t), "") if t.isdigit() else (1, 0, t) for t in parts if t)


def _list_images(folder: Path) -> list[Path]:
    """The frames of a camera folder in their natural order (numbers in names as numbers)."""
    if not folder.is_dir():
        raise UserError(f"{folder}: image folder not found")
    files = sorted((p for p in folder.iterdir()
                    if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS), key=_natural_key)
    if not files:
        raise UserError(f"{folder}: no images ({', '.join(e[1:] for e in IMAGE_EXTENSIONS)}) "
                        "found; point to a folder with the frames")
    return files


def _pair_by_name(left_dir: Path, right_dir: Path) -> tuple[list[Path], list[Path]]:
    """Left/right images paired by file name; every name must appear in both folders."""
    left, right = _list_images(left_dir), _list_images(right_dir)
    ln, rn = {p.name for p in left}, {p.name for p in right}
    if ln != rn:
        only_l, only_r = sorted(ln - rn), sorted(rn - ln)
        first = (f"{left_dir / only_l[0]} has no partner in {right_dir}" if only_l
                 else f"{right_dir / only_r[0]} has no partner in {left_dir}")
        raise UserError(f"{left_dir}: {len(left)} left and {len(right)} right images do not pair "
                        f"up by name ({first}); give both cameras the same frames")
    return left, [right_dir / p.name for p in left]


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


def _relative(T: np.ndarray) -> np.ndarray:
    """Poses (N, 4, 4) relative to the first: ``inv(T[0]) @ T``."""
    return np.einsum("ij,njk->nik", np.linalg.inv(T[0]), T)


# --------------------------------------------------------------------------------------------
# Ground-truth files
# --------------------------------------------------------------------------------------------

def _loadtxt(path: Path, **kw) -> np.ndarray:
    """``np.loadtxt`` without its "input contained no data" warning (an empty file is an empty
    array, which the caller refuses with a message of its own)."""
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return np.loadtxt(path, **kw)


def read_kitti_poses(path: str | Path) -> np.ndarray:
    """KITTI ground-truth pose file: one row-major 3x4 [R | t] a line -> (M, 4, 4), metres
    (:func:`emse3_cli.io.trajectory.read_kitti`: finite numbers, orthonormal rotations)."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{_shown(p)}: ground-truth file not found")
    return read_kitti(p)


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """TUM trajectory ``t tx ty tz qx qy qz qw`` -> times (M,) s, poses (M, 4, 4), sorted by time."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: ground-truth file not found")
    try:
        a = _loadtxt(p, comments="#", ndmin=2, delimiter=None)
    except ValueError:
        raise UserError(f"{p}: not a TUM trajectory (t tx ty tz qx qy qz qw a line)") from None
    if a.shape[1] != 8 or a.shape[0] == 0:
        raise UserError(f"{p}: not a TUM trajectory (8 numbers a line, got {a.shape[1]})")
    bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
    if bad.size:
        raise UserError(f"{_shown(p)}: data line {bad[0] + 1} holds NaN or inf ({bad.size} lines do; "
                        "fix or regenerate the ground truth)")
    norm = np.linalg.norm(a[:, 4:8], axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > 1e-2)
    if bad.size:
        raise UserError(f"{_shown(p)}: data line {bad[0] + 1} has a quaternion of norm "
                        f"{norm[bad[0]]:.3g}, not a rotation ({bad.size} lines; qx qy qz qw must be "
                        "a unit quaternion)")
    a = a[np.argsort(a[:, 0], kind="stable")]
    q = a[:, [7, 4, 5, 6]]
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    T = np.tile(np.eye(4), (a.shape[0], 1, 1))
    T[:, :3, :3] = q_to_matrix(q)
    T[:, :3, 3] = a[:, 1:4]
    return a[:, 0], T


def _associate(t_frames: np.ndarray, t_gt: np.ndarray, T_gt: np.ndarray, where: str) -> np.ndarray:
    """Ground-truth poses at the frame times: nearest within GT_MATCH_TOL_S, else interpolated
    between neighbours at most GT_MAX_GAP_S apart; (N, 4, 4)."""
    m = len(t_gt)
    j = np.clip(np.searchsorted(t_gt, t_frames), 1, max(m - 1, 1))
    i0 = np.clip(j - 1, 0, m - 1)
    i1 = np.clip(j, 0, m - 1)
    d0, d1 = np.abs(t_frames - t_gt[i0]), np.abs(t_gt[i1] - t_frames)
    nearest = np.where(d0 <= d1, i0, i1)
    exact = np.minimum(d0, d1) <= GT_MATCH_TOL_S
    inside = (t_gt[i0] <= t_frames) & (t_frames <= t_gt[i1]) & (t_gt[i1] - t_gt[i0] <= GT_MAX_GAP_S)
    ok = exact | inside
    if not ok.all():
        bad = np.flatnonzero(~ok)
        raise UserError(f"{where}: {bad.size} of {len(t_frames)} frames have no ground truth "
                        f"(first frame {bad[0]} at t={t_frames[bad[0]]:.6f} s, samples cover "
                        f"{t_gt[0]:.3f}..{t_gt[-1]:.3f} s); give a ground truth that covers "
                        "the sequence, or pass gt_path")
    out = T_gt[nearest].copy()
    interp = ~exact
    if interp.any():
        a, b = i0[interp], i1[interp]
        s = ((t_frames[interp] - t_gt[a]) / np.maximum(t_gt[b] - t_gt[a], 1e-300))[:, None]
        qa, qb = matrix_to_q(T_gt[a, :3, :3]), matrix_to_q(T_gt[b, :3, :3])
        rel = qcanon(qmul(qconj(qa), qb))
        q = qmul(qa, qexp(s * qlog(rel)))
        out[interp, :3, :3] = q_to_matrix(q)
        out[interp, :3, 3] = (1 - s) * T_gt[a, :3, 3] + s * T_gt[b, :3, 3]
    return out


def _gt_from_file(path: Path, frames: np.ndarray, times: np.ndarray,
                  T_pose_cam: np.ndarray) -> np.ndarray:
    """Ground truth of the rectified left camera from a KITTI or TUM file.

    KITTI files (12 columns) are indexed by ``frames`` (frame numbers); TUM files (8 columns) are
    associated by ``times``. Each pose is right-multiplied by ``T_pose_cam`` (the rectified left
    camera in the frame the file describes), then made relative to frame 0.
    """
    if not path.is_file():
        raise UserError(f"{path}: ground-truth file not found")
    first = next((ln for ln in path.read_text(errors="replace").splitlines()
                  if ln.strip() and not ln.lstrip().startswith("#")), "")
    ncol = len(first.split())
    if ncol == 12:
        T = read_kitti_poses(path)
        if frames.max() >= len(T):
            raise UserError(f"{path}: has {len(T)} poses but the sequence has frame "
                            f"{int(frames.max())}; use the ground truth of this sequence")
        T = T[frames]
    elif ncol == 8:
        t_gt, T_gt = read_tum(path)
        T = _associate(times, t_gt, T_gt, str(path))
    else:
        raise UserError(f"{path}: ground truth must be KITTI (12 numbers a line) or TUM "
                        f"(t tx ty tz qx qy qz qw), got {ncol} columns")
    return _relative(T @ T_pose_cam)


# --------------------------------------------------------------------------------------------
# Layouts
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Found:
    """What a layout reader found, before the overrides of open_sequence."""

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


def _check_times(ts: np.ndarray, where) -> None:
    """UserError naming ``where`` unless the frames' times are finite and strictly increasing."""
    bad = np.flatnonzero(~np.isfinite(ts))
    if bad.size:
        raise UserError(f"{_shown(where)}: the time of frame {bad[0]} is {ts[bad[0]]} (every time "
                        "must be a finite number of seconds; fix or delete the file)")
    back = np.flatnonzero(np.diff(ts) <= 0)
    if back.size:
        i = back[0]
        raise UserError(f"{_shown(where)}: times must increase from frame to frame, but frame "
                        f"{i + 1} is at {ts[i + 1]:.9g} s after frame {i} at {ts[i]:.9g} s "
                        f"({back.size} such steps; fix or delete the file)")


def _kitti_odometry(p: Path) -> _Found:
    left, right = _pair_by_name(p / "image_0", p / "image_1")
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
        _check_times(ts, tpath)
    gt = p.parent.parent / "poses" / f"{p.name}.txt"
    gt_path = gt if p.parent.name == "sequences" and gt.is_file() else None
    return _Found(p.name, p, cal, left, right, frames, ts, gt_path, np.eye(4), KITTI_RATE_HZ)


def _kitti_raw(p: Path) -> _Found:
    left, right = _pair_by_name(p / "image_00" / "data", p / "image_01" / "data")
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
        _check_times(ts, tpath)
    return _Found(p.name, p, cal, left, right, frames, ts, None, np.eye(4), KITTI_RATE_HZ)


def _read_euroc_list(cam: Path) -> dict[int, Path]:
    """{timestamp ns: image path} of one EuRoC camera: data.csv rows whose file exists on disk
    (all files of data/ when there is no data.csv)."""
    data = cam / "data"
    if not data.is_dir():
        raise UserError(f"{data}: image folder not found; an EuRoC camera needs data/<ns>.png")
    on_disk = {p.name for p in data.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS}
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
    return out


def _euroc_mav0(p: Path) -> Path:
    return p / "mav0" if (p / "mav0").is_dir() else p


def _euroc(p: Path) -> _Found:
    mav0 = _euroc_mav0(p)
    seq_dir = mav0.parent if mav0.name == "mav0" else mav0
    c0, c1 = mav0 / "cam0", mav0 / "cam1"
    l0, l1 = _read_euroc_list(c0), _read_euroc_list(c1)
    both = sorted(set(l0) & set(l1))
    if not both:
        raise UserError(f"{mav0}: no frame has an image in both cam0 and cam1 "
                        f"({len(l0)} and {len(l1)} images); check the data folders")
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
                  np.array(s0.T_BS))


def _generic(p: Path) -> _Found:
    left, right = _pair_by_name(p / "left", p / "right")
    cpath = p / "calib.yaml"
    cal = read_calibration(cpath) if cpath.is_file() else None
    gt = next((p / n for n in GENERIC_GT_FILES if (p / n).is_file()), None)
    return _Found(p.name, p, cal, left, right, np.arange(len(left)), None, gt, np.eye(4))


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

_EXPECTED = ("KITTI odometry sequences/XX/{image_0,image_1,calib.txt}; KITTI raw "
             "<drive>_sync/{image_00,image_01}/data; EuRoC <seq>/mav0/{cam0,cam1}; "
             "or generic {left,right}/ + calib.yaml")

_CALIB_HINT = {
    "kitti_odometry": "calib.txt with P0:/P1: lines in the sequence folder",
    "kitti_raw": "calib_cam_to_cam.txt in the date folder above the drive",
    "euroc": "sensor.yaml in cam0 and cam1",
    "generic": "calib.yaml in the folder",
}


#: options of the bag and video sources (open_sequence keywords -> the CLI option)
SOURCE_OPTIONS = {"left_topic": "--left-topic", "right_topic": "--right-topic",
                  "gt_topic": "--gt-topic", "stamp_tolerance_s": "--stamp-tolerance",
                  "stereo_layout": "--stereo-layout", "right_video": "--right-video"}
_BAG_OPTIONS = ("left_topic", "right_topic", "gt_topic", "stamp_tolerance_s")
_VIDEO_OPTIONS = ("stereo_layout", "right_video")


def open_sequence(path: str | Path, calib_path: str | Path | None = None,
                  gt_path: str | Path | None = None, **source) -> Sequence:
    """Open a stereo sequence: a folder (layout detected, see the module docstring), a ROS bag
    (:func:`emse3_cli.io.bags.open_bag`) or a stereo video (:func:`emse3_cli.io.video.open_video`).

    Parameters
    ----------
    path : str or Path   the sequence folder (KITTI ``sequences/XX``, a KITTI raw drive folder,
        an EuRoC sequence folder or its ``mav0``, or a folder with ``left/`` and ``right/``), a
        bag (``.bag``, ``.db3``, ``.mcap``, a ROS 2 bag folder) or a video file
    **source : the bag's ``left_topic``, ``right_topic``, ``gt_topic``, ``stamp_tolerance_s``;
        the video's ``stereo_layout`` ("side-by-side" | "top-bottom"), ``right_video``; None
        values are ignored
    calib_path : str or Path, optional   an emse3 calibration YAML that replaces the dataset's
        calibration (its size must match the images)
    gt_path : str or Path, optional   ground truth replacing or adding to the dataset's: KITTI
        format (12 numbers a line, line = frame number, camera poses) or TUM (associated by
        time; for EuRoC the body frame as in the dataset, otherwise the left camera)

    Returns
    -------
    Sequence

    Raises
    ------
    UserError   missing folder, unknown layout, missing or malformed calibration, mismatched
        left/right images, no images, unreadable first image, ground truth not covering the frames.
    """
    p = Path(path).expanduser()
    source = {k: v for k, v in source.items() if v is not None}
    unknown = sorted(set(source) - set(SOURCE_OPTIONS))
    if unknown:
        raise TypeError(f"open_sequence: unknown source option(s) {', '.join(unknown)}")
    from .bags import is_bag
    from .video import is_video
    kind = "bag" if is_bag(p) else "video" if (is_video(p) or "stereo_layout" in source
                                                or "right_video" in source) else "folder"
    allowed = {"bag": _BAG_OPTIONS, "video": _VIDEO_OPTIONS, "folder": ()}[kind]
    wrong = [SOURCE_OPTIONS[k] for k in source if k not in allowed]
    if wrong:
        what = {"bag": "a bag", "video": "a video", "folder": "a folder"}[kind]
        raise UserError(f"{_shown(p)}: {', '.join(wrong)} {'does' if len(wrong) == 1 else 'do'} "
                        f"not apply to {what} (bag options: --left-topic, --right-topic, "
                        "--gt-topic, --stamp-tolerance; video options: --stereo-layout, "
                        "--right-video); drop it")
    if kind == "bag":
        from .bags import open_bag
        return open_bag(p, calib_path, gt_path, **source)
    if kind == "video":
        from .video import open_video
        return open_video(p, calib_path, gt_path, **source)
    if not p.is_dir():
        raise UserError(f"{p}: sequence folder not found; pass an existing folder ({_EXPECTED}), "
                        "a ROS bag (.bag, .db3, .mcap) or a video with --stereo-layout")
    p = p.resolve()
    layout = next((name for name, (detect, _) in LAYOUTS.items() if detect(p)), None)
    if layout is None:
        raise UserError(f"{p}: no known stereo layout; expected {_EXPECTED}")
    found = LAYOUTS[layout][1](p)
    cal = read_calibration(calib_path) if calib_path is not None else found.cal
    if cal is None:
        raise UserError(f"{p}: calibration missing; expected {_CALIB_HINT[layout]}, "
                        "or pass an emse3 calibration YAML (configs/calib_*.yaml) as calib_path")
    check_calibration(cal.calib, cal.source)
    _read_gray(found.left[0], cal.raw_size, cal.source)
    if found.timestamps is not None:
        ts = np.asarray(found.timestamps, float)
        _check_times(ts, found.root)
    else:
        rate = cal.rate_hz or found.rate_hz or 1.0
        ts = found.frames / rate
    gt_file = Path(gt_path).expanduser() if gt_path is not None else found.gt_path
    gt = None
    if gt_file is not None:
        gt = _gt_from_file(gt_file, found.frames, ts,
                           found.T_gtpose_rawcam @ cal.T_rawleft_rectleft)
    return Sequence(name=found.name, layout=layout, root=found.root, calib=cal.calib,
                    frames=ImageFiles(found.left, found.right), timestamps=ts,
                    gt_poses=gt, calib_source=cal.source, rectifier=cal.rectifier,
                    gt_source=str(gt_file) if gt_file is not None else None)

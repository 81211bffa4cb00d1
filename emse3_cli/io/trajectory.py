"""Trajectory files: KITTI odometry poses and TUM RGB-D trajectories, one reader per format.

The same reader serves ``emse3 eval`` and ground truth (``emse3 run --gt``, the KITTI
``poses/XX.txt``, EuRoC's ``groundtruth_*.txt``; :mod:`emse3_cli.io.groundtruth`), so a file reads
the same way everywhere. :data:`READERS` and :data:`WRITERS` list them by format name.

Both formats hold ``T_world_cam``: pose k maps points of the camera frame at frame k into the
world frame (METHOD.md section 0; for our own output the world frame is the camera frame at
frame 0). Translations in metres, timestamps in seconds.

- KITTI: one line per frame, the 12 numbers of the row-major 3x4 matrix ``[R | t]``, single
  spaces, no header (the devkit and ``evo_ape kitti`` read it unchanged).
- TUM: ``timestamp tx ty tz qx qy qz qw`` per line (quaternion stored x, y, z, w, Hamilton, unit,
  written with w >= 0), ``#`` comment lines allowed (we write a header describing the format).
  A quaternion must be unit within :data:`QUATERNION_NORM_TOL` (the rounding of printed digits),
  and is then normalised; one further off is refused (it is not a rotation, and dividing it by
  its norm would hide a broken file). Poses are returned in file order.

Both: blank lines and ``#`` comments (whole lines, or the rest of a line) are skipped; numbers
are separated by spaces, tabs or commas; every number must be finite.

Readers and writers take a path (``str`` / ``os.PathLike``) or an open text file handle, so tests
can round-trip through ``io.StringIO``. Any input gives poses or a one-line ``UserError`` naming
the file and the line (and what to do).
"""
from __future__ import annotations

import os
from contextlib import contextmanager
from typing import IO, Callable, Iterator, Union

import numpy as np

from ..errors import UserError
from ..geometry import quaternion as Q

__all__ = ["read_kitti", "write_kitti", "read_tum", "write_tum", "count_columns", "READERS",
           "WRITERS", "TUM_HEADER", "ORTHONORMAL_TOL", "QUATERNION_NORM_TOL",
           "unit_quaternions", "check_quaternion_norms"]

PathOrFile = Union[str, "os.PathLike[str]", IO[str]]

#: Header written at the top of TUM files by default (each line gets a leading ``# ``).
TUM_HEADER = (
    "TUM trajectory: timestamp tx ty tz qx qy qz qw\n"
    "T_world_cam: pose k maps camera-frame points at time k into the world frame "
    "(camera x right, y down, z forward)\n"
    "timestamp in seconds; translation t_world_cam in metres; unit quaternion (x, y, z, w) "
    "of R_world_cam, Hamilton, w >= 0"
)

_FMT = "%.9e"


def _name(src: PathOrFile) -> str:
    if isinstance(src, (str, os.PathLike)):
        return os.fspath(src)
    return str(getattr(src, "name", "<stream>"))


@contextmanager
def _open(src: PathOrFile, mode: str) -> Iterator[IO[str]]:
    if hasattr(src, "read" if mode == "r" else "write"):
        yield src  # a handle: the caller owns it, never close it
        return
    path = os.fspath(src)
    try:
        f = open(path, mode, encoding="utf-8", newline="\n" if mode == "w" else None)
    except FileNotFoundError:
        raise UserError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise UserError(f"{path}: is a directory, expected a trajectory file") from None
    except OSError as e:
        raise UserError(f"{path}: cannot open ({e.strerror})") from None
    with f:
        yield f


def _fields(line: str) -> list[str]:
    """The values of one line: the text before any ``#``, split at spaces, tabs and commas."""
    return line.split("#", 1)[0].replace(",", " ").split()


def count_columns(src: PathOrFile) -> int:
    """Number of values on the first line that holds any (0 for none): 12 for a KITTI file, 8
    for a TUM one. A missing file or one that is not text raises ``UserError``."""
    with _open(src, "r") as f:
        try:
            for line in f:
                parts = _fields(line)
                if parts:
                    return len(parts)
        except UnicodeDecodeError:
            raise UserError(f"{_name(src)}: not a text file (expected a KITTI or TUM "
                            "trajectory)") from None
    return 0


def _read_rows(src: PathOrFile, ncols: int, fmt: str) -> tuple[np.ndarray, list[int]]:
    """Numbers of every non-blank, non-comment line, (N, ncols), and their 1-based line numbers."""
    name = _name(src)
    rows: list[list[float]] = []
    lines: list[int] = []
    with _open(src, "r") as f:
        try:
            for lineno, line in enumerate(f, start=1):
                parts = _fields(line)
                if not parts:
                    continue
                s = line.strip()
                if len(parts) != ncols:
                    raise UserError(f"{name}, line {lineno}: expected {ncols} numbers ({fmt}), "
                                    f"found {len(parts)}")
                try:
                    vals = [float(p) for p in parts]
                except ValueError:
                    raise UserError(f"{name}, line {lineno}: not a number in {s[:60]!r} "
                                    f"(expected {fmt})") from None
                if not all(np.isfinite(vals)):
                    raise UserError(f"{name}, line {lineno}: NaN or infinite value")
                rows.append(vals)
                lines.append(lineno)
        except UnicodeDecodeError:
            raise UserError(f"{name}: not a text file (expected {fmt})") from None
    if not rows:
        raise UserError(f"{name}: no poses found (expected lines of {fmt})")
    return np.array(rows, dtype=float), lines


def read_kitti(src: PathOrFile) -> np.ndarray:
    """Read a KITTI odometry pose file.

    Parameters
    ----------
    src : path or text file handle
        12 numbers a line (row-major 3x4 ``[R | t]`` of ``T_world_cam``, metres); blank lines and
        ``#`` lines are skipped.

    Returns
    -------
    poses : array, shape (N, 4, 4)
        ``T_world_cam`` for every line, bottom row ``[0, 0, 0, 1]``.

    Raises
    ------
    UserError
        Missing file, no poses, a line without exactly 12 finite numbers, or a rotation that is
        not orthonormal (:func:`check_rotations`; names file and line).
    """
    rows, lines = _read_rows(src, 12, "KITTI: 12 numbers, row-major 3x4 [R|t]")
    poses = np.zeros((rows.shape[0], 4, 4))
    poses[:, :3, :] = rows.reshape(-1, 3, 4)
    poses[:, 3, 3] = 1.0
    check_rotations(poses, _name(src), lines)
    return poses


#: largest |R R^T - I| (any entry) accepted in a file's rotation (files print 6-9 digits)
ORTHONORMAL_TOL = 1e-3


def check_rotations(poses: np.ndarray, name: str, lines: list[int] | None = None) -> None:
    """UserError naming the file and line when a pose's rotation is not orthonormal with det +1.

    Parameters
    ----------
    poses : array, shape (N, 4, 4)
    name : the file, for the message
    lines : 1-based line number of each pose in the file (default: pose index + 1)
    """
    R = poses[:, :3, :3]
    with np.errstate(over="ignore", invalid="ignore"):     # 1e200 in a file: inf/nan, refused
        err = np.abs(np.einsum("nij,nkj->nik", R, R) - np.eye(3)).max(axis=(1, 2))
        det = np.linalg.det(R)
    bad = np.flatnonzero(~(err <= ORTHONORMAL_TOL) | ~(det > 0))
    if bad.size:
        i = bad[0]
        line = lines[i] if lines is not None else i + 1
        raise UserError(f"{name}, line {line}: the rotation of pose {i} is not orthonormal "
                        f"(|R R^T - I| = {err[i]:.2g}, det {det[i]:.3g}; {bad.size} poses are; is "
                        "it a KITTI pose file, 12 numbers of a row-major 3x4 [R|t]?)")


def _check_poses(poses, what: str) -> np.ndarray:
    T = np.asarray(poses, dtype=float)
    if T.ndim != 3 or T.shape[1:] not in ((4, 4), (3, 4)):
        raise ValueError(f"{what}: expected poses of shape (N, 4, 4) or (N, 3, 4), got {T.shape}")
    return T


def write_kitti(dst: PathOrFile, poses) -> None:
    """Write poses as a KITTI odometry pose file (no header, single spaces, ``%.9e``).

    Parameters
    ----------
    dst : path or text file handle
        Output; a path is created or overwritten.
    poses : array, shape (N, 4, 4) or (N, 3, 4)
        ``T_world_cam``, metres.
    """
    T = _check_poses(poses, "write_kitti")
    rows = T[:, :3, :].reshape(-1, 12)
    with _open(dst, "w") as f:
        np.savetxt(f, rows, fmt=_FMT, delimiter=" ")


#: largest |norm(q) - 1| of a file's quaternion that is accepted (and normalised away): files
#: print 6-9 digits, a hand-written ``0.7071`` is 1e-4 off
QUATERNION_NORM_TOL = 1e-2


def check_quaternion_norms(norm: np.ndarray, where: Callable[[int], str]) -> None:
    """UserError naming the first quaternion whose norm is off 1 by more than
    :data:`QUATERNION_NORM_TOL`, with the fix.

    Parameters
    ----------
    norm : array, shape (N,)   the norms of the quaternions as stored
    where : function   index -> where quaternion i came from, for the message ("FILE, line 7")
    """
    bad = np.flatnonzero(~(np.abs(norm - 1.0) <= QUATERNION_NORM_TOL))
    if bad.size:
        i = bad[0]
        more = f"; {bad.size} are" if bad.size > 1 else ""
        raise UserError(f"{where(i)}: the quaternion qx qy qz qw has norm {norm[i]:.3g}, not 1 "
                        f"(not a rotation{more}); write unit quaternions (divide qx qy qz qw by "
                        "their norm) or regenerate the file")


def unit_quaternions(q_wxyz: np.ndarray, where: Callable[[int], str]) -> np.ndarray:
    """Quaternions divided by their norm, after :func:`check_quaternion_norms`.

    Parameters
    ----------
    q_wxyz : array, shape (N, 4)   (w, x, y, z), finite
    where : function   index -> where quaternion i came from, for the message ("FILE, line 7")

    Returns
    -------
    array, shape (N, 4)   unit quaternions (w, x, y, z)
    """
    with np.errstate(over="ignore"):        # 1e200 in a file: norm inf, refused
        norm = np.linalg.norm(q_wxyz, axis=1)
    check_quaternion_norms(norm, where)
    return q_wxyz / np.linalg.norm(q_wxyz, axis=1, keepdims=True)


def read_tum(src: PathOrFile) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory file.

    Parameters
    ----------
    src : path or text file handle
        Lines ``timestamp tx ty tz qx qy qz qw``; ``#`` comments and blank lines are skipped.
        Each quaternion must be unit within :data:`QUATERNION_NORM_TOL`; it is normalised.

    Returns
    -------
    timestamps : array, shape (N,)
        Seconds, in file order.
    poses : array, shape (N, 4, 4)
        ``T_world_cam``, metres.

    Raises
    ------
    UserError
        Missing file, no poses, a line without exactly 8 finite numbers, or a quaternion that is
        not unit (names file and line).
    """
    name = _name(src)
    rows, lines = _read_rows(src, 8, "TUM: timestamp tx ty tz qx qy qz qw")
    q = unit_quaternions(rows[:, [7, 4, 5, 6]], lambda i: f"{name}, line {lines[i]}")
    poses = np.tile(np.eye(4), (rows.shape[0], 1, 1))
    poses[:, :3, :3] = Q.q_to_matrix(q)
    poses[:, :3, 3] = rows[:, 1:4]
    return rows[:, 0].copy(), poses


def write_tum(dst: PathOrFile, timestamps, poses, header: str | None = TUM_HEADER) -> None:
    """Write a TUM trajectory file: ``timestamp tx ty tz qx qy qz qw`` per line.

    Parameters
    ----------
    dst : path or text file handle
        Output; a path is created or overwritten.
    timestamps : array, shape (N,)
        Seconds.
    poses : array, shape (N, 4, 4) or (N, 3, 4)
        ``T_world_cam``, metres; rotations are converted to unit quaternions with w >= 0
        (nearest rotation if not exactly orthonormal).
    header : str or None
        Comment written first, each of its lines prefixed with ``# `` (default: ``TUM_HEADER``,
        the format and frame convention). None writes no header.
    """
    T = _check_poses(poses, "write_tum")
    t = np.asarray(timestamps, dtype=float).reshape(-1)
    if t.shape[0] != T.shape[0]:
        raise ValueError(f"write_tum: {t.shape[0]} timestamps for {T.shape[0]} poses")
    q = Q.matrix_to_q(T[:, :3, :3])  # (w, x, y, z), w >= 0
    rows = np.column_stack([t, T[:, :3, 3], q[:, 1:4], q[:, 0]])
    with _open(dst, "w") as f:
        if header:
            for line in header.splitlines():
                f.write(f"# {line}".rstrip() + "\n")
        # timestamps get fixed-point digits (microseconds survive at 1e9 s epochs)
        np.savetxt(f, rows, fmt=["%.9f"] + [_FMT] * 7, delimiter=" ")


#: format name -> reader (path or text handle -> poses; TUM: (timestamps, poses))
READERS: dict[str, Callable] = {"kitti": read_kitti, "tum": read_tum}
#: format name -> writer (``write_kitti(dst, poses)``, ``write_tum(dst, timestamps, poses)``)
WRITERS: dict[str, Callable] = {"kitti": write_kitti, "tum": write_tum}

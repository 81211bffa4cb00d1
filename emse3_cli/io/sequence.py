"""The stereo sequence every reader returns (:class:`Sequence`), and the checks they share.

A :class:`Sequence` is what :func:`emse3_cli.io.open.open_sequence` gives for a folder
(:mod:`emse3_cli.io.folders`: KITTI odometry, KITTI raw, EuRoC, generic left/right), a ROS bag
(:mod:`emse3_cli.io.bags`) or a stereo video (:mod:`emse3_cli.io.video`): its frames (a
:class:`~emse3_cli.io.frames.FrameSource`), the calibration of the *rectified* pair, timestamps
and (when available) ground-truth poses of the rectified left camera
(:mod:`emse3_cli.io.groundtruth`). ``Sequence.load(i)`` reads frame i as rectified gray uint8
images.

Poses (METHOD.md section 0): ``gt_poses[k] = T_cam0_camk``, the rectified left camera at frame k
in the rectified left camera frame of frame 0, metres; ``gt_poses[0] = I``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import FrameUnreadable, UserError
from ..errors import shown as _shown
from ..types import StereoCalib, frozen_array
from .frames import FrameSource, ImageFiles

if TYPE_CHECKING:                   # (calibration imports cv2; a Sequence needs no cv2 to exist)
    from .calibration import Rectifier

__all__ = ["Sequence", "check_size", "check_times"]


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
    timestamps : array, shape (N,)   seconds (the dataset's own clock; see each reader)
    gt_poses : array, shape (N, 4, 4), or None   T_cam0_camk of the rectified left camera, metres,
        ``gt_poses[0] = I``
    calib_source : str   the file (or bag topics) the calibration came from
    rectifier : Rectifier or None   raw -> rectified maps (None if the images are rectified)
    gt_source : str or None   the file (or bag topic) the ground truth came from
    notes : tuple of str   one-line warnings about the input (e.g. unpaired frames of a bag)
    source_options : dict   how the frames were selected (bag topics, video layout), as given to
        :func:`~emse3_cli.io.open.open_sequence`, so that a resumed run opens the same frames
    skipped_files : tuple of str   files of the image folders that are not frames and were
        skipped: operating-system and editor files (names starting with ``.``, AppleDouble
        ``._*`` included, ``Thumbs.db``, ``desktop.ini``), relative to ``root``, in the order
        found (:data:`emse3_cli.io.folders.OS_FILES`); empty for bags and videos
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
    skipped_files: tuple[str, ...] = ()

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
        FrameUnreadable   (a UserError) an image is missing, unreadable or of the wrong size
            (names the file, or the bag and topic)
        """
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame {i} out of range for {self.name} ({n} frames)")
        i = i % n
        left, right = self.frames.read(i)
        for side, img in (("left", left), ("right", right)):
            check_size(img, self.raw_size, self.frames.frame_name(i, side), self.calib_source)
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


def check_size(img: np.ndarray, size, where: str, calib_source: str) -> None:
    """UserError naming ``where`` unless the image (H, W) is ``size`` (width, height) px, the size
    the calibration ``calib_source`` is for."""
    if (img.shape[1], img.shape[0]) != tuple(size):
        raise FrameUnreadable(f"{where}: image is {img.shape[1]}x{img.shape[0]} but the calibration "
                              f"{calib_source} is for {size[0]}x{size[1]}; use the calibration "
                              "of this sequence")


def check_times(ts: np.ndarray, where) -> None:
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

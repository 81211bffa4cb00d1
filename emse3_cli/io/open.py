"""Opening any stereo sequence: :func:`open_sequence` takes a folder (its layout detected,
:mod:`emse3_cli.io.folders`), a ROS bag (:mod:`emse3_cli.io.bags`) or a stereo video
(:mod:`emse3_cli.io.video`) and returns a :class:`~emse3_cli.io.sequence.Sequence`.
"""
from __future__ import annotations

from pathlib import Path

from ..errors import UserError
from ..errors import shown as _shown
from .bags.open import open_bag
from .bags.reader import is_bag
from .folders import EXPECTED, open_folder
from .sequence import Sequence
from .video import is_video, open_video

__all__ = ["open_sequence", "SOURCE_OPTIONS"]

#: options of the bag and video sources (open_sequence keywords -> the CLI option)
SOURCE_OPTIONS = {"left_topic": "--left-topic", "right_topic": "--right-topic",
                  "gt_topic": "--gt-topic", "stamp_tolerance_s": "--stamp-tolerance",
                  "stereo_layout": "--stereo-layout", "right_video": "--right-video"}
_BAG_OPTIONS = ("left_topic", "right_topic", "gt_topic", "stamp_tolerance_s")
_VIDEO_OPTIONS = ("stereo_layout", "right_video")


def open_sequence(path: str | Path, calib_path: str | Path | None = None,
                  gt_path: str | Path | None = None, **source) -> Sequence:
    """Open a stereo sequence: a folder (layout detected, :func:`emse3_cli.io.folders.open_folder`),
    a ROS bag (:func:`emse3_cli.io.bags.open.open_bag`) or a stereo video
    (:func:`emse3_cli.io.video.open_video`).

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
        left/right images, no images, unreadable first image, ground truth not covering the
        frames; for bags and videos see their readers.
    """
    p = Path(path).expanduser()
    source = {k: v for k, v in source.items() if v is not None}
    unknown = sorted(set(source) - set(SOURCE_OPTIONS))
    if unknown:
        raise TypeError(f"open_sequence: unknown source option(s) {', '.join(unknown)}")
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
        return open_bag(p, calib_path, gt_path, **source)
    if kind == "video":
        return open_video(p, calib_path, gt_path, **source)
    if not p.is_dir():
        raise UserError(f"{p}: sequence folder not found; pass an existing folder ({EXPECTED}), "
                        "a ROS bag (.bag, .db3, .mcap) or a video with --stereo-layout")
    return open_folder(p, calib_path, gt_path)

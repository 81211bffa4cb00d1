"""Frame sources: where a sequence's stereo images come from (files, a ROS bag, a video).

A :class:`FrameSource` hands out frame ``i`` of a sequence as the two gray uint8 images *as
stored* (raw, before any rectification, which :class:`~emse3_cli.io.sequence.Sequence` applies)
and names it for messages. :class:`ImageFiles` is the folder layouts' source (one image file per
camera and frame); :mod:`emse3_cli.io.bags` and :mod:`emse3_cli.io.video` add the others. A
source reads one frame at a time: nothing holds more than the frames in flight, so memory stays
flat in the sequence length.

Access is sequential in practice (the pipeline asks for 0, 1, 2, ... from one worker thread, a
resumed run from its next frame on); random access is allowed and may cost a seek.
"""
from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from ..errors import FrameUnreadable
from ..errors import shown as _shown

__all__ = ["FrameSource", "ImageFiles", "FrameRange", "read_gray", "truncated", "mono16_to_8"]


@runtime_checkable
class FrameSource(Protocol):
    """What a :class:`~emse3_cli.io.sequence.Sequence` reads its frames through.

    Attributes
    ----------
    kind : str   "files" | "rosbag" | "video"
    """

    kind: str

    def __len__(self) -> int:
        """Number of stereo frames."""

    def read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame ``i`` (0 <= i < len) as stored: left, right gray uint8 arrays (H, W)."""

    def frame_name(self, i: int, side: str = "left") -> str:
        """Where frame ``i`` of camera ``side`` ("left" | "right") lives, for messages (a file
        path, ``bag:topic#k``, ``video#k``)."""

    def close(self) -> None:
        """Release open files (a later ``read`` opens them again)."""


def read_gray(path: Path) -> np.ndarray:
    """An image file as gray uint8 (H, W). Read by numpy and decoded by OpenCV from memory:
    cv2.imread cannot take a path that is not UTF-8 (it crashes the process on one).

    A 16-bit image becomes 8-bit as OpenCV's ``IMREAD_GRAYSCALE`` makes it (see
    :func:`mono16_to_8`); colour becomes gray with OpenCV's weights.
    """
    import cv2
    if not path.is_file():
        raise FrameUnreadable(f"{_shown(path)}: image file missing; restore it or remove the "
                              "frame")
    buf = np.fromfile(path, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE) if buf.size and not truncated(buf) else None
    if img is None:
        raise FrameUnreadable(f"{_shown(path)}: unreadable image (corrupt or not an image); "
                              "replace the file")
    return img


_PNG, _IEND = b"\x89PNG\r\n\x1a\n", b"IEND\xaeB`\x82"


def truncated(buf: np.ndarray) -> bool:
    """True for the bytes (uint8 (n,)) of a PNG without its closing IEND chunk: a file cut short
    (an interrupted copy), on which libpng would print an error line of its own. (A JPEG cut
    short is not told: libjpeg decodes it, the missing rows grey, and may carry data after its
    end marker.)"""
    if buf[:8].tobytes() != _PNG:
        return False
    return _IEND not in buf[-1024:].tobytes() and _IEND not in buf.tobytes()


def mono16_to_8(img: np.ndarray) -> np.ndarray:
    """A 16-bit gray image (H, W) as uint8, exactly as ``cv2.imdecode(..., IMREAD_GRAYSCALE)``
    converts a 16-bit PNG: ``v >> 8`` (the high byte), so a mono16 bag and a folder of its
    16-bit PNGs give the same images."""
    return (np.asarray(img, np.uint16) >> 8).astype(np.uint8)


class ImageFiles:
    """Frames as image files, one per camera and frame (the folder layouts).

    Parameters
    ----------
    left, right : sequence of Path, equal length   the image files of frame 0, 1, ...
    """

    kind = "files"

    def __init__(self, left, right) -> None:
        self.left = tuple(Path(p) for p in left)
        self.right = tuple(Path(p) for p in right)
        if len(self.left) != len(self.right):
            raise ValueError(f"ImageFiles: {len(self.left)} left and {len(self.right)} right "
                             "images must agree")

    def __len__(self) -> int:
        return len(self.left)

    def read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        return read_gray(self.left[i]), read_gray(self.right[i])

    def frame_name(self, i: int, side: str = "left") -> str:
        return _shown((self.left if side == "left" else self.right)[i])

    def close(self) -> None:
        pass


class FrameRange:
    """Frames ``first .. stop - 1`` of another source, as a source of their own (the chunks of
    ``emse3 run --chunks``); frame ``i`` here is frame ``first + i`` there.

    Parameters
    ----------
    source : FrameSource
    first, stop : int   0 <= first < stop <= len(source)
    """

    def __init__(self, source, first: int, stop: int) -> None:
        if not 0 <= first < stop <= len(source):
            raise ValueError(f"FrameRange: {first}..{stop} outside 0..{len(source)}")
        self.source, self.first, self.stop = source, int(first), int(stop)
        self.kind = source.kind

    def __len__(self) -> int:
        return self.stop - self.first

    def _at(self, i: int) -> int:
        if not 0 <= i < len(self):
            raise IndexError(f"frame {i} outside 0..{len(self) - 1}")
        return self.first + i

    def read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        return self.source.read(self._at(i))

    def frame_name(self, i: int, side: str = "left") -> str:
        return self.source.frame_name(self._at(i), side)

    def close(self) -> None:
        self.source.close()

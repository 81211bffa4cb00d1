"""Stereo video as a sequence, read with OpenCV's ``VideoCapture``.

Two forms:

- one video holding both cameras in each frame, ``stereo_layout`` ``"side-by-side"`` (left camera
  in the left half) or ``"top-bottom"`` (left camera in the top half); the calibration describes
  one half;
- two synchronized videos, the left (``path``) and the right (``right_video``), frame k of one
  with frame k of the other (they must have the same number of frames).

A video carries no calibration: ``calib_path`` (an emse3 calibration YAML, rectified or
unrectified form) is required. Frame times are the container's presentation times of the
(left) video (``CAP_PROP_POS_MSEC``), seconds from its start; when the container gives none
(all zero), frame index / the container's frame rate. Frames are decoded to gray as OpenCV's
``COLOR_BGR2GRAY``. Ground truth from a file (``gt_path``: KITTI by frame, TUM by time from the
video's start).

Streaming: one pass at opening counts the frames and reads their times (decoding each once);
frames are then decoded one at a time, in order (a jump back reopens the file and skips ahead).
"""
from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from ..errors import FrameUnreadable, UserError
from ..errors import shown as _shown
from .groundtruth import gt_from_file
from .sequence import Sequence, check_times

__all__ = ["open_video", "is_video", "VideoFrames", "VIDEO_SUFFIXES", "STEREO_LAYOUTS"]

VIDEO_SUFFIXES = (".mkv", ".avi", ".mp4", ".mov", ".m4v", ".webm", ".mpg", ".mpeg", ".ts",
                  ".wmv", ".flv", ".mjpeg", ".h264", ".h265")
STEREO_LAYOUTS = ("side-by-side", "top-bottom")


def is_video(path: Path) -> bool:
    """True for a file whose suffix is a video container's."""
    p = Path(path)
    return p.suffix.lower() in VIDEO_SUFFIXES and not p.is_dir()


def _open(path: Path):
    import cv2
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise UserError(f"{_shown(path)}: OpenCV cannot open the video (unknown container or "
                        "codec, or a damaged file); convert it, e.g. ffmpeg -i IN -c:v ffv1 "
                        "OUT.mkv")
    return cap


def _gray(img: np.ndarray) -> np.ndarray:
    import cv2
    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def _scan(path: Path) -> tuple[np.ndarray, tuple[int, int], float, int, tuple[int, ...]]:
    """(times (N,) s from the container, frame size (w, h), container fps, the frame count the
    container announces (0: none), the frames that do not decode) by reading every frame once.

    A frame whose grab fails (a damaged frame: OpenCV's grab consumes it and the next grab
    gives the next frame) is a frame of the video when a good frame follows it within the
    count the container announces; its time is filled in from its neighbours
    (:func:`_fill_times`). Failures at the end are the video's end (a damaged last frame
    cannot be told from it: the note of :func:`open_video` says when frames are missing)."""
    cap = _open(path)
    try:
        fps = float(cap.get(5) or 0.0)           # cv2.CAP_PROP_FPS
        announced = int(max(cap.get(7) or 0.0, 0.0))   # cv2.CAP_PROP_FRAME_COUNT
        times, size, pending, bad = [], None, 0, []
        while len(times) + pending < max(announced, 1) or not pending:
            ok = cap.grab()
            if ok and size is None:
                ok, img = cap.retrieve()
                if ok:
                    size = (img.shape[1], img.shape[0])
            if not ok:
                if announced == 0:
                    break
                pending += 1                     # damaged, or the end: told by what follows
                continue
            bad += range(len(times), len(times) + pending)
            times += [np.nan] * pending
            pending = 0
            times.append(cap.get(0) * 1e-3)      # cv2.CAP_PROP_POS_MSEC: this frame's time
    finally:
        cap.release()
    if size is None:
        raise UserError(f"{_shown(path)}: the video holds no frame OpenCV can decode; check "
                        "the file")
    return _fill_times(np.array(times, float)), size, fps, announced, tuple(bad)


def _fill_times(t: np.ndarray) -> np.ndarray:
    """Times (N,) s with the NaN of damaged frames filled in linearly from the good frames
    (extrapolated at the start by their median step)."""
    bad = np.isnan(t)
    if not bad.any():
        return t
    good = np.flatnonzero(~bad)
    step = float(np.median(np.diff(t[good]))) if len(good) > 1 else 0.0
    out = t.copy()
    for i in np.flatnonzero(bad):
        j = good[np.searchsorted(good, i)] if i < good[-1] else good[-1]
        k = good[np.searchsorted(good, i) - 1] if i > good[0] else None
        out[i] = (t[j] - (j - i) * step if k is None else
                  t[k] + (t[j] - t[k]) * (i - k) / (j - k))
    return out


class VideoFrames:
    """Stereo frames decoded from one video (split by ``layout``) or two (left, right).

    Parameters
    ----------
    left_path : Path   the video (or the left camera's)
    right_path : Path or None   the right camera's video (None: both in ``left_path``)
    layout : str or None   "side-by-side" | "top-bottom" for one video, None for two
    n : int   number of frames
    damaged : tuple of tuple of int   per video, the frames that do not decode (:func:`_scan`):
        each read of one raises FrameUnreadable, a seek grabs past them
    """

    kind = "video"

    def __init__(self, left_path: Path, right_path: Path | None, layout: str | None,
                 n: int, damaged: tuple = ()) -> None:
        self.paths = (Path(left_path),) + ((Path(right_path),) if right_path else ())
        self.layout = layout
        self.n = int(n)
        self.damaged = tuple(frozenset(d) for d in damaged) or tuple(frozenset()
                                                                     for _ in self.paths)
        self._lock = threading.Lock()
        self._caps: list = []
        self._next = -1

    def __len__(self) -> int:
        return self.n

    def frame_name(self, i: int, side: str = "left") -> str:
        p = self.paths[1] if side == "right" and len(self.paths) > 1 else self.paths[0]
        half = f" ({side} half)" if len(self.paths) == 1 else ""
        return f"{_shown(p)}: frame {i}{half}"

    def close(self) -> None:
        with self._lock:
            self._close()

    def _close(self) -> None:
        for c in self._caps:
            c.release()
        self._caps, self._next = [], -1

    def __getstate__(self):
        d = self.__dict__.copy()
        d.update(_lock=None, _caps=[], _next=-1)
        return d

    def __setstate__(self, d) -> None:
        self.__dict__.update(d)
        self._lock = threading.Lock()

    def _seek(self, i: int) -> None:
        self._close()
        self._caps = [_open(p) for p in self.paths]
        for k in range(i):
            for c, p, dam in zip(self._caps, self.paths, self.damaged):
                if not c.grab() and k not in dam:
                    raise UserError(f"{_shown(p)}: ends before frame {i} (the video changed "
                                    "since it was opened?); open it again")
        self._next = i

    def read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            if self._next != i or not self._caps:
                self._seek(i)
            imgs, bad = [], None
            for c, p, dam in zip(self._caps, self.paths, self.damaged):
                ok, img = c.read()          # every video steps on, so the next frame follows
                if not ok:
                    if i not in dam:        # not seen by the scan: the file changed
                        self._close()
                    bad = bad or p
                    continue
                imgs.append(_gray(img))
            self._next = i + 1 if self._caps else -1
            if bad is not None:
                raise FrameUnreadable(f"{_shown(bad)}: frame {i} does not decode (truncated "
                                      "or damaged video); check the file")
        if len(imgs) == 2:
            return imgs[0], imgs[1]
        img = imgs[0]
        h, w = img.shape
        if self.layout == "side-by-side":
            return img[:, :w // 2].copy(), img[:, w // 2:].copy()
        return img[:h // 2].copy(), img[h // 2:].copy()


def open_video(path: str | Path, calib_path=None, gt_path=None, *,
               stereo_layout: str | None = None, right_video: str | Path | None = None):
    """Open a stereo video as a :class:`~emse3_cli.io.sequence.Sequence` (module docstring).

    Parameters
    ----------
    path : str or Path   the video (both cameras), or the left camera's with ``right_video``
    calib_path : str or Path   emse3 calibration YAML of one camera's image (required)
    gt_path : str or Path, optional   ground truth (KITTI by frame, TUM by time from the start)
    stereo_layout : "side-by-side" | "top-bottom", optional   how one video holds both cameras
    right_video : str or Path, optional   the right camera's video

    Returns
    -------
    Sequence   layout "video"

    Raises
    ------
    UserError   missing or undecodable video, no or both of stereo_layout / right_video, an odd
        size for the layout, videos of different lengths or times, no calibration.
    """
    from .calibration import check_calibration, read_calibration
    p = Path(path).expanduser()
    if not p.is_file():
        raise UserError(f"{_shown(p)}: video file not found; pass an existing video")
    p = p.resolve()
    if stereo_layout is None and right_video is None:
        raise UserError(f"{_shown(p)}: a video needs --stereo-layout side-by-side|top-bottom (both "
                        "cameras in one frame) or --right-video FILE (the right camera's video)")
    if stereo_layout is not None and right_video is not None:
        raise UserError(f"{_shown(p)}: give --stereo-layout or --right-video, not both")
    if stereo_layout is not None and stereo_layout not in STEREO_LAYOUTS:
        raise UserError(f"--stereo-layout {stereo_layout!r}: give one of "
                        f"{', '.join(STEREO_LAYOUTS)}")
    rp = None
    if right_video is not None:
        rp = Path(right_video).expanduser()
        if not rp.is_file():
            raise UserError(f"{_shown(rp)}: right video file not found; pass an existing video")
        rp = rp.resolve()
    if calib_path is None:
        raise UserError(f"{_shown(p)}: a video carries no calibration; pass --calib with an emse3 "
                        "calibration YAML of one camera's image (configs/calib_*.yaml)")
    cal = read_calibration(calib_path)
    check_calibration(cal.calib, cal.source)
    times, size, fps, announced, bad = _scan(p)
    n = len(times)
    notes = []
    if announced > n:
        notes.append(f"{_shown(p)}: the container announces {announced} frames but {n} decode "
                     "(a truncated file?); the run uses those")
    damaged = [bad]
    if rp is not None:
        rtimes, rsize, _, _, rbad = _scan(rp)
        damaged.append(rbad)
        if len(rtimes) != n:
            raise UserError(f"{_shown(rp)}: {len(rtimes)} frames but the left video "
                            f"{_shown(p)} has {n}; give two videos of the same recording")
        if rsize != size:
            raise UserError(f"{_shown(rp)}: frames are {rsize[0]}x{rsize[1]} but the left video's "
                            f"are {size[0]}x{size[1]}; give the two cameras' videos")
        step = float(np.median(np.diff(times))) if n > 1 else 0.0
        off = np.abs(rtimes - times)
        if step > 0 and off.max() > 0.5 * step:
            k = int(np.argmax(off))
            notes.append(f"{_shown(rp)}: frame {k} is at {rtimes[k]:.3f} s, the left video's at "
                         f"{times[k]:.3f} s (more than half a frame apart); are the videos "
                         "synchronized? frames are paired by index")
        half = size
    else:
        w, h = size
        if stereo_layout == "side-by-side":
            if w % 2:
                raise UserError(f"{_shown(p)}: {w}x{h} frames cannot split side by side (odd "
                                "width); is the layout top-bottom?")
            half = (w // 2, h)
        else:
            if h % 2:
                raise UserError(f"{_shown(p)}: {w}x{h} frames cannot split top-bottom (odd "
                                "height); is the layout side-by-side?")
            half = (w, h // 2)
    raw_size = cal.raw_size
    if tuple(raw_size) != tuple(half):
        raise UserError(f"{_shown(p)}: each camera's image is {half[0]}x{half[1]} but the "
                        f"calibration {_shown(cal.source)} is for {raw_size[0]}x{raw_size[1]}; "
                        "use the calibration of one camera of this video")
    if n < 2:
        raise UserError(f"{_shown(p)}: {n} frame; a run needs at least 2")
    if not np.any(times[1:]) or np.any(np.diff(times) <= 0):
        rate = fps if fps > 0 else (cal.rate_hz or 1.0)
        notes.append(f"{_shown(p)}: the container gives no increasing frame times; frame "
                     f"index / {rate:g} Hz used")
        times = np.arange(n) / rate
    check_times(times, p)
    gt, gt_source = None, None
    if gt_path is not None:
        gt_file = Path(gt_path).expanduser()
        gt = gt_from_file(gt_file, np.arange(n), times, cal.T_rawleft_rectleft)
        gt_source = str(gt_file)
    for path, dam in zip((p, rp), damaged):
        if dam:
            notes.append(f"{_shown(path)}: frame{'s' if len(dam) > 1 else ''} "
                         f"{', '.join(map(str, dam[:10]))}{' ...' if len(dam) > 10 else ''} "
                         f"{'do' if len(dam) > 1 else 'does'} not decode (damaged video); "
                         "bridged in a run")
    frames = VideoFrames(p, rp, stereo_layout, n, tuple(damaged))
    return Sequence(name=p.stem, layout="video", root=p, calib=cal.calib, frames=frames,
                    timestamps=times, gt_poses=gt, calib_source=cal.source,
                    rectifier=cal.rectifier, gt_source=gt_source, notes=tuple(notes),
                    source_options={"stereo_layout": stereo_layout,
                                    "right_video": None if rp is None else str(rp)})

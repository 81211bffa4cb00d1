"""ROS 1 and ROS 2 bags as stereo sequences, read with ``rosbags`` (pure Python, no ROS needed).

:func:`open_bag` opens a ROS 1 ``.bag``, a ROS 2 bag folder (``metadata.yaml`` + storage files)
or a ROS 2 storage file on its own (``.db3`` sqlite3, ``.mcap``) and returns a
:class:`~emse3_cli.io.sequences.Sequence` whose frames stream from the bag (:class:`BagFrames`).

Topics
------
The left and right image topics (``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage``) are
``left_topic`` / ``right_topic`` when given. Otherwise they are detected when that is
unambiguous: the bag holds exactly two image topics, or exactly two that have a
``sensor_msgs/CameraInfo`` topic in their namespace (``<ns>/camera_info`` for ``<ns>/image_*``,
or ``<ns>/image/compressed``'s ``<ns>/camera_info``). Which is left: the name (``left`` /
``right``, ``cam0`` / ``cam1``, ``0`` / ``1``), else the CameraInfo (the right camera's
``P[0, 3] = -f * baseline < 0``). Anything else is a one-line error listing the image topics with
their message counts.

Calibration
-----------
From the two CameraInfo topics (the first message of each; a later message that differs is
reported) unless ``calib_path`` is given. The images are taken as *rectified* when the topic
name says so (``image_rect*``) or the CameraInfo has no distortion and ``R = I``: then ``P`` is
used directly (f, cx, cy from the left ``P``, ``baseline = -(P_r[0, 3] - P_l[0, 3]) / P_r[0, 0]``).
Otherwise they are *raw* and are rectified on the fly with the CameraInfo's own ``K``, ``D``,
``R``, ``P`` (``cv2.initUndistortRectifyMap``, as ROS image_proc does; ``plumb_bob`` /
``rational_polynomial``, or ``equidistant`` with OpenCV's fisheye model).

Pairing and time
----------------
Left and right messages pair by their header stamps: each left message with the right message
nearest in stamp, when each is the other's nearest and they differ by at most
``stamp_tolerance_s`` (default :data:`STAMP_TOLERANCE_S` = 5 ms). Unpaired messages are skipped
and reported in ``Sequence.notes``. Frame times are the left header stamps, seconds.

Encodings: ``mono8``, ``mono16`` (as OpenCV reads a 16-bit PNG: the high byte), ``bgr8``,
``rgb8``, ``bgra8``, ``rgba8`` (to gray with OpenCV's weights), and compressed JPEG / PNG (decoded
by OpenCV as the folder reader decodes files). Another encoding is a one-line error naming it.

Ground truth: a pose topic (``gt_topic``: ``geometry_msgs/PoseStamped``,
``PoseWithCovarianceStamped``, ``TransformStamped``, ``nav_msgs/Odometry``), taken as the pose of
the (raw) left camera in a world frame, associated to the frames by header stamp as a TUM file
is (:func:`emse3_cli.io.sequences._associate`); or a file (``gt_path``) as for the folders.

Streaming: one pass over the bag at opening indexes the image messages (stamps, log times) and
reads the CameraInfo and pose messages; frames are then decoded one at a time as the pipeline
asks for them, from a reader that seeks to a frame by log time. Memory does not grow with the
bag's length beyond the per-frame index (a few numbers a frame).
"""
from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import UserError
from ..errors import shown as _shown
from .frames import mono16_to_8

__all__ = ["open_bag", "is_bag", "BagFrames", "STAMP_TOLERANCE_S", "BAG_SUFFIXES",
           "IMAGE_TYPES", "POSE_TYPES", "ENCODINGS"]

BAG_SUFFIXES = (".bag", ".db3", ".mcap")
#: s, largest difference of the left and right header stamps of one stereo frame
STAMP_TOLERANCE_S = 0.005
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
INFO = "sensor_msgs/msg/CameraInfo"
IMAGE_TYPES = (IMAGE, COMPRESSED)
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped",
              "geometry_msgs/msg/TransformStamped", "nav_msgs/msg/Odometry")
#: raw encodings read (sensor_msgs/Image), with their channel count
ENCODINGS = {"mono8": 1, "8UC1": 1, "mono16": 1, "16UC1": 1, "bgr8": 3, "rgb8": 3, "8UC3": 3,
             "bgra8": 4, "rgba8": 4}
_READ_ERRORS = None


def is_bag(path: Path) -> bool:
    """True for a ROS 1 ``.bag``, a ROS 2 storage file (``.db3``, ``.mcap``) or a ROS 2 bag
    folder (one holding ``metadata.yaml``)."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return p.suffix.lower() in BAG_SUFFIXES


def _short(msgtype: str | None) -> str:
    return (msgtype or "?").replace("/msg/", "/")


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _field(msg, name: str):
    """A CameraInfo field by its ROS 2 name (``k``) or its ROS 1 one (``K``)."""
    return getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.upper())


def _bad_bag(path: Path, e: BaseException, topic: str | None = None) -> UserError:
    on = f" (topic {topic})" if topic else ""
    what = str(e).strip().splitlines()[0][:160] if str(e).strip() else type(e).__name__
    return UserError(f"{_shown(path)}: not a readable ROS bag{on}: {what} (the file may be "
                     "truncated or damaged; re-record or copy it again)")


def _reader(path: Path):
    """An open rosbags AnyReader; default type stores for bags without message definitions."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    store = Stores.ROS1_NOETIC if path.suffix.lower() == ".bag" else Stores.ROS2_HUMBLE
    r = AnyReader([path], default_typestore=get_typestore(store))
    r.open()
    return r


def _messages(reader, conns, path: Path):
    """(connection, log time ns, message) of ``conns`` in log-time order; the exceptions of a
    damaged bag become one UserError naming the bag and the topic."""
    it = reader.messages(connections=conns)
    topic = None
    while True:
        try:
            conn, t_log, raw = next(it)
            topic = conn.topic
            msg = reader.deserialize(raw, conn.msgtype)
        except StopIteration:
            return
        except _errors() as e:
            raise _bad_bag(path, e, topic) from None
        yield conn, t_log, msg


def _errors():
    """The exceptions a damaged bag raises inside rosbags and its storage libraries."""
    global _READ_ERRORS
    if _READ_ERRORS is None:
        import sqlite3
        import struct
        import zlib
        from rosbags.highlevel import AnyReaderError
        from rosbags.rosbag1 import ReaderError as R1
        from rosbags.rosbag2 import ReaderError as R2
        errs = [AnyReaderError, R1, R2, sqlite3.Error, struct.error, zlib.error, EOFError,
                ValueError, KeyError, IndexError, AssertionError, OSError]
        try:
            from rosbags.serde import SerdeError
            errs.append(SerdeError)
        except ImportError:       # pragma: no cover
            pass
        _READ_ERRORS = tuple(errs)
    return _READ_ERRORS


# --------------------------------------------------------------------------------------------
# Decoding
# --------------------------------------------------------------------------------------------

def decode_image(msg, msgtype: str, where: str) -> np.ndarray:
    """A sensor_msgs Image or CompressedImage as gray uint8 (H, W).

    Raises UserError naming ``where`` (``bag: topic``) for an encoding that is not read.
    """
    import cv2
    if msgtype == COMPRESSED:
        fmt = str(msg.format).lower()
        if "compresseddepth" in fmt:
            raise UserError(f"{where}: compressedDepth images are not stereo intensity images; "
                            "choose the camera image topics with --left-topic/--right-topic")
        buf = np.asarray(msg.data, np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE) if buf.size else None
        if img is None:
            raise UserError(f"{where}: a CompressedImage ({msg.format or 'no format'}) does not "
                            "decode as JPEG or PNG; re-record the topic or choose another one")
        return img
    enc = str(msg.encoding)
    ch = ENCODINGS.get(enc)
    if ch is None:
        raise UserError(f"{where}: image encoding {enc!r} is not read (emse3 reads "
                        f"{', '.join(ENCODINGS)} and JPEG/PNG CompressedImage); convert the "
                        "topic (e.g. image_proc) or choose another one")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    wide = enc in ("mono16", "16UC1")
    bpp = ch * (2 if wide else 1)
    data = np.asarray(msg.data, np.uint8)
    if h <= 0 or w <= 0 or step < w * bpp or data.size < h * step:
        raise UserError(f"{where}: image header says {w}x{h} {enc}, step {step}, but holds "
                        f"{data.size} bytes; the message is damaged")
    rows = data[:h * step].reshape(h, step)[:, :w * bpp]
    if wide:
        px = rows.copy().view(">u2" if msg.is_bigendian else "<u2").reshape(h, w)
        return mono16_to_8(px)
    img = np.ascontiguousarray(rows.reshape(h, w, ch) if ch > 1 else rows)
    if ch == 1:
        return img
    code = {"bgr8": cv2.COLOR_BGR2GRAY, "8UC3": cv2.COLOR_BGR2GRAY, "rgb8": cv2.COLOR_RGB2GRAY,
            "bgra8": cv2.COLOR_BGRA2GRAY, "rgba8": cv2.COLOR_RGBA2GRAY}[enc]
    return cv2.cvtColor(img, code)


def _pose_matrix(msg, msgtype: str) -> np.ndarray:
    """(4, 4) pose of a pose message (position + orientation quaternion x y z w)."""
    from ..geometry.quaternion import q_to_matrix
    if msgtype == "geometry_msgs/msg/TransformStamped":
        p, q = msg.transform.translation, msg.transform.rotation
    elif msgtype == "geometry_msgs/msg/PoseStamped":
        p, q = msg.pose.position, msg.pose.orientation
    else:                                   # PoseWithCovarianceStamped, Odometry
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
    qv = np.array([q.w, q.x, q.y, q.z], float)
    T = np.eye(4)
    n = np.linalg.norm(qv)
    T[:3, :3] = q_to_matrix(qv / n) if n > 0 else np.nan
    T[:3, 3] = [p.x, p.y, p.z]
    return T


# --------------------------------------------------------------------------------------------
# Topics
# --------------------------------------------------------------------------------------------

def _namespace(topic: str) -> str:
    """``/stereo/left/image_raw`` -> ``/stereo/left``; ``/cam/image/compressed`` -> ``/cam``."""
    parts = topic.rstrip("/").split("/")
    if len(parts) > 2 and parts[-1] in ("compressed", "theora") and parts[-2].startswith("image"):
        parts = parts[:-1]
    return "/".join(parts[:-1])


def _says_rectified(topic: str) -> bool:
    """The ROS name of a rectified image: ``.../image_rect``, ``image_rect_color``,
    ``.../image_rect/compressed``."""
    return any(part.startswith("image_rect") for part in topic.split("/")[-2:])


def _info_topic(topic: str, topics: dict) -> str | None:
    cand = f"{_namespace(topic)}/camera_info"
    return cand if cand in topics and topics[cand].msgtype == INFO else None


def _topic_list(topics: dict, types=IMAGE_TYPES) -> str:
    rows = [f"{t} ({_short(i.msgtype).split('/')[-1]}, {i.msgcount} messages)"
            for t, i in sorted(topics.items()) if types is None or i.msgtype in types]
    return ", ".join(rows) if rows else "none"


def _side_by_name(a: str, b: str) -> tuple[str, str] | None:
    """(left, right) when the names tell: left/right, l/r, cam0/cam1, 0/1 where they differ."""
    import re
    ta, tb = re.split(r"[/_\-.]", a.lower()), re.split(r"[/_\-.]", b.lower())
    for x, y in zip(ta, tb):
        if x == y:
            continue
        pairs = (("left", "right"), ("l", "r"), ("cam0", "cam1"), ("camera0", "camera1"),
                 ("0", "1"), ("1", "2"))
        for lw, rw in pairs:
            if (x, y) == (lw, rw):
                return a, b
            if (x, y) == (rw, lw):
                return b, a
        mx, my = re.fullmatch(r"(\D*)(\d+)", x), re.fullmatch(r"(\D*)(\d+)", y)
        if mx and my and mx.group(1) == my.group(1) and mx.group(2) != my.group(2):
            return (a, b) if int(mx.group(2)) < int(my.group(2)) else (b, a)
        return None
    return None


def _check_topic(where: str, opt: str, topic: str, topics: dict, types, what: str,
                 kind: str) -> None:
    """UserError unless ``topic`` (given with ``opt``) is in the bag and of one of ``types``;
    the message lists the bag's topics of that ``kind``."""
    if topic not in topics:
        raise UserError(f"{where}: {opt} {topic}: no such topic; {kind} topics: "
                        f"{_topic_list(topics, types)}")
    if topics[topic].msgtype not in types:
        raise UserError(f"{where}: {opt} {topic} is {_short(topics[topic].msgtype)}, not {what}; "
                        f"{kind} topics: {_topic_list(topics, types)}")


def _choose_topics(path: Path, topics: dict, left: str | None, right: str | None
                   ) -> tuple[str, str, str | None]:
    """(left, right, 'how') of the image topics; UserError with the listing when ambiguous."""
    where = _shown(path)
    images = {t: i for t, i in topics.items() if i.msgtype in IMAGE_TYPES}
    for opt, t in (("--left-topic", left), ("--right-topic", right)):
        if t is not None:
            _check_topic(where, opt, t, topics, IMAGE_TYPES, "an image "
                         "(sensor_msgs/Image or CompressedImage)", "image")
    if left is not None and right is not None:
        if left == right:
            raise UserError(f"{where}: --left-topic and --right-topic are both {left}; give the "
                            "two cameras' topics")
        return left, right, "given"
    if not images:
        raise UserError(f"{where}: no image topic (sensor_msgs/Image or CompressedImage) in the "
                        f"bag; its topics: {_topic_list(topics, None)} (record the cameras, or "
                        "pass the bag that holds them)")
    if len(images) == 1:
        (t, i), = images.items()
        raise UserError(f"{where}: one camera only: {t} ({i.msgcount} messages) is the one image "
                        "topic; a stereo run needs a left and a right image topic (record both "
                        "cameras, or give --left-topic/--right-topic)")
    cands = list(images)
    if left is not None or right is not None:
        given = left or right
        others = [t for t in cands if t != given]
        if len(others) != 1:
            raise UserError(f"{where}: {'--left-topic' if left else '--right-topic'} {given} "
                            f"given, but which of {_topic_list({t: topics[t] for t in others})} "
                            f"is the {'right' if left else 'left'} camera? give "
                            f"{'--right-topic' if left else '--left-topic'} as well")
        return (given, others[0], "given") if left else (others[0], given, "given")
    if len(cands) > 2:
        with_info = [t for t in cands if _info_topic(t, topics)]
        if len(with_info) == 2:
            cands = with_info
    if len(cands) == 2:
        named = _side_by_name(*cands)
        if named is not None:
            return named[0], named[1], "detected"
        return cands[0], cands[1], "by_info"      # decided by the CameraInfo baselines
    raise UserError(f"{where}: {len(images)} image topics, which are the stereo pair? "
                    f"{_topic_list(topics)}; choose with --left-topic T --right-topic T")


# --------------------------------------------------------------------------------------------
# Calibration from CameraInfo
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Info:
    """One camera's CameraInfo (the first message), px."""

    K: np.ndarray          # (3, 3)
    D: np.ndarray          # (k,)
    R: np.ndarray          # (3, 3)
    P: np.ndarray          # (3, 4)
    model: str
    size: tuple[int, int]  # (width, height); (0, 0) when unset

    @staticmethod
    def of(msg) -> "_Info":
        return _Info(np.array(_field(msg, "k"), float).reshape(3, 3),
                     np.array(_field(msg, "d"), float).ravel(),
                     np.array(_field(msg, "r"), float).reshape(3, 3),
                     np.array(_field(msg, "p"), float).reshape(3, 4),
                     str(msg.distortion_model), (int(msg.width), int(msg.height)))

    def same(self, other: "_Info") -> bool:
        return (self.model == other.model and self.size == other.size
                and all(np.array_equal(a, b) for a, b in ((self.K, other.K), (self.D, other.D),
                                                          (self.R, other.R), (self.P, other.P))))

    @property
    def rectified(self) -> bool:
        return not np.any(self.D) and np.allclose(self.R, np.eye(3), atol=1e-9)


def _calib_from_infos(li: _Info, ri: _Info, lt: str, rt: str, size: tuple[int, int],
                      where: str, rectified_name: bool):
    """(CalibrationFile, 'rectified' | 'raw') from the two cameras' CameraInfo."""
    import cv2
    from .calibration import CalibrationFile, Rectifier, calib_from_projections
    from ..types import frozen_array
    for t, info in ((lt, li), (rt, ri)):
        for name, a in (("K", info.K), ("D", info.D), ("R", info.R), ("P", info.P)):
            if not np.all(np.isfinite(a)):
                raise UserError(f"{where}: {t}: CameraInfo {name} holds NaN or inf; pass --calib")
        if info.P[0, 0] <= 0:
            raise UserError(f"{where}: {_namespace(t)}/camera_info has no projection matrix P "
                            "(P[0,0] = 0: the camera is not calibrated); pass --calib")
        if info.size != (0, 0) and info.size != tuple(size):
            raise UserError(f"{where}: {_namespace(t)}/camera_info is for {info.size[0]}x"
                            f"{info.size[1]} images but {t} holds {size[0]}x{size[1]}; pass "
                            "--calib")
    src = f"{where}: {_namespace(lt)}/camera_info, {_namespace(rt)}/camera_info"
    if abs(ri.P[0, 3] - li.P[0, 3]) < 1e-12:
        raise UserError(f"{where}: {_namespace(rt)}/camera_info has P[0,3] = {ri.P[0, 3]:g}: no "
                        "stereo baseline (the cameras were calibrated one by one); pass --calib "
                        "with the stereo calibration")
    b = -(ri.P[0, 3] - li.P[0, 3]) / ri.P[0, 0]
    if b <= 0:
        raise UserError(f"{where}: by their CameraInfo {rt} is the left camera and {lt} the right "
                        f"(baseline {b:.4f} m); swap them with --left-topic {rt} --right-topic "
                        f"{lt}")
    calib = calib_from_projections(li.P, ri.P, size[0], size[1], src)
    if rectified_name or (li.rectified and ri.rectified):
        return CalibrationFile(calib, None, None, src), "rectified"
    maps = []
    for t, info in ((lt, li), (rt, ri)):
        if info.model in ("plumb_bob", "rational_polynomial", ""):
            mx, my = cv2.initUndistortRectifyMap(info.K, info.D, info.R, info.P[:, :3], size,
                                                 cv2.CV_32FC1)
        elif info.model == "equidistant":
            mx, my = cv2.fisheye.initUndistortRectifyMap(info.K, info.D[:4], info.R,
                                                         info.P[:, :3], size, cv2.CV_32FC1)
        else:
            raise UserError(f"{where}: {_namespace(t)}/camera_info: distortion model "
                            f"{info.model!r} is not read (plumb_bob, rational_polynomial, "
                            "equidistant); pass --calib")
        maps += [mx, my]
    # p_rect_left = R_l p_raw_left, p_rect_right = R_r p_raw_right, p_rect_left = p_rect_right
    # + (b, 0, 0): so p_raw_left = R_l^T (R_r p_raw_right + b e_x)
    T_lr = np.eye(4)
    T_lr[:3, :3] = li.R.T @ ri.R
    T_lr[:3, 3] = li.R.T @ np.array([calib.baseline, 0.0, 0.0])
    rect = Rectifier(K_left=frozen_array(li.K), D_left=frozen_array(li.D),
                     K_right=frozen_array(ri.K), D_right=frozen_array(ri.D),
                     R1=frozen_array(li.R), R2=frozen_array(ri.R), P1=frozen_array(li.P),
                     P2=frozen_array(ri.P), T_left_right=frozen_array(T_lr), size=tuple(size),
                     maps=tuple(frozen_array(m, np.float32) for m in maps))
    return CalibrationFile(calib, rect, None, src), "raw"


# --------------------------------------------------------------------------------------------
# Pairing
# --------------------------------------------------------------------------------------------

def pair_stamps(left_ns: np.ndarray, right_ns: np.ndarray, tol_ns: int) -> np.ndarray:
    """Mutual-nearest pairs of left and right stamps within ``tol_ns``.

    Parameters
    ----------
    left_ns, right_ns : array, shape (L,), (R,), int64   header stamps, ns, in message order
    tol_ns : int   largest accepted difference, ns

    Returns
    -------
    array, shape (M, 2), int64   (left index, right index) of each pair, by left stamp
    """
    L, R = np.asarray(left_ns, np.int64), np.asarray(right_ns, np.int64)
    if L.size == 0 or R.size == 0:
        return np.zeros((0, 2), np.int64)
    ro = np.argsort(R, kind="stable")
    Rs = R[ro]

    def nearest(x, s):
        j = np.clip(np.searchsorted(s, x), 1, max(len(s) - 1, 1))
        j0 = np.clip(j - 1, 0, len(s) - 1)
        j1 = np.clip(j, 0, len(s) - 1)
        return np.where(np.abs(x - s[j0]) <= np.abs(s[j1] - x), j0, j1)

    jr = nearest(L, Rs)                        # index into Rs
    lo = np.argsort(L, kind="stable")
    Ls = L[lo]
    back = lo[nearest(Rs[jr], Ls)]             # nearest left of that right
    ok = (back == np.arange(L.size)) & (np.abs(L - Rs[jr]) <= tol_ns)
    li = np.flatnonzero(ok)
    pairs = np.stack([li, ro[jr[li]]], axis=1)
    return pairs[np.argsort(L[li], kind="stable")]


# --------------------------------------------------------------------------------------------
# The frame source
# --------------------------------------------------------------------------------------------

class BagFrames:
    """Stereo frames streamed from a bag (see the module docstring).

    Parameters
    ----------
    path : Path   the bag
    topics : (left, right)   image topic names
    types : (left, right)   their message types
    log_ns : (array (L,), array (R,)), int64   each topic's messages' log times, in bag order
    pairs : array, shape (N, 2), int64   (left message index, right message index) of frame k
    """

    kind = "rosbag"

    def __init__(self, path: Path, topics: tuple[str, str], types: tuple[str, str],
                 log_ns: tuple[np.ndarray, np.ndarray], pairs: np.ndarray) -> None:
        self.path = Path(path)
        self.topics = tuple(topics)
        self.types = tuple(types)
        self.log_ns = tuple(np.asarray(a, np.int64) for a in log_ns)
        self.pairs = np.asarray(pairs, np.int64)
        # message index -> frame, -1 for unpaired messages
        self._frame_of = []
        for side in (0, 1):
            f = np.full(len(self.log_ns[side]), -1, np.int64)
            f[self.pairs[:, side]] = np.arange(len(self.pairs))
            self._frame_of.append(f)
        self._lock = threading.Lock()
        self._reader = None
        self._owner = None        # the thread that opened the reader (sqlite3 is per thread)
        self._it = None
        self._next = -1           # the frame the open iterator yields next
        self._pending: dict[int, list] = {}
        self._counts = [0, 0]     # message index of the next message of each topic

    def __len__(self) -> int:
        return len(self.pairs)

    def frame_name(self, i: int, side: str = "left") -> str:
        s = 0 if side == "left" else 1
        return f"{_shown(self.path)}: {self.topics[s]} message {int(self.pairs[i, s])}"

    def close(self) -> None:
        with self._lock:
            self._close()

    def _close(self) -> None:
        if self._reader is not None:
            try:
                self._reader.close()
            except Exception:
                pass
        self._reader, self._it, self._owner, self._next = None, None, None, -1
        self._pending = {}

    def __getstate__(self):       # picklable (no open reader)
        d = self.__dict__.copy()
        d.update(_lock=None, _reader=None, _owner=None, _it=None, _next=-1, _pending={})
        return d

    def __setstate__(self, d) -> None:
        self.__dict__.update(d)
        self._lock = threading.Lock()

    def _seek(self, i: int) -> None:
        if self._reader is None or self._owner != threading.get_ident():
            self._close()
            try:
                self._reader = _reader(self.path)
            except _errors() as e:
                raise _bad_bag(self.path, e) from None
            self._owner = threading.get_ident()
        conns = [c for c in self._reader.connections if c.topic in self.topics]
        a, b = self.pairs[i]
        start = int(min(self.log_ns[0][a], self.log_ns[1][b]))
        self._it = self._reader.messages(connections=conns, start=start)
        self._counts = [int(np.searchsorted(self.log_ns[s], start, "left")) for s in (0, 1)]
        self._pending = {}
        self._next = i

    def _step(self, i: int) -> None:
        """Take the next message; decode it into ``_pending`` when it belongs to frame >= i."""
        topic = None
        try:
            conn, _t, raw = next(self._it)
            topic = conn.topic
        except StopIteration:
            raise UserError(f"{_shown(self.path)}: frame {i} ended before its images on "
                            f"{self.topics[0]} and {self.topics[1]} (the bag changed since it "
                            "was opened?); open it again") from None
        except _errors() as e:
            raise _bad_bag(self.path, e, topic) from None
        s = 0 if topic == self.topics[0] else 1
        k = self._counts[s]
        self._counts[s] += 1
        fr = int(self._frame_of[s][k]) if k < len(self._frame_of[s]) else -1
        if fr < i:
            return
        try:
            msg = self._reader.deserialize(raw, conn.msgtype)
        except _errors() as e:
            raise _bad_bag(self.path, e, topic) from None
        img = decode_image(msg, conn.msgtype, f"{_shown(self.path)}: {topic}")
        self._pending.setdefault(fr, [None, None])[s] = img

    def read(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            if self._it is None or self._next != i or self._owner != threading.get_ident():
                self._seek(i)
            try:
                while not (i in self._pending and all(x is not None for x in self._pending[i])):
                    self._step(i)
            except UserError:
                self._close()
                raise
            left, right = self._pending.pop(i)
            self._next = i + 1
            return left, right


# --------------------------------------------------------------------------------------------
# Opening
# --------------------------------------------------------------------------------------------

def open_bag(path: str | Path, calib_path=None, gt_path=None, *, left_topic: str | None = None,
             right_topic: str | None = None, gt_topic: str | None = None,
             stamp_tolerance_s: float = STAMP_TOLERANCE_S):
    """Open a ROS 1 or ROS 2 bag as a :class:`~emse3_cli.io.sequences.Sequence` (module
    docstring).

    Parameters
    ----------
    path : str or Path   ``.bag``, ``.db3``, ``.mcap`` or a ROS 2 bag folder
    calib_path : str or Path, optional   an emse3 calibration YAML replacing the CameraInfo
    gt_path : str or Path, optional   ground truth file (KITTI: line = frame; TUM: by time, the
        left camera)
    left_topic, right_topic : str, optional   the image topics (detected when not given)
    gt_topic : str, optional   a pose topic with the ground truth (the left camera's pose)
    stamp_tolerance_s : float   s, largest left/right header stamp difference of one frame

    Returns
    -------
    Sequence   layout "rosbag1" or "rosbag2"; frames streamed by :class:`BagFrames`

    Raises
    ------
    UserError   unreadable or truncated bag, no/one/ambiguous image topics, a topic of the wrong
        type, an unknown encoding, no CameraInfo and no calib_path, stamps that do not pair,
        ground truth not covering the frames. Each names the bag and the topic.
    """
    from .calibration import check_calibration, read_calibration
    from .sequences import Sequence, _associate, _check_times, _gt_from_file, _relative
    p = Path(path).expanduser()
    if not p.exists():
        raise UserError(f"{_shown(p)}: bag not found; pass an existing .bag, .db3, .mcap or ROS 2 "
                        "bag folder")
    p = p.resolve()
    where = _shown(p)
    if not stamp_tolerance_s >= 0:
        raise UserError(f"--stamp-tolerance {stamp_tolerance_s}: give a number of seconds >= 0")
    try:
        reader = _reader(p)
    except FileNotFoundError as e:
        raise UserError(f"{where}: {e} (a ROS 2 bag folder needs its metadata.yaml and storage "
                        "files)") from None
    except _errors() as e:
        raise _bad_bag(p, e) from None
    try:
        topics = reader.topics
        lt, rt, how = _choose_topics(p, topics, left_topic, right_topic)
        if gt_topic is not None:
            _check_topic(where, "--gt-topic", gt_topic, topics, POSE_TYPES,
                         f"a pose ({', '.join(_short(t) for t in POSE_TYPES)})", "pose")
        infos = {t: _info_topic(t, topics) for t in (lt, rt)}
        want = {lt, rt, gt_topic} | {i for i in infos.values() if i}
        conns = [c for c in reader.connections if c.topic in want]
        stamps = {lt: [], rt: []}
        logs = {lt: [], rt: []}
        first_info: dict[str, _Info] = {}
        info_changed: set[str] = set()
        gt_t, gt_T = [], []
        sizes: dict[str, tuple[int, int]] = {}      # of each camera's first image
        for conn, t_log, msg in _messages(reader, conns, p):
            topic = conn.topic
            if topic in stamps:
                stamps[topic].append(_stamp_ns(msg.header))
                logs[topic].append(t_log)
                if topic not in sizes:
                    img = decode_image(msg, conn.msgtype, f"{where}: {topic}")
                    sizes[topic] = (img.shape[1], img.shape[0])
            if topic in infos.values() and conn.msgtype == INFO:
                try:
                    info = _Info.of(msg)
                except ValueError:
                    raise UserError(f"{where}: {topic}: a CameraInfo message with K, R or P of "
                                    "the wrong size (damaged); pass --calib") from None
                if topic not in first_info:
                    first_info[topic] = info
                elif not info.same(first_info[topic]):
                    info_changed.add(topic)
            if topic == gt_topic:
                gt_t.append(_stamp_ns(msg.header))
                gt_T.append(_pose_matrix(msg, conn.msgtype))
    finally:
        try:
            reader.close()
        except Exception:
            pass
    L, R = (np.array(stamps[t], np.int64) for t in (lt, rt))
    for t, a in ((lt, L), (rt, R)):
        if a.size == 0:
            raise UserError(f"{where}: {t} has no messages; choose an image topic with messages "
                            f"({_topic_list(topics)})")
    size = sizes[lt]
    if sizes[rt] != size:
        raise UserError(f"{where}: {rt} holds {sizes[rt][0]}x{sizes[rt][1]} images but {lt} "
                        f"{size[0]}x{size[1]}; give the two cameras of one stereo pair")
    notes = []
    if not L.any() or not R.any():       # a driver that leaves header stamps at zero
        L, R = (np.array(logs[t], np.int64) for t in (lt, rt))
        notes.append(f"{where}: {lt if not L.any() else rt} has no header stamps (all zero); the "
                     "bag's log times pair and time the frames")
    li = first_info.get(infos[lt]) if infos[lt] else None
    ri = first_info.get(infos[rt]) if infos[rt] else None
    if how == "by_info":
        if li is None or ri is None:
            raise UserError(f"{where}: two image topics {lt} and {rt}, but neither their names "
                            "nor CameraInfo tell which is left; choose with --left-topic T "
                            "--right-topic T")
        if ri.P[0, 3] > li.P[0, 3]:           # the right camera has the more negative P[0, 3]
            lt, rt, li, ri, L, R = rt, lt, ri, li, R, L
            infos = {lt: infos[rt], rt: infos[lt]}
    tol_ns = int(round(stamp_tolerance_s * 1e9))
    pairs = pair_stamps(L, R, tol_ns)
    if len(pairs) < 2:
        d = np.abs(L[:, None] - R[None, :]).min() * 1e-6 if L.size * R.size < 4e6 else float("nan")
        raise UserError(f"{where}: {len(pairs)} of {L.size} left frames on {lt} have a right frame "
                        f"on {rt} within {stamp_tolerance_s * 1e3:g} ms of its header stamp (the "
                        f"closest stamps differ by {d:.3f} ms); check the topics, or pass a larger "
                        "--stamp-tolerance")
    unl, unr = L.size - len(pairs), R.size - len(pairs)
    if unl or unr:
        notes.append(f"{where}: {unl} of {L.size} messages on {lt} and {unr} of {R.size} on {rt} "
                     f"have no partner within {stamp_tolerance_s * 1e3:g} ms and are skipped "
                     f"({len(pairs)} stereo frames)")
    for t in sorted(info_changed):
        notes.append(f"{where}: {t} changes within the bag; its first message is the "
                     "calibration used")
    ts_ns = L[pairs[:, 0]]
    ts = ts_ns.astype(np.float64) * 1e-9
    _check_times(ts, f"{where}: {lt} header stamps")
    rectified_name = all(_says_rectified(t) for t in (lt, rt))
    if calib_path is not None:
        cal = read_calibration(calib_path)
        kind = "calib"
    else:
        missing = [t for t, i in ((lt, li), (rt, ri)) if i is None]
        if missing:
            raise UserError(f"{where}: no CameraInfo for {', '.join(missing)} (expected "
                            f"{_namespace(missing[0])}/camera_info); pass --calib with an emse3 "
                            "calibration YAML")
        cal, kind = _calib_from_infos(li, ri, lt, rt, size, where, rectified_name)
    check_calibration(cal.calib, cal.source)
    raw_size = cal.raw_size
    if tuple(raw_size) != tuple(size):
        raise UserError(f"{where}: {lt} holds {size[0]}x{size[1]} images but the calibration "
                        f"{_shown(cal.source)} is for {raw_size[0]}x{raw_size[1]}; use the "
                        "calibration of these cameras")
    T_rawcam_rect = cal.T_rawleft_rectleft
    gt, gt_source = None, None
    if gt_path is not None:
        gt_file = Path(gt_path).expanduser()
        gt = _gt_from_file(gt_file, np.arange(len(pairs)), ts, T_rawcam_rect)
        gt_source = str(gt_file)
    elif gt_topic is not None:
        if not gt_T:
            raise UserError(f"{where}: --gt-topic {gt_topic} has no messages")
        t_gt = np.array(gt_t, np.int64) * 1e-9
        T_gt = np.array(gt_T)
        bad = np.flatnonzero(~np.all(np.isfinite(T_gt.reshape(len(T_gt), -1)), axis=1))
        if bad.size:
            raise UserError(f"{where}: {gt_topic} message {bad[0]} holds NaN/inf or a zero "
                            "quaternion; fix the ground truth")
        o = np.argsort(t_gt, kind="stable")
        T = _associate(ts, t_gt[o], T_gt[o], f"{where}: {gt_topic}")
        gt = _relative(T @ T_rawcam_rect)
        gt_source = f"{where}: {gt_topic}"
    frames = BagFrames(p, (lt, rt), (topics[lt].msgtype, topics[rt].msgtype),
                       (np.array(logs[lt], np.int64), np.array(logs[rt], np.int64)), pairs)
    layout = "rosbag1" if p.suffix.lower() == ".bag" else "rosbag2"
    name = p.stem if p.is_file() else p.name
    seq = Sequence(name=name, layout=layout, root=p, calib=cal.calib, frames=frames,
                   timestamps=ts, gt_poses=gt,
                   calib_source=cal.source + ("" if kind == "calib" else f" ({kind} images)"),
                   rectifier=cal.rectifier, gt_source=gt_source, notes=tuple(notes),
                   source_options={"left_topic": lt, "right_topic": rt, "gt_topic": gt_topic,
                                   "stamp_tolerance_s": float(stamp_tolerance_s)})
    return seq

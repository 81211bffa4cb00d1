"""Opening a ROS bag with ``rosbags``: the message types read, the bag's messages in log-time
order, and the exceptions of a damaged bag as one :class:`~emse3_cli.errors.UserError`
(package docstring: :mod:`emse3_cli.io.bags`).
"""
from __future__ import annotations

from pathlib import Path

from ...errors import UserError
from ...errors import shown as _shown

__all__ = ["is_bag", "open_reader", "messages", "read_errors", "bad_bag", "short_type",
           "stamp_ns", "BAG_SUFFIXES", "STAMP_TOLERANCE_S", "IMAGE", "COMPRESSED", "INFO",
           "IMAGE_TYPES", "POSE_TYPES"]

BAG_SUFFIXES = (".bag", ".db3", ".mcap")
#: s, largest difference of the left and right header stamps of one stereo frame
STAMP_TOLERANCE_S = 0.005
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
INFO = "sensor_msgs/msg/CameraInfo"
IMAGE_TYPES = (IMAGE, COMPRESSED)
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped",
              "geometry_msgs/msg/TransformStamped", "nav_msgs/msg/Odometry")
_READ_ERRORS = None         # the exception types of read_errors(), found on first use


def is_bag(path: Path) -> bool:
    """True for a ROS 1 ``.bag``, a ROS 2 storage file (``.db3``, ``.mcap``) or a ROS 2 bag
    folder (one holding ``metadata.yaml``)."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return p.suffix.lower() in BAG_SUFFIXES


def short_type(msgtype: str | None) -> str:
    """``sensor_msgs/msg/Image`` -> ``sensor_msgs/Image`` (as ROS 1 names it), for messages."""
    return (msgtype or "?").replace("/msg/", "/")


def stamp_ns(header) -> int:
    """A message header's stamp, ns."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)



def bad_bag(path: Path, e: BaseException, topic: str | None = None) -> UserError:
    on = f" (topic {topic})" if topic else ""
    what = str(e).strip().splitlines()[0][:160] if str(e).strip() else type(e).__name__
    return UserError(f"{_shown(path)}: not a readable ROS bag{on}: {what} (the file may be "
                     "truncated or damaged; re-record or copy it again)")


def open_reader(path: Path):
    """An open rosbags AnyReader; default type stores for bags without message definitions."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    store = Stores.ROS1_NOETIC if path.suffix.lower() == ".bag" else Stores.ROS2_HUMBLE
    r = AnyReader([path], default_typestore=get_typestore(store))
    r.open()
    return r


def messages(reader, conns, path: Path):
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
        except read_errors() as e:
            raise bad_bag(path, e, topic) from None
        yield conn, t_log, msg


def read_errors():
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

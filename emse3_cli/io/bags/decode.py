"""Images and poses of bag messages: ``sensor_msgs`` Image / CompressedImage to gray uint8, pose
messages to 4x4 matrices (package docstring: :mod:`emse3_cli.io.bags`).
"""
from __future__ import annotations

import numpy as np

from ...errors import UserError
from ..frames import mono16_to_8, truncated
from .reader import COMPRESSED

__all__ = ["decode_image", "pose_matrix", "ENCODINGS"]

#: raw encodings read (sensor_msgs/Image), with their channel count
ENCODINGS = {"mono8": 1, "8UC1": 1, "mono16": 1, "16UC1": 1, "bgr8": 3, "rgb8": 3, "8UC3": 3,
             "bgra8": 4, "rgba8": 4}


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
        cut = not buf.size or truncated(buf)
        img = None if cut else cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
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


def pose_matrix(msg, msgtype: str) -> tuple[np.ndarray, float]:
    """(4, 4) pose of a pose message (position + orientation quaternion x y z w, normalised; NaN
    for a zero quaternion) and the norm of its quaternion as stored."""
    from ...geometry.quaternion import q_to_matrix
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
    return T, float(n)

"""Bags and videos for the tests, written by rosbags' own writers and OpenCV's VideoWriter from
the frames of a folder sequence (nothing of emse3's bag reader is used to write them)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

WRITERS = ("ros1", "sqlite3", "mcap")


def camera_infos(calib: dict, rect=None):
    """(left, right) CameraInfo fields (K, D, R, P, model) of a rectified calib.yaml dict, or of
    a Rectifier (raw images: K, D, R1/R2, P1/P2)."""
    if rect is None:
        f, cx, cy, b = calib["f"], calib["cx"], calib["cy"], calib["baseline"]
        K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
        Pl = np.hstack([K, np.zeros((3, 1))])
        Pr = Pl.copy()
        Pr[0, 3] = -f * b
        return ((K, np.zeros(5), np.eye(3), Pl), (K, np.zeros(5), np.eye(3), Pr))
    return ((np.array(rect.K_left), np.array(rect.D_left), np.array(rect.R1), np.array(rect.P1)),
            (np.array(rect.K_right), np.array(rect.D_right), np.array(rect.R2),
             np.array(rect.P2)))


def write_bag(out: Path, left: list, right: list, stamps_ns, *, writer: str = "ros1",
              encoding: str = "mono8", infos=None, size=None, gt=None,
              left_topic: str = "/stereo/left/image_raw",
              right_topic: str = "/stereo/right/image_raw", right_stamp_shift_ns: int = 0,
              extra_topics: dict | None = None, jpeg_quality: int = 95) -> Path:
    """Write a stereo bag with rosbags' writers and typestore serialisation.

    Parameters
    ----------
    out : Path   ``x.bag`` (ros1) or a ROS 2 bag folder (sqlite3, mcap)
    left, right : list of arrays (H, W) uint8, or of Paths to image files   the frames (with
        encoding "jpeg" / "png", bytes are written as the CompressedImage's data as they are)
    stamps_ns : sequence of int   header stamps (and log times) of frame k
    encoding : "mono8" | "bgr8" | "rgb8" | "mono16" | "jpeg" | "png" | any other string (written
        as a raw Image of that encoding, for the bad-encoding test)
    infos : ((K, D, R, P), (K, D, R, P)) or None   CameraInfo of the cameras (None: no topic)
    gt : (stamps_ns, poses (M, 4, 4)) or None   a geometry_msgs/PoseStamped topic /gt
    """
    from rosbags.typesys import Stores, get_typestore
    ros1 = writer == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = store.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]

    def header(ns, frame="cam"):
        t = Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))
        return Header(seq=0, stamp=t, frame_id=frame) if ros1 else Header(stamp=t,
                                                                             frame_id=frame)

    def image(img, ns):
        if isinstance(img, bytes):     # a CompressedImage payload as given (a damaged one)
            return T["sensor_msgs/msg/CompressedImage"](header=header(ns), format=encoding,
                                                         data=np.frombuffer(img, np.uint8))
        if isinstance(img, Path):
            img = cv2.imdecode(np.fromfile(img, np.uint8), cv2.IMREAD_GRAYSCALE)
        if encoding in ("jpeg", "png"):
            ext = ".jpg" if encoding == "jpeg" else ".png"
            prm = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if encoding == "jpeg" else []
            ok, buf = cv2.imencode(ext, img, prm)
            return T["sensor_msgs/msg/CompressedImage"](header=header(ns), format=encoding,
                                                         data=buf.ravel())
        h, w = img.shape
        if encoding in ("bgr8", "rgb8"):
            data, step = np.repeat(img[:, :, None], 3, axis=2), 3 * w
        elif encoding == "mono16":
            data, step = (img.astype(np.uint16) * 257).view(np.uint8), 2 * w
        else:
            data, step = img, w
        return T["sensor_msgs/msg/Image"](header=header(ns), height=h, width=w,
                                          encoding=encoding, is_bigendian=0, step=step,
                                          data=np.ascontiguousarray(data).ravel())

    def info(fields, ns):
        K, D, R, P = fields
        h, w = size[1], size[0]
        kw = dict(header=header(ns), height=h, width=w, distortion_model="plumb_bob",
                  binning_x=0, binning_y=0,
                  roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0,
                                                             width=0, do_rectify=False))
        names = ("D", "K", "R", "P") if ros1 else ("d", "k", "r", "p")
        vals = (np.asarray(D, float), np.asarray(K, float).ravel(), np.asarray(R, float).ravel(),
                np.asarray(P, float).ravel())
        kw.update(zip(names, vals))
        return T["sensor_msgs/msg/CameraInfo"](**kw)

    def pose(Tm, ns):
        from emse3_cli.geometry.quaternion import matrix_to_q
        q = matrix_to_q(Tm[:3, :3])
        G = T
        return G["geometry_msgs/msg/PoseStamped"](
            header=header(ns, "world"),
            pose=G["geometry_msgs/msg/Pose"](
                position=G["geometry_msgs/msg/Point"](x=Tm[0, 3], y=Tm[1, 3], z=Tm[2, 3]),
                orientation=G["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0])))

    if ros1:
        from rosbags.rosbag1 import Writer
        w = Writer(out)
        ser = store.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer
        w = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP if writer == "mcap"
                   else StoragePlugin.SQLITE3)
        ser = store.serialize_cdr
    img_type = ("sensor_msgs/msg/CompressedImage" if encoding in ("jpeg", "png")
                else "sensor_msgs/msg/Image")
    with w:
        conns = {}
        def conn(topic, typ):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=store)
            return conns[topic]
        msgs = []
        for k, ns in enumerate(stamps_ns):
            ns = int(ns)
            rns = ns + int(right_stamp_shift_ns)
            if left[k] is not None:
                msgs.append((ns, left_topic, img_type, image(left[k], ns)))
            if right[k] is not None:
                msgs.append((rns, right_topic, img_type, image(right[k], rns)))
            if infos is not None:
                for t, f, s in ((left_topic, infos[0], ns), (right_topic, infos[1], rns)):
                    ns_topic = t.rsplit("/", 1)[0] + "/camera_info"
                    if t.endswith("/compressed"):
                        ns_topic = t.rsplit("/", 2)[0] + "/camera_info"
                    msgs.append((s, ns_topic, "sensor_msgs/msg/CameraInfo", info(f, s)))
        if gt is not None:
            for ns, Tm in zip(*gt):
                msgs.append((int(ns), "/gt", "geometry_msgs/msg/PoseStamped", pose(Tm, int(ns))))
        for topic, (typ, make) in (extra_topics or {}).items():
            for k, ns in enumerate(stamps_ns):
                msgs.append((int(ns), topic, typ, make(T, header(int(ns)))))
        msgs.sort(key=lambda m: m[0])
        for ns, topic, typ, msg in msgs:
            w.write(conn(topic, typ), ns, ser(msg, typ))
    return out


def write_video(out: Path, frames, fps: float = 10.0, fourcc: str = "FFV1") -> Path:
    """Gray frames (H, W) uint8 -> a video file by OpenCV's VideoWriter (FFV1: lossless)."""
    frames = list(frames)
    h, w = frames[0].shape
    vw = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h), True)
    assert vw.isOpened(), f"OpenCV cannot write {fourcc} to {out}"
    for f in frames:
        vw.write(cv2.cvtColor(f, cv2.COLOR_GRAY2BGR))
    vw.release()
    return out

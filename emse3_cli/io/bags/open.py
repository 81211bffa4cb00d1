"""Opening a ROS 1 or ROS 2 bag as a stereo sequence (package docstring: :mod:`emse3_cli.io.bags`).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import UserError
from ...errors import shown as _shown
from ..calibration import check_calibration, read_calibration
from ..groundtruth import associate, gt_from_file, relative
from ..sequence import Sequence, check_times
from ..trajectory import check_quaternion_norms
from .camera_info import CameraInfo, calib_from_infos
from .decode import decode_image, pose_matrix
from .frames import BagFrames, pair_stamps
from .reader import (INFO, POSE_TYPES, STAMP_TOLERANCE_S, bad_bag, messages, open_reader,
                     read_errors, short_type, stamp_ns)
from .topics import check_topic, choose_topics, info_topic, namespace, says_rectified, topic_list

__all__ = ["open_bag"]


def open_bag(path: str | Path, calib_path=None, gt_path=None, *, left_topic: str | None = None,
             right_topic: str | None = None, gt_topic: str | None = None,
             stamp_tolerance_s: float = STAMP_TOLERANCE_S):
    """Open a ROS 1 or ROS 2 bag as a :class:`~emse3_cli.io.sequence.Sequence` (package
    docstring, :mod:`emse3_cli.io.bags`).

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
    p = Path(path).expanduser()
    if not p.exists():
        raise UserError(f"{_shown(p)}: bag not found; pass an existing .bag, .db3, .mcap or ROS 2 "
                        "bag folder")
    p = p.resolve()
    where = _shown(p)
    if not stamp_tolerance_s >= 0:
        raise UserError(f"--stamp-tolerance {stamp_tolerance_s}: give a number of seconds >= 0")
    try:
        reader = open_reader(p)
    except FileNotFoundError as e:
        raise UserError(f"{where}: {e} (a ROS 2 bag folder needs its metadata.yaml and storage "
                        "files)") from None
    except read_errors() as e:
        raise bad_bag(p, e) from None
    try:
        topics = reader.topics
        lt, rt, how = choose_topics(p, topics, left_topic, right_topic)
        if gt_topic is not None:
            check_topic(where, "--gt-topic", gt_topic, topics, POSE_TYPES,
                         f"a pose ({', '.join(short_type(t) for t in POSE_TYPES)})", "pose")
        infos = {t: info_topic(t, topics) for t in (lt, rt)}
        want = {lt, rt, gt_topic} | {i for i in infos.values() if i}
        conns = [c for c in reader.connections if c.topic in want]
        stamps = {lt: [], rt: []}
        logs = {lt: [], rt: []}
        first_info: dict[str, CameraInfo] = {}
        info_changed: set[str] = set()
        gt_t, gt_T, gt_norm = [], [], []
        sizes: dict[str, tuple[int, int]] = {}      # of each camera's first image
        for conn, t_log, msg in messages(reader, conns, p):
            topic = conn.topic
            if topic in stamps:
                stamps[topic].append(stamp_ns(msg.header))
                logs[topic].append(t_log)
                if topic not in sizes:
                    img = decode_image(msg, conn.msgtype, f"{where}: {topic}")
                    sizes[topic] = (img.shape[1], img.shape[0])
            if topic in infos.values() and conn.msgtype == INFO:
                try:
                    info = CameraInfo.of(msg)
                except ValueError:
                    raise UserError(f"{where}: {topic}: a CameraInfo message with K, R or P of "
                                    "the wrong size (damaged); pass --calib") from None
                if topic not in first_info:
                    first_info[topic] = info
                elif not info.same(first_info[topic]):
                    info_changed.add(topic)
            if topic == gt_topic:
                gt_t.append(stamp_ns(msg.header))
                T_msg, q_norm = pose_matrix(msg, conn.msgtype)
                gt_T.append(T_msg)
                gt_norm.append(q_norm)
    finally:
        try:
            reader.close()
        except Exception:
            pass
    L, R = (np.array(stamps[t], np.int64) for t in (lt, rt))
    for t, a in ((lt, L), (rt, R)):
        if a.size == 0:
            raise UserError(f"{where}: {t} has no messages; choose an image topic with messages "
                            f"({topic_list(topics)})")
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
    check_times(ts, f"{where}: {lt} header stamps")
    rectified_name = all(says_rectified(t) for t in (lt, rt))
    if calib_path is not None:
        cal = read_calibration(calib_path)
        kind = "calib"
    else:
        missing = [t for t, i in ((lt, li), (rt, ri)) if i is None]
        if missing:
            raise UserError(f"{where}: no CameraInfo for {', '.join(missing)} (expected "
                            f"{namespace(missing[0])}/camera_info); pass --calib with an emse3 "
                            "calibration YAML")
        cal, kind = calib_from_infos(li, ri, lt, rt, size, where, rectified_name)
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
        gt = gt_from_file(gt_file, np.arange(len(pairs)), ts, T_rawcam_rect)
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
        check_quaternion_norms(np.array(gt_norm), lambda i: f"{where}: {gt_topic} message {i}")
        o = np.argsort(t_gt, kind="stable")
        T = associate(ts, t_gt[o], T_gt[o], f"{where}: {gt_topic}")
        gt = relative(T @ T_rawcam_rect)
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

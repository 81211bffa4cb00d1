"""Choosing a bag's left and right image topics: given, or detected from the names and the
CameraInfo topics beside them (package docstring: :mod:`emse3_cli.io.bags`).
"""
from __future__ import annotations

import re
from pathlib import Path

from ...errors import UserError
from ...errors import shown as _shown
from .reader import IMAGE_TYPES, INFO, short_type

__all__ = ["choose_topics", "check_topic", "info_topic", "topic_list", "namespace",
           "says_rectified"]


def namespace(topic: str) -> str:
    """``/stereo/left/image_raw`` -> ``/stereo/left``; ``/cam/image/compressed`` -> ``/cam``."""
    parts = topic.rstrip("/").split("/")
    if len(parts) > 2 and parts[-1] in ("compressed", "theora") and parts[-2].startswith("image"):
        parts = parts[:-1]
    return "/".join(parts[:-1])


def says_rectified(topic: str) -> bool:
    """The ROS name of a rectified image: ``.../image_rect``, ``image_rect_color``,
    ``.../image_rect/compressed``."""
    return any(part.startswith("image_rect") for part in topic.split("/")[-2:])


def info_topic(topic: str, topics: dict) -> str | None:
    cand = f"{namespace(topic)}/camera_info"
    return cand if cand in topics and topics[cand].msgtype == INFO else None


def topic_list(topics: dict, types=IMAGE_TYPES) -> str:
    rows = [f"{t} ({short_type(i.msgtype).split('/')[-1]}, {i.msgcount} messages)"
            for t, i in sorted(topics.items()) if types is None or i.msgtype in types]
    return ", ".join(rows) if rows else "none"


def _side_by_name(a: str, b: str) -> tuple[str, str] | None:
    """(left, right) when the names tell: left/right, l/r, cam0/cam1, 0/1 where they differ."""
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


def check_topic(where: str, opt: str, topic: str, topics: dict, types, what: str,
                 kind: str) -> None:
    """UserError unless ``topic`` (given with ``opt``) is in the bag and of one of ``types``;
    the message lists the bag's topics of that ``kind``."""
    if topic not in topics:
        raise UserError(f"{where}: {opt} {topic}: no such topic; {kind} topics: "
                        f"{topic_list(topics, types)}")
    if topics[topic].msgtype not in types:
        raise UserError(f"{where}: {opt} {topic} is {short_type(topics[topic].msgtype)}, not "
                        f"{what}; {kind} topics: {topic_list(topics, types)}")


def choose_topics(path: Path, topics: dict, left: str | None, right: str | None
                   ) -> tuple[str, str, str | None]:
    """(left, right, 'how') of the image topics; UserError with the listing when ambiguous."""
    where = _shown(path)
    images = {t: i for t, i in topics.items() if i.msgtype in IMAGE_TYPES}
    for opt, t in (("--left-topic", left), ("--right-topic", right)):
        if t is not None:
            check_topic(where, opt, t, topics, IMAGE_TYPES, "an image "
                         "(sensor_msgs/Image or CompressedImage)", "image")
    if left is not None and right is not None:
        if left == right:
            raise UserError(f"{where}: --left-topic and --right-topic are both {left}; give the "
                            "two cameras' topics")
        return left, right, "given"
    if not images:
        raise UserError(f"{where}: no image topic (sensor_msgs/Image or CompressedImage) in the "
                        f"bag; its topics: {topic_list(topics, None)} (record the cameras, or "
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
                            f"given, but which of {topic_list({t: topics[t] for t in others})} "
                            f"is the {'right' if left else 'left'} camera? give "
                            f"{'--right-topic' if left else '--left-topic'} as well")
        return (given, others[0], "given") if left else (others[0], given, "given")
    if len(cands) > 2:
        with_info = [t for t in cands if info_topic(t, topics)]
        if len(with_info) == 2:
            cands = with_info
    if len(cands) == 2:
        named = _side_by_name(*cands)
        if named is not None:
            return named[0], named[1], "detected"
        return cands[0], cands[1], "by_info"      # decided by the CameraInfo baselines
    raise UserError(f"{where}: {len(images)} image topics, which are the stereo pair? "
                    f"{topic_list(topics)}; choose with --left-topic T --right-topic T")

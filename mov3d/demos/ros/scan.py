"""Pass 1 over a recording: every header stamp of the images, the tf tree, camera_info and the gripper signal —
no image kept, so memory stays flat — and the pairing of colour and depth by header stamp.

Each image is known by its index in its topic's message order and its header stamp (a header left at stamp 0 by its
publisher falls back to the bag's receipt time). Colour and depth pair by header stamp (never the receipt time):
nearest first, one-to-one, within ``max_skew`` (``pair_stamps``). Colour and depth must be the size camera_info
says (depth aligned to colour); a missing topic or a wrong size is a ``Mov3dError`` naming it and what the recording
has.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from mov3d.demos.bagfile import CAMERA_FRAME, DEPTH_TOPIC
from mov3d.demos.ros.messages import (COLOR_CHANNELS, COMPRESSED, GRIPPER_TYPES, IMAGE, decode_color, depth_scale_of,
                                      frame_id, stamp_ns)
from mov3d.demos.ros.options import ImportOptions
from mov3d.demos.ros.tf import TfBuffer
from mov3d.errors import InputError, Mov3dError

log = logging.getLogger(__name__)

PROGRESS_EVERY = 500  # messages between progress updates


@dataclass
class Scan:
    """What the first pass keeps: no image, only stamps (index = the message's order on its topic)."""

    color_topic: str
    color_type: str
    color: np.ndarray  # [Nc] int64 header stamps
    depth: np.ndarray  # [Nd] int64 header stamps
    depth_encoding: str
    K: np.ndarray  # [3, 3] camera_info K
    width: int
    height: int
    camera_frame: str
    tf: TfBuffer
    gripper_times: np.ndarray  # [G] int64 ns
    gripper_values: np.ndarray  # [G] float64 (Bool: 1 = True)
    gripper_source: str  # "joint <name>" | "topic <name>"
    gripper_bool: bool
    read: int  # messages read


def topics_line(topics: dict) -> str:
    return ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"


def missing_topic(rec, what: str, topic: str, topics: dict, option: str) -> Mov3dError:
    return Mov3dError(f"{rec}: the {what} topic {topic} is not in the recording; topics present: "
                      f"{topics_line(topics)}; pass {option} TOPIC")


def check_size(rec, what: str, topic: str, w: int, h: int, scan_w: int, scan_h: int, info_topic: str) -> None:
    if (w, h) != (scan_w, scan_h):
        raise Mov3dError(f"{rec}: {what} images on {topic} are {w}x{h} but camera_info on {info_topic} says "
                         f"{scan_w}x{scan_h}: colour and depth must be aligned to one camera; record the depth "
                         f"aligned to colour ({DEPTH_TOPIC}, realsense2_camera align_depth.enable:=true) and pass "
                         f"it with --depth-topic")


def required_topics(rec, topics: dict, o: ImportOptions, need_gripper: bool) -> tuple[str, str | None]:
    """(the colour topic: ``o.color_topic``, or image_transport's ``/compressed`` beside it; the gripper's topic, or
    None without ``need_gripper``), refusing a topic the recording lacks or one of the wrong type."""
    color_topic = o.color_topic
    if color_topic not in topics and color_topic + "/compressed" in topics:
        color_topic += "/compressed"
    for what, topic, option in (("colour", color_topic, "--color-topic"), ("depth", o.depth_topic, "--depth-topic"),
                                ("camera_info", o.info_topic, "--info-topic")):
        if topic not in topics:
            raise missing_topic(rec, what, topic, topics, option)
    if topics[color_topic] not in (IMAGE, COMPRESSED):
        raise Mov3dError(f"{rec}: the colour topic {color_topic} carries {topics[color_topic]}, not {IMAGE} or "
                         f"{COMPRESSED}")
    if topics[o.depth_topic] != IMAGE:
        raise Mov3dError(f"{rec}: the depth topic {o.depth_topic} carries {topics[o.depth_topic]}, not {IMAGE} "
                         f"(16UC1 millimetres or 32FC1 metres)")
    if not need_gripper:
        return color_topic, None
    if o.gripper_topic is not None:
        if o.gripper_topic not in topics:
            raise missing_topic(rec, "gripper", o.gripper_topic, topics, "--gripper-topic")
        if topics[o.gripper_topic] not in GRIPPER_TYPES:
            raise Mov3dError(f"{rec}: the gripper topic {o.gripper_topic} carries {topics[o.gripper_topic]}; "
                             f"expected one of {', '.join(GRIPPER_TYPES)}")
        return color_topic, o.gripper_topic
    if o.joint_states_topic not in topics:
        raise Mov3dError(f"{rec}: the joint states topic {o.joint_states_topic} is not in the recording; topics "
                         f"present: {topics_line(topics)}; pass --gripper-topic TOPIC (std_msgs Bool or Float) "
                         f"or --joint-states-topic TOPIC")
    return color_topic, o.joint_states_topic


def is_gripper_joint(name: str, o: ImportOptions) -> bool:
    """``o.gripper_joint``, or (not given) a joint named *finger* or *gripper*."""
    if o.gripper_joint is not None:
        return name == o.gripper_joint
    return "finger" in name.lower() or "gripper" in name.lower()


def gripper_series(rec, o: ImportOptions, topic_series: list, joint_series: dict, joint_names: set) -> tuple:
    """The gripper's readings in stamp order -> (stamps [G] int64 ns, values [G], source): ``o.gripper_topic``'s, or the
    one joint ``is_gripper_joint`` accepts (none or several: a ``Mov3dError`` listing the joints)."""
    if o.gripper_topic is not None:
        series, source = topic_series, f"topic {o.gripper_topic}"
    else:
        names = sorted(joint_series)
        if o.gripper_joint is not None and not names:
            raise Mov3dError(f"{rec}: no joint {o.gripper_joint} on {o.joint_states_topic}; joints: "
                             f"{', '.join(sorted(joint_names)) or 'none'}; pass --gripper-joint NAME")
        if len(names) != 1:
            raise Mov3dError(f"{rec}: {'no' if not names else 'several'} joints of {o.joint_states_topic} named "
                             f"*finger* or *gripper*" + (f" ({', '.join(names)})" if names else "")
                             + f"; joints: {', '.join(sorted(joint_names)) or 'none'}; pass --gripper-joint NAME "
                               f"or --gripper-topic TOPIC")
        series, source = joint_series[names[0]], f"joint {names[0]}"
    if not series:
        raise InputError("empty", f"no gripper reading ({source})")
    series = sorted(series, key=lambda x: x[0])
    return np.array([t for t, _ in series], np.int64), np.array([v for _, v in series], np.float64), source


def scan_recording(reader, rec, o: ImportOptions, need_gripper: bool, progress=None) -> Scan:
    """Pass 1 over ``reader`` (open): every stamp, the tf tree, camera_info, the gripper signal; no image kept."""
    topics = {c.topic: c.msgtype for c in reader.connections}
    color_topic, gripper_topic = required_topics(rec, topics, o, need_gripper)
    wanted = {color_topic, o.depth_topic, o.info_topic, "/tf", "/tf_static"} | ({gripper_topic} - {None})
    conns = [c for c in reader.connections if c.topic in wanted]

    color, depth, tf = [], [], TfBuffer()
    info = None
    depth_encoding = None
    joint_series: dict = {}  # joint name -> [(stamp, value)]
    joint_names: set = set()
    topic_series: list = []  # [(receipt time, value)]
    read = 0
    for conn, t, raw in reader.messages(connections=conns):
        read += 1
        if progress is not None and read % PROGRESS_EVERY == 0:
            progress.update(PROGRESS_EVERY)
        topic = conn.topic
        if topic == o.info_topic:
            if info is None:
                info = reader.deserialize(raw, conn.msgtype)
            continue
        if topic in ("/tf", "/tf_static"):
            tf.add_message(reader.deserialize(raw, conn.msgtype), static=topic == "/tf_static")
            continue
        if topic == gripper_topic:
            msg = reader.deserialize(raw, conn.msgtype)
            if gripper_topic == o.gripper_topic:
                topic_series.append((int(t), float(msg.data)))  # headerless: receipt time
            else:
                s = stamp_ns(msg.header, t)
                for name, pos in zip(msg.name, np.asarray(msg.position, np.float64)):
                    joint_names.add(name)
                    if is_gripper_joint(name, o):
                        joint_series.setdefault(name, []).append((s, float(pos)))
            continue
        msg = reader.deserialize(raw, conn.msgtype)
        if topic == color_topic:
            raw_image = conn.msgtype == IMAGE
            if raw_image and msg.encoding.lower() not in COLOR_CHANNELS:
                decode_color(msg, conn.msgtype)  # the unsupported-encoding error
            color.append((stamp_ns(msg.header, t), (int(msg.width), int(msg.height)) if raw_image else None))
        else:  # depth
            if depth_encoding is None:
                depth_encoding = msg.encoding
                depth_scale_of(depth_encoding, o.depth_scale)  # the unsupported-encoding error
            depth.append((stamp_ns(msg.header, t), (int(msg.width), int(msg.height))))
    if progress is not None and read % PROGRESS_EVERY:
        progress.update(read % PROGRESS_EVERY)

    for what, topic, n in (("colour", color_topic, len(color)), ("depth", o.depth_topic, len(depth)),
                           ("camera_info", o.info_topic, int(info is not None))):
        if n == 0:
            raise InputError("empty", f"the {what} topic {topic} holds no messages")
    K = np.asarray(info.k if hasattr(info, "k") else info.K, np.float64).reshape(3, 3)
    dist = np.asarray(info.d if hasattr(info, "d") else info.D, np.float64)
    if dist.size and np.abs(dist).max() > 1e-6:
        log.warning("%s: camera_info has distortion %s; images are used as they are (not undistorted)", rec,
                    np.round(dist, 4).tolist())
    width, height = int(info.width), int(info.height)
    camera_frame = frame_id(info.header.frame_id) or CAMERA_FRAME
    for what, topic, items in (("colour", color_topic, color), ("depth", o.depth_topic, depth)):
        for _, size in items:
            if size:
                check_size(rec, what, topic, *size, width, height, o.info_topic)

    times = values = np.zeros(0)
    source = ""
    if need_gripper:
        times, values, source = gripper_series(rec, o, topic_series, joint_series, joint_names)
    gripper_bool = gripper_topic is not None and topics[gripper_topic] == "std_msgs/msg/Bool"
    return Scan(color_topic, topics[color_topic], np.array([s for s, _ in color], np.int64),
                np.array([s for s, _ in depth], np.int64), depth_encoding, K, width, height, camera_frame, tf,
                times, values, source, gripper_bool, read)


def pair_stamps(a: np.ndarray, b: np.ndarray, max_skew_ns: int) -> list[tuple[int, int]]:
    """One-to-one pairs (i, j) of stamps with |a_i - b_j| <= max_skew_ns, the nearest first (ties: the earlier
    index), sorted by a's stamp. a [Na], b [Nb] int64 ns."""
    a, b = np.asarray(a, np.int64), np.asarray(b, np.int64)
    order = np.argsort(b, kind="stable")
    bs = b[order]
    cands = []
    for i, s in enumerate(a.tolist()):
        lo = int(np.searchsorted(bs, s - max_skew_ns, side="left"))
        hi = int(np.searchsorted(bs, s + max_skew_ns, side="right"))
        cands.extend((abs(int(bs[k]) - s), i, int(order[k])) for k in range(lo, hi))
    cands.sort()
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in cands:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs, key=lambda p: (int(a[p[0]]), p[0]))

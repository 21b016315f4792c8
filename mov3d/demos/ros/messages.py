"""A recording's messages: the bag reader, header stamps, frame names, and the colour and depth decoders.

Bags are read through ``rosbags.highlevel.AnyReader`` (pure Python, no ROS install; ``pip install 'mov3d[robot]'``):
ROS 1 ``.bag`` files carry their message definitions, ROS 2 bag folders without them use the Humble types.

    colour  sensor_msgs/Image rgb8, bgr8, rgba8, bgra8, mono8, or sensor_msgs/CompressedImage (JPEG/PNG)
            -> (H, W, 3) uint8 RGB
    depth   sensor_msgs/Image 16UC1 millimetres or 32FC1 metres (``depth_scale``: metres per unit for other units)
            -> (H, W) float32 metres, 0 = no reading (0, NaN, inf and negative values)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mov3d.errors import Mov3dError

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
GRIPPER_TYPES = ("std_msgs/msg/Bool", "std_msgs/msg/Float32", "std_msgs/msg/Float64")
COLOR_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}
DEPTH_DTYPES = {"16uc1": "u2", "mono16": "u2", "32fc1": "f4"}
DEFAULT_DEPTH_SCALE = {"16uc1": 0.001, "mono16": 0.001, "32fc1": 1.0}  # metres per unit


def require_rosbags() -> None:
    try:
        import rosbags.highlevel  # noqa: F401
    except ImportError as e:  # pragma: no cover - the robot extra
        raise Mov3dError(f"reading ROS bags needs rosbags ({e}): pip install 'mov3d[robot]'") from None


def open_reader(recording: Path):
    """An (unopened) AnyReader: ROS 2 bags without embedded definitions use the Humble message types."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    return AnyReader([Path(recording)], default_typestore=get_typestore(Stores.ROS2_HUMBLE))


def message_count(recording: Path) -> int:
    """The messages a recording holds (0 when it does not open: it fails, and is reported, when imported)."""
    try:
        with open_reader(recording) as reader:
            return int(reader.message_count)
    except Exception:  # noqa: BLE001 - an unreadable recording is reported by its import
        return 0


def stamp_ns(header, receipt_ns: int = 0) -> int:
    """A header's stamp in nanoseconds since the epoch; ``receipt_ns`` when the publisher left it at zero."""
    t = int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)
    return t if t != 0 else int(receipt_ns)


def frame_id(name: str) -> str:
    """A tf frame's name as tf2 spells it: ROS 1's ``/base_link`` is ``base_link``."""
    return str(name).lstrip("/")


def decode_color(msg, msgtype: str) -> np.ndarray:
    """A sensor_msgs Image (rgb8, bgr8, rgba8, bgra8, mono8) or CompressedImage (JPEG, PNG) -> (H, W, 3) uint8 RGB."""
    if msgtype == COMPRESSED:
        import io

        from PIL import Image

        with Image.open(io.BytesIO(np.asarray(msg.data, np.uint8).tobytes())) as im:
            return np.asarray(im.convert("RGB"))
    enc = msg.encoding.lower()
    c = COLOR_CHANNELS.get(enc)
    if c is None:
        raise Mov3dError(f"colour encoding {msg.encoding!r} is not supported (rgb8, bgr8, rgba8, bgra8, mono8, or "
                         f"a sensor_msgs/CompressedImage JPEG/PNG)")
    h, w = int(msg.height), int(msg.width)
    px = np.asarray(msg.data, np.uint8).reshape(h, int(msg.step))[:, :w * c].reshape(h, w, c)  # [H, W, C]
    if enc == "bgr8":
        px = px[..., ::-1]
    elif enc == "rgba8":
        px = px[..., :3]
    elif enc == "bgra8":
        px = px[..., 2::-1]
    elif enc == "mono8":
        px = np.repeat(px, 3, axis=2)
    return np.ascontiguousarray(px)


def depth_scale_of(encoding: str, depth_scale: float | None) -> float:
    """Metres per depth unit: ``depth_scale``, else 0.001 for 16UC1 (millimetres) and 1.0 for 32FC1 (metres)."""
    enc = encoding.lower()
    if enc not in DEPTH_DTYPES:
        raise Mov3dError(f"depth encoding {encoding!r} is not supported (16UC1 millimetres, 32FC1 metres)")
    return float(depth_scale) if depth_scale is not None else DEFAULT_DEPTH_SCALE[enc]


def decode_depth(msg, depth_scale: float | None = None) -> np.ndarray:
    """A sensor_msgs Image 16UC1 / 32FC1 -> (H, W) float32 metres = value * scale; 0, NaN, inf, < 0 -> 0."""
    scale = depth_scale_of(msg.encoding, depth_scale)
    dt = np.dtype(DEPTH_DTYPES[msg.encoding.lower()]).newbyteorder(">" if msg.is_bigendian else "<")
    h, w = int(msg.height), int(msg.width)
    rows = np.asarray(msg.data, np.uint8).reshape(h, int(msg.step))[:, :w * dt.itemsize]
    d = np.ascontiguousarray(rows).view(dt).reshape(h, w).astype(np.float64) * scale  # [H, W] metres
    return np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)

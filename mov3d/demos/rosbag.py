"""Import robot demonstrations recorded as ROS bags: one recording -> one episode (``mov3d demos import``).

A recording is a ROS 1 ``.bag`` file or a ROS 2 bag folder (sqlite3 or MCAP storage), read through
``rosbags.highlevel.AnyReader`` (pure Python, no ROS install; ``pip install 'mov3d[robot]'``). It holds

    colour      ``color_topic``  sensor_msgs/Image rgb8, bgr8, rgba8, bgra8, mono8, or sensor_msgs/CompressedImage
                (JPEG/PNG; on ``color_topic`` itself or, when that topic is absent, on ``color_topic + "/compressed"``,
                image_transport's name)
    depth       ``depth_topic``  sensor_msgs/Image 16UC1 millimetres or 32FC1 metres (``depth_scale``: metres per
                unit for other units); 0, NaN, inf = no reading, stored as 0. It must be aligned to the colour
                camera (realsense2_camera's ``aligned_depth_to_color``): the same size as camera_info says.
    intrinsics  ``info_topic``   sensor_msgs/CameraInfo: K (the first message's; distortion is not undone) and
                ``header.frame_id``, the camera's optical frame (x right, y down, z forward)
    poses       /tf, /tf_static  tf2_msgs/TFMessage
    gripper     ``/joint_states`` (sensor_msgs/JointState) or ``gripper_topic`` (std_msgs Bool/Float32/Float64)

Defaults are realsense2_camera's ROS 2 topics and the ROS-Industrial frame names (``base_link``, ``tool0``: the
tool flange frame of ROS-Industrial robot descriptions; a Franka's is ``panda_hand``). The robot's base frame is
the episode's world frame.

Per recording (two passes over the bag, so memory stays flat):

1. read every header stamp of the colour and depth images, the tf tree, the gripper signal and camera_info, keeping
   no image. Colour and depth are paired by header stamp: nearest first, one-to-one, within ``max_skew`` seconds;
   unpaired images are dropped and counted. Each pair is stamped with its colour image's header stamp (never the
   bag's receipt time; a header left at stamp 0 by its publisher falls back to the receipt time).
2. At each pair's stamp: the camera's pose ``T_base_optical`` and the end effector's ``T_base_ee`` from the tf
   buffer (static edges, plus the time series of dynamic edges interpolated at the stamp: translation linearly,
   rotation by slerp, ``transforms.interpolate``; a chain may run through the tree in either direction, so a wrist
   camera moves with the arm); pairs outside a dynamic edge's time range are dropped and counted. The gripper's
   value at the stamp is the latest message at or before it (JointState: header stamps; headerless std_msgs:
   receipt times); pairs before the first reading are dropped and counted.
   Open or closed:

   - a joint or a Float topic: ``value > threshold`` is open, or ``value < threshold`` when
     ``gripper_closes_increasing`` (Robotiq 2F-85's ``finger_joint`` grows as it closes; a Franka's
     ``panda_finger_joint1`` grows as it opens, the default). ``threshold``: ``gripper_threshold``, else the
     midpoint of the value's range over the recording; a value that never changes reads as open (with a warning).
   - a Bool topic: ``True`` = closed (a "grasp" command), ``False`` = open; threshold and direction do not apply.
3. Frame 0 (the first usable pair) is the initial observation; ``keyframe_indices(ee_pos, gripper_open)`` over
   frames 1..end gives the keyframes (their indices + 1), as ``mov3d demos generate`` finds them on a Meta-World
   trajectory (``mov3d.sim.generate``). The episode stores frame 0 and one frame per keyframe, decoding only those
   images (the second pass): gripper pose (position + quaternion x, y, z, w of ``T_base_ee``), gripper open 1/0, and
   one camera ``"camera"`` (``transforms.camera_from_ros``: mov3d's OpenGL-convention intrinsics and extrinsics;
   depth stored between near 0 and far max(10 m, the largest depth + 1 m)). ``meta.json`` records the source
   (``"rosbag"``), the recording (as given), its name and size, the keyframe steps, the stamps of the stored frames,
   the counts and the options.

Calibration file (``calibration``, ``--calibration FILE``): the camera's pose when the recording has no tf chain from
the base frame to the camera, as ``T_parent_child`` with ``p_parent = T p_child``. One of

- a text file holding a 4 x 4 matrix (``np.loadtxt``: four rows of four numbers; its last row 0 0 0 1);
- JSON or YAML (``.json``, ``.yaml``, ``.yml``) with ``translation: [x, y, z]`` (metres) and ``rotation: [x, y, z, w]``
  (a unit quaternion), or easy_handeye's ``transformation: {x, y, z, qx, qy, qz, qw}``, and optionally
  ``parent_frame`` and ``child_frame`` (easy_handeye's ``parameters`` ``robot_base_frame`` (or, eye-in-hand,
  ``robot_effector_frame``) and ``tracking_base_frame`` are read too). Defaults: the base frame, and the camera's
  optical frame (camera_info's ``header.frame_id``). Example::

      {"parent_frame": "base_link", "child_frame": "camera_link",
       "translation": [0.5, 0.0, 0.6], "rotation": [0.0, 0.3827, 0.0, 0.9239]}

It enters the tf buffer as one static edge ``parent_frame -> child_frame``, so a hand-eye calibration of
``base_link -> camera_link`` plus the driver's static ``camera_link -> camera_color_optical_frame`` completes the
chain. A recording whose tf tree already places the camera uses the tree (the file is ignored, with a warning).

Bad input: a missing topic or frame is a ``Mov3dError`` naming it and what the recording has (the CLI exits 2); a
recording that does not read (truncated, corrupt) or has no usable frame is a row of ``OUT/failures.parquet``
(``FAILURES_SCHEMA``, source ``rosbag``, stage ``import``) and the other recordings are still imported. Resumable:
a recording whose name and size an episode's ``meta.json`` already records is skipped; new ones take the next
episode numbers, in natural order (``episode2`` before ``episode10``).
"""

from __future__ import annotations

import json
import logging
import math
import shutil
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mov3d.demos.bagfile import CAMERA_FRAME, COLOR_TOPIC, DEPTH_TOPIC, INFO_TOPIC, JOINT_STATES_TOPIC
from mov3d.demos.format import Episode, Frame, write_episode
from mov3d.demos.keyframes import keyframe_indices, rule_options
from mov3d.demos.transforms import camera_from_ros, interpolate, invert, make_transform, split_transform
from mov3d.errors import InputError, Mov3dError

log = logging.getLogger(__name__)

CAMERA_NAME = "camera"  # the episode's one camera
DEPTH_NEAR, DEPTH_FAR = 0.0, 10.0  # metres: the stored depth range (far grows to the largest depth + 1 m)
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
GRIPPER_TYPES = ("std_msgs/msg/Bool", "std_msgs/msg/Float32", "std_msgs/msg/Float64")
COLOR_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}
DEPTH_DTYPES = {"16uc1": "u2", "mono16": "u2", "32fc1": "f4"}
DEFAULT_DEPTH_SCALE = {"16uc1": 0.001, "mono16": 0.001, "32fc1": 1.0}  # metres per unit
PROGRESS_EVERY = 500  # messages between progress updates


@dataclass
class ImportOptions:
    """What to read from a recording (see the module docstring for each rule)."""

    color_topic: str = COLOR_TOPIC
    depth_topic: str = DEPTH_TOPIC
    info_topic: str = INFO_TOPIC
    base_frame: str = "base_link"  # the world frame of the episode
    ee_frame: str = "tool0"  # ROS-Industrial's tool frame (a Franka: panda_hand)
    calibration: Path | None = None  # base -> camera file, used when the tf tree does not place the camera
    gripper_joint: str | None = None  # None: the one joint of /joint_states named *finger* or *gripper*
    gripper_topic: str | None = None  # a std_msgs Bool (True = closed) or Float32/Float64 topic instead
    gripper_threshold: float | None = None  # None: the midpoint of the value's range over the recording
    gripper_closes_increasing: bool = False  # Robotiq 2F-85: True; Franka (grows as it opens): False
    max_skew: float = 0.020  # seconds: colour/depth pairing tolerance
    depth_scale: float | None = None  # metres per depth unit; None: 0.001 for 16UC1, 1.0 for 32FC1
    joint_states_topic: str = JOINT_STATES_TOPIC
    keyframes: str = "pause"  # the keyframe rule (mov3d.demos.keyframes.KEYFRAME_RULES): pause | via

    def as_dict(self) -> dict:
        """The options as JSON values (the calibration path as a string)."""
        d = asdict(self)
        d["calibration"] = None if self.calibration is None else str(self.calibration)
        return d

    def check(self) -> None:
        if not self.max_skew >= 0:
            raise Mov3dError(f"--max-skew {self.max_skew}: a tolerance in seconds, >= 0")
        if self.depth_scale is not None and not self.depth_scale > 0:
            raise Mov3dError(f"--depth-scale {self.depth_scale}: metres per depth unit, > 0")
        rule_options(self.keyframes)  # a named rule
        if self.calibration is not None and not Path(self.calibration).is_file():
            raise Mov3dError(f"--calibration {self.calibration}: no such file")


@dataclass
class RecordingFrame:
    """One decoded colour/depth pair of a recording (``read_frame``)."""

    rgb: np.ndarray  # [H, W, 3] uint8
    depth: np.ndarray  # [H, W] float32 metres, 0 = no reading
    intrinsics: np.ndarray  # [3, 3] camera_info K (ROS: a pixel's centre at integer coordinates)
    camera_to_base: np.ndarray  # [4, 4] T_base_optical: optical-frame points -> base frame
    stamp_ns: int  # the colour image's header stamp
    camera_frame: str = CAMERA_FRAME


@dataclass
class ImportSummary:
    """What ``import_recordings`` did; ``lines()`` is what ``mov3d demos import`` prints."""

    out: Path
    task: str
    imported: list = field(default_factory=list)  # (recording, episode number, frames, keyframes)
    skipped: list = field(default_factory=list)  # (recording, episode number): imported by an earlier run
    failures: list = field(default_factory=list)  # FAILURES_SCHEMA rows of recordings that do not import
    frames: int = 0  # usable frames (paired, posed, with a gripper reading) over the imported recordings
    dropped_unpaired: int = 0  # colour + depth images with no partner within max_skew
    dropped_no_pose: int = 0  # pairs outside the time range of the tf chain to the camera or the end effector
    dropped_no_gripper: int = 0  # pairs before the first gripper reading
    max_skew: float = ImportOptions.max_skew

    @property
    def episodes(self) -> int:
        return len(self.imported)

    @property
    def keyframes(self) -> int:
        return sum(k for *_, k in self.imported)

    def lines(self) -> list[str]:
        """Per imported recording its episode, frames and keyframes; the recordings skipped as already imported;
        the dropped frames; the recordings that failed."""
        episodes = Path(self.out) / self.task / "all_variations" / "episodes"
        out = [f"episode{n}: {rec}: {frames} frames, {keys} keyframes" for rec, n, frames, keys in self.imported]
        if self.skipped:
            out.append(f"{len(self.skipped)} already imported, skipped: "
                       + ", ".join(f"{rec} (episode{n})" for rec, n in self.skipped))
        if self.imported:
            out.append(f"dropped: {self.dropped_unpaired} unpaired colour/depth images (max skew "
                       f"{1000 * self.max_skew:g} ms), {self.dropped_no_pose} frames outside the tf time range, "
                       f"{self.dropped_no_gripper} before the first gripper reading")
        for f in self.failures:
            out.append(f"failed: {f['path']}: {f['error_type']}: {f['message']}")
        if self.failures:
            out.append(f"{len(self.failures)} recordings failed (rows in {Path(self.out) / 'failures.parquet'})")
        out.append(f"{self.episodes} episodes imported ({self.frames} frames, {self.keyframes} keyframes) into "
                   f"{episodes}")
        return out


# -- reading ---------------------------------------------------------------------------------------------------------

def _require_rosbags():
    try:
        import rosbags.highlevel  # noqa: F401
    except ImportError as e:  # pragma: no cover - the robot extra
        raise Mov3dError(f"reading ROS bags needs rosbags ({e}): pip install 'mov3d[robot]'") from None


def _reader(recording: Path):
    """An (unopened) AnyReader: ROS 2 bags without embedded definitions use the Humble message types."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    return AnyReader([Path(recording)], default_typestore=get_typestore(Stores.ROS2_HUMBLE))


def recording_name(recording: Path) -> str:
    """A recording's name: the bag file's or the bag folder's."""
    return Path(recording).name


def recording_size(recording: Path) -> int:
    """Bytes: the ``.bag`` file's size, or the sum over a bag folder's files."""
    p = Path(recording)
    if p.is_dir():
        return sum(f.stat().st_size for f in sorted(p.rglob("*")) if f.is_file())
    return p.stat().st_size


def stamp_ns(header, receipt_ns: int = 0) -> int:
    """A header's stamp in nanoseconds since the epoch; ``receipt_ns`` when the publisher left it at zero."""
    t = int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)
    return t if t != 0 else int(receipt_ns)


def _frame_id(name: str) -> str:
    return str(name).lstrip("/")  # ROS 1's "/base_link" is tf2's "base_link"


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


# -- tf --------------------------------------------------------------------------------------------------------------

class TfBuffer:
    """A tf tree read from a recording: static edges and the time series of dynamic ones.

    An edge ``parent -> child`` holds ``T_parent_child`` (p_parent = T p_child). ``lookup(target, source, t)`` is
    ``T_target_source`` at stamp t: the product along the tree's path from target to source, an edge walked
    child -> parent contributing its inverse, a dynamic edge interpolated between the samples around t (translation
    linear, rotation slerp) and None outside its samples' time range."""

    def __init__(self):
        self.static: dict = {}  # (parent, child) -> [4, 4]
        self._samples: dict = {}  # (parent, child) -> list of (stamp ns, [4, 4])
        self._series: dict = {}  # (parent, child) -> (stamps [S], transforms [S, 4, 4]), sorted by stamp
        self._paths: dict = {}

    def add(self, parent: str, child: str, T, stamp: int = 0, static: bool = False) -> None:
        edge = (_frame_id(parent), _frame_id(child))
        if static:
            self.static[edge] = np.asarray(T, np.float64)
        else:
            self._samples.setdefault(edge, []).append((int(stamp), np.asarray(T, np.float64)))
            self._series.pop(edge, None)
        self._paths.clear()

    def add_message(self, msg, static: bool) -> None:
        """Every transform of a tf2_msgs/TFMessage."""
        for tr in msg.transforms:
            r, t = tr.transform.rotation, tr.transform.translation
            T = make_transform([t.x, t.y, t.z], [r.x, r.y, r.z, r.w])
            self.add(tr.header.frame_id, tr.child_frame_id, T, stamp_ns(tr.header), static)

    @property
    def edges(self) -> set:
        return set(self.static) | set(self._samples)

    @property
    def frames(self) -> set:
        return {f for e in self.edges for f in e}

    def _edge_series(self, edge):
        if edge not in self._series:
            s = sorted(self._samples[edge], key=lambda x: x[0])
            self._series[edge] = (np.array([x[0] for x in s], np.int64), np.stack([x[1] for x in s]))
        return self._series[edge]

    def path(self, target: str, source: str) -> list | None:
        """The tree's path from ``target`` to ``source`` as [(parent, child, walked parent -> child)], or None."""
        target, source = _frame_id(target), _frame_id(source)
        key = (target, source)
        if key not in self._paths:
            adj: dict = {}
            for p, c in sorted(self.edges):
                adj.setdefault(p, []).append((c, (p, c), True))
                adj.setdefault(c, []).append((p, (p, c), False))
            prev = {target: None}
            queue = deque([target])
            while queue:  # breadth first: the shortest chain
                f = queue.popleft()
                for g, edge, down in adj.get(f, ()):
                    if g not in prev:
                        prev[g] = (f, edge, down)
                        queue.append(g)
            if source not in prev:
                self._paths[key] = None
            else:
                steps, f = [], source
                while prev[f] is not None:
                    f_prev, edge, down = prev[f]
                    steps.append((edge[0], edge[1], down))
                    f = f_prev
                self._paths[key] = steps[::-1]
        return self._paths[key]

    def edge_at(self, edge, stamp: int) -> np.ndarray | None:
        """``T_parent_child`` of one edge at ``stamp`` (ns), None outside a dynamic edge's time range."""
        if edge not in self._samples:
            return self.static[edge]
        stamps, Ts = self._edge_series(edge)
        i = int(np.searchsorted(stamps, stamp, side="left"))
        if i < len(stamps) and stamps[i] == stamp:
            return Ts[i]
        if i == 0 or i == len(stamps):
            return None
        alpha = (stamp - stamps[i - 1]) / float(stamps[i] - stamps[i - 1])
        return interpolate(Ts[i - 1], Ts[i], alpha)

    def lookup(self, target: str, source: str, stamp: int) -> np.ndarray | None:
        """``T_target_source`` (4 x 4) at ``stamp`` (ns): maps ``source`` coordinates into ``target``'s."""
        steps = self.path(target, source)
        if steps is None:
            return None
        T = np.eye(4)
        for parent, child, down in steps:
            E = self.edge_at((parent, child), stamp)
            if E is None:
                return None
            T = T @ (E if down else invert(E))
        return T

    def gap(self, target: str, source: str) -> str:
        """Why no chain joins ``target`` and ``source``: the frames missing from the tree, or its two parts."""
        frames = self.frames
        missing = [f for f in dict.fromkeys((_frame_id(target), _frame_id(source))) if f not in frames]
        present = ", ".join(sorted(frames)) or "none: the recording has no /tf or /tf_static messages"
        if missing:
            verb = "is" if len(missing) == 1 else "are"
            return f"{' and '.join(missing)} {verb} not in the tf tree (frames: {present})"
        return f"{target} and {source} are in separate tf trees (frames: {present})"


def load_calibration(path: Path, base_frame: str, camera_frame: str) -> tuple[str, str, np.ndarray]:
    """A calibration file (module docstring) -> (parent frame, child frame, ``T_parent_child`` 4 x 4)."""
    path = Path(path)
    parent, child = base_frame, camera_frame
    try:
        if path.suffix.lower() in (".json", ".yaml", ".yml"):
            text = path.read_text()
            if path.suffix.lower() == ".json":
                doc = json.loads(text)
            else:
                from ruamel.yaml import YAML  # a dependency of rosbags

                doc = YAML(typ="safe").load(text)
            if not isinstance(doc, dict):
                raise ValueError("expected a mapping with translation + rotation or transformation")
            params = doc.get("parameters") or {}
            parent = doc.get("parent_frame") or (params.get("robot_effector_frame") if params.get("eye_on_hand")
                                                 else params.get("robot_base_frame")) or parent
            child = doc.get("child_frame") or params.get("tracking_base_frame") or child
            if "transformation" in doc:  # easy_handeye
                tr = doc["transformation"]
                t = [tr["x"], tr["y"], tr["z"]]
                q = [tr["qx"], tr["qy"], tr["qz"], tr["qw"]]
            else:
                t, q = doc["translation"], doc["rotation"]
            t, q = np.asarray(t, np.float64).reshape(3), np.asarray(q, np.float64).reshape(4)
            if not abs(np.linalg.norm(q) - 1.0) < 1e-3:
                raise ValueError(f"rotation {q.tolist()} is not a unit quaternion [x, y, z, w]")
            T = make_transform(t, q)
        else:
            T = np.loadtxt(path, dtype=np.float64, ndmin=2)
            if T.shape != (4, 4):
                raise ValueError(f"a {T.shape[0]} x {T.shape[1]} matrix, expected 4 x 4")
            R = T[:3, :3]
            if not (np.allclose(R @ R.T, np.eye(3), atol=1e-4) and np.allclose(T[3], [0, 0, 0, 1])
                    and np.linalg.det(R) > 0):
                raise ValueError("not a rigid transform (rotation block not orthonormal, or last row not 0 0 0 1)")
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise Mov3dError(f"--calibration {path}: {type(e).__name__}: {e} (a 4 x 4 matrix as text, or JSON/YAML with "
                         f"translation [x, y, z] + rotation [x, y, z, w])") from None
    if not np.all(np.isfinite(T)):
        raise Mov3dError(f"--calibration {path}: non-finite values")
    return _frame_id(parent), _frame_id(child), T


# -- pass 1: stamps, tf, gripper, intrinsics -------------------------------------------------------------------------

@dataclass
class _Scan:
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


def _topics_line(topics: dict) -> str:
    return ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"


def _missing_topic(rec, what: str, topic: str, topics: dict, option: str) -> Mov3dError:
    return Mov3dError(f"{rec}: the {what} topic {topic} is not in the recording; topics present: "
                      f"{_topics_line(topics)}; pass {option} TOPIC")


def _check_size(rec, what: str, topic: str, w: int, h: int, scan_w: int, scan_h: int, info_topic: str) -> None:
    if (w, h) != (scan_w, scan_h):
        raise Mov3dError(f"{rec}: {what} images on {topic} are {w}x{h} but camera_info on {info_topic} says "
                         f"{scan_w}x{scan_h}: colour and depth must be aligned to one camera; record the depth "
                         f"aligned to colour ({DEPTH_TOPIC}, realsense2_camera align_depth.enable:=true) and pass "
                         f"it with --depth-topic")


def _scan(reader, rec, o: ImportOptions, need_gripper: bool, progress=None) -> _Scan:
    """Pass 1 over ``reader`` (open): every stamp, the tf tree, camera_info, the gripper signal; no image kept."""
    topics = {c.topic: c.msgtype for c in reader.connections}
    color_topic = o.color_topic
    if color_topic not in topics and color_topic + "/compressed" in topics:
        color_topic += "/compressed"
    for what, topic, option in (("colour", color_topic, "--color-topic"), ("depth", o.depth_topic, "--depth-topic"),
                                ("camera_info", o.info_topic, "--info-topic")):
        if topic not in topics:
            raise _missing_topic(rec, what, topic, topics, option)
    if topics[color_topic] not in (IMAGE, COMPRESSED):
        raise Mov3dError(f"{rec}: the colour topic {color_topic} carries {topics[color_topic]}, not {IMAGE} or "
                         f"{COMPRESSED}")
    if topics[o.depth_topic] != IMAGE:
        raise Mov3dError(f"{rec}: the depth topic {o.depth_topic} carries {topics[o.depth_topic]}, not {IMAGE} "
                         f"(16UC1 millimetres or 32FC1 metres)")
    gripper_topic = None
    if need_gripper:
        if o.gripper_topic is not None:
            if o.gripper_topic not in topics:
                raise _missing_topic(rec, "gripper", o.gripper_topic, topics, "--gripper-topic")
            if topics[o.gripper_topic] not in GRIPPER_TYPES:
                raise Mov3dError(f"{rec}: the gripper topic {o.gripper_topic} carries {topics[o.gripper_topic]}; "
                                 f"expected one of {', '.join(GRIPPER_TYPES)}")
            gripper_topic = o.gripper_topic
        elif o.joint_states_topic not in topics:
            raise Mov3dError(f"{rec}: the joint states topic {o.joint_states_topic} is not in the recording; topics "
                             f"present: {_topics_line(topics)}; pass --gripper-topic TOPIC (std_msgs Bool or Float) "
                             f"or --joint-states-topic TOPIC")
        else:
            gripper_topic = o.joint_states_topic
    wanted = {color_topic, o.depth_topic, o.info_topic, "/tf", "/tf_static"} | ({gripper_topic} - {None})
    conns = [c for c in reader.connections if c.topic in wanted]

    color, depth, tf = [], [], TfBuffer()
    info = None
    depth_encoding = None
    joint_series: dict = {}  # joint name -> [(stamp, value)]
    joint_names: set = set()
    topic_series: list = []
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
                    if (o.gripper_joint is not None and name == o.gripper_joint) or (
                            o.gripper_joint is None and ("finger" in name.lower() or "gripper" in name.lower())):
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
    camera_frame = _frame_id(info.header.frame_id) or CAMERA_FRAME
    for what, topic, items in (("colour", color_topic, color), ("depth", o.depth_topic, depth)):
        for _, size in items:
            if size:
                _check_size(rec, what, topic, *size, width, height, o.info_topic)

    gripper_bool, source = False, ""
    times = values = np.zeros(0)
    if need_gripper:
        if gripper_topic == o.gripper_topic:
            series, source = topic_series, f"topic {o.gripper_topic}"
            gripper_bool = topics[o.gripper_topic] == "std_msgs/msg/Bool"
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
        times = np.array([s for s, _ in series], np.int64)
        values = np.array([v for _, v in series], np.float64)
    return _Scan(color_topic, topics[color_topic], np.array([s for s, _ in color], np.int64),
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


def _place_camera(rec, scan: _Scan, o: ImportOptions) -> str:
    """Make sure the tf buffer places the camera (adding the calibration when it does not); returns the source."""
    base, cam = _frame_id(o.base_frame), scan.camera_frame
    if scan.tf.path(base, cam) is not None:
        if o.calibration is not None:
            log.warning("%s: the tf tree places %s; --calibration %s is not used", rec, cam, o.calibration)
        return "tf"
    gap = scan.tf.gap(base, cam)
    if o.calibration is None:
        raise Mov3dError(f"{rec}: no tf chain from {base} to the camera frame {cam} (camera_info's frame_id): {gap}; "
                         f"pass --calibration FILE (a base -> camera transform) to place the camera")
    parent, child, T = load_calibration(o.calibration, base, cam)
    scan.tf.add(parent, child, T, static=True)
    if scan.tf.path(base, cam) is None:
        raise Mov3dError(f"{rec}: the calibration {o.calibration} ({parent} -> {child}) does not complete the chain "
                         f"from {base} to the camera frame {cam}: {scan.tf.gap(base, cam)}")
    return "calibration"


def gripper_open(values: np.ndarray, threshold: float | None, closes_increasing: bool, is_bool: bool) -> tuple:
    """Gripper readings [N] -> (open [N] 1.0/0.0, threshold used) by the rule of the module docstring."""
    v = np.asarray(values, np.float64)
    if is_bool:
        return np.where(v > 0.5, 0.0, 1.0), None  # True = closed
    if threshold is None:
        lo, hi = (float(v.min()), float(v.max())) if v.size else (0.0, 0.0)
        if hi - lo <= 1e-9:
            log.warning("the gripper value stays at %g over the recording: read as open (pass --gripper-threshold "
                        "to decide)", lo)
            return np.ones(len(v)), None
        threshold = 0.5 * (lo + hi)
    is_open = v < threshold if closes_increasing else v > threshold
    return is_open.astype(np.float64), float(threshold)


@dataclass
class _Track:
    """The usable frames of a recording, in time order."""

    color_idx: list  # [N] colour message index
    depth_idx: list  # [N] depth message index
    stamps: list  # [N] ns
    ee: np.ndarray  # [N, 4, 4] T_base_ee
    cam: np.ndarray  # [N, 4, 4] T_base_optical
    open: np.ndarray  # [N] 1.0 / 0.0
    counts: dict
    threshold: float | None


def _track(rec, scan: _Scan, o: ImportOptions) -> _Track:
    base, ee, cam = _frame_id(o.base_frame), _frame_id(o.ee_frame), scan.camera_frame
    if scan.tf.path(base, ee) is None:
        raise Mov3dError(f"{rec}: no tf chain from {base} to the end effector {ee}: {scan.tf.gap(base, ee)}; pass "
                         f"--ee-frame FRAME (ROS-Industrial: tool0; Franka: panda_hand) or --base-frame FRAME")
    pairs = pair_stamps(scan.color, scan.depth, int(round(o.max_skew * 1e9)))
    reading = np.searchsorted(scan.gripper_times, scan.color[[i for i, _ in pairs]], side="right") - 1
    opened, threshold = gripper_open(scan.gripper_values, o.gripper_threshold, o.gripper_closes_increasing,
                                     scan.gripper_bool)
    ci, di, st, E, C, g = [], [], [], [], [], []
    no_pose = no_gripper = 0
    for (i, j), r in zip(pairs, reading.tolist()):
        s = int(scan.color[i])
        T_ee, T_cam = scan.tf.lookup(base, ee, s), scan.tf.lookup(base, cam, s)
        if T_ee is None or T_cam is None:
            no_pose += 1
            continue
        if r < 0:
            no_gripper += 1
            continue
        ci.append(i)
        di.append(j)
        st.append(s)
        E.append(T_ee)
        C.append(T_cam)
        g.append(float(opened[r]))
    counts = {"color": len(scan.color), "depth": len(scan.depth), "paired": len(pairs),
              "unpaired_color": len(scan.color) - len(pairs), "unpaired_depth": len(scan.depth) - len(pairs),
              "no_pose": no_pose, "no_gripper": no_gripper, "frames": len(st)}
    if len(st) < 2:
        raise InputError("empty", f"{len(st)} usable frames (need 2: the initial observation and a keyframe): "
                                  f"{counts['paired']} colour/depth pairs within {o.max_skew} s of "
                                  f"{counts['color']} colour and {counts['depth']} depth images, {no_pose} outside "
                                  f"the tf time range, {no_gripper} before the first gripper reading")
    return _Track(ci, di, st, np.stack(E), np.stack(C), np.array(g), counts, threshold)


# -- pass 2: decode the stored frames --------------------------------------------------------------------------------

def _decode(reader, rec, scan: _Scan, o: ImportOptions, color_idx: list, depth_idx: list) -> tuple[dict, dict]:
    """Pass 2: decode only the colour messages ``color_idx`` and the depth messages ``depth_idx`` (indices in each
    topic's message order) -> ({index: [H, W, 3] uint8}, {index: [H, W] float32 m})."""
    want_c, want_d = set(color_idx), set(depth_idx)
    colors, depths = {}, {}
    n_c = n_d = 0
    conns = [c for c in reader.connections if c.topic in (scan.color_topic, o.depth_topic)]
    for conn, _, raw in reader.messages(connections=conns):
        if conn.topic == scan.color_topic:
            if n_c in want_c:
                rgb = decode_color(reader.deserialize(raw, conn.msgtype), conn.msgtype)
                _check_size(rec, "colour", scan.color_topic, rgb.shape[1], rgb.shape[0], scan.width, scan.height,
                            o.info_topic)
                colors[n_c] = rgb
            n_c += 1
        else:
            if n_d in want_d:
                depths[n_d] = decode_depth(reader.deserialize(raw, conn.msgtype), o.depth_scale)
            n_d += 1
        if len(colors) == len(want_c) and len(depths) == len(want_d):
            break
    return colors, depths


# -- one recording -> one episode ------------------------------------------------------------------------------------

def _import_one(rec: Path, folder: Path, task: str, description: str, o: ImportOptions, progress, total: int) -> dict:
    with _reader(rec) as reader:
        scan = _scan(reader, rec, o, need_gripper=True, progress=progress)
        if progress is not None and total > scan.read:
            progress.update(total - scan.read)  # the messages of the topics not read
        pose_source = _place_camera(rec, scan, o)
        tr = _track(rec, scan, o)
        ee_pos = tr.ee[:, :3, 3]  # [N, 3]
        keys = keyframe_indices(ee_pos[1:], tr.open[1:], **rule_options(o.keyframes))  # frames 1..N-1: the steps after the initial frame
        stored = [0] + [k + 1 for k in keys]
        colors, depths = _decode(reader, rec, scan, o, [tr.color_idx[i] for i in stored],
                                 [tr.depth_idx[i] for i in stored])
    valid = [d[d > 0] for d in depths.values()]
    far = max(DEPTH_FAR, math.ceil(max((float(v.max()) for v in valid if v.size), default=0.0)) + 1.0)
    K_mov3d = None
    frames = []
    for n, i in enumerate(stored):
        K_mov3d, E = camera_from_ros(scan.K, tr.cam[i])
        cam = {"rgb": colors[tr.color_idx[i]], "depth": depths[tr.depth_idx[i]], "intrinsics": K_mov3d,
               "extrinsics": E, "near": DEPTH_NEAR, "far": far}
        t, q = split_transform(tr.ee[i])
        frames.append(Frame({CAMERA_NAME: cam}, np.r_[t, q], float(tr.open[i]), -1 if n == 0 else i - 1))
    meta = {"source": "rosbag", "recording": str(rec), "recording_name": recording_name(rec),
            "recording_size": recording_size(rec), "keyframe_steps": keys,
            "stamps_ns": [int(tr.stamps[i]) for i in stored], "frame_indices": stored, "counts": tr.counts,
            "options": o.as_dict(), "camera_frame": scan.camera_frame, "camera_pose": pose_source,
            "color_topic": scan.color_topic, "gripper": scan.gripper_source, "gripper_threshold": tr.threshold,
            "intrinsics_ros": scan.K.tolist()}
    if folder.exists():  # an episode a killed run left without its meta.json
        shutil.rmtree(folder)
    write_episode(folder, Episode(task, frames, list(range(1, len(frames))), description or task, meta))
    log.info("%s -> %s: %d frames, %d keyframes", rec, folder, tr.counts["frames"], len(keys))
    return {"frames": tr.counts["frames"], "keyframes": len(keys), "counts": tr.counts}


def _imported(episodes_dir: Path) -> tuple[dict, int]:
    """({(recording name, size): episode number} of the complete episodes, the next free episode number)."""
    done, last = {}, -1
    for meta_path in sorted(episodes_dir.glob("episode*/meta.json")) if episodes_dir.exists() else []:
        digits = meta_path.parent.name[len("episode"):]
        if not digits.isdigit():
            continue
        last = max(last, int(digits))
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError):
            continue
        if meta.get("source") == "rosbag":
            done[(meta.get("recording_name"), meta.get("recording_size"))] = int(digits)
    return done, last + 1


def _failure_row(rec: Path, e: BaseException) -> dict:
    return {"path": str(rec), "source": "rosbag", "stage": "import",
            "error_type": e.error_type if isinstance(e, InputError) else type(e).__name__,
            "message": str(e) or type(e).__name__}


def _write_failures(out: Path, rows: list, recordings: list) -> None:
    """``OUT/failures.parquet``: this run's rows, plus earlier rows of recordings not given this time."""
    from mov3d.store.manifest import FAILURES_SCHEMA, write_manifest

    path = Path(out) / "failures.parquet"
    if not rows and not path.exists():
        return
    given = {str(r) for r in recordings}
    kept = []
    if path.exists():
        import pyarrow.parquet as pq

        kept = [r for r in pq.read_table(path).to_pylist() if not (r["source"] == "rosbag" and r["path"] in given)]
    merged = sorted(kept + rows, key=lambda r: tuple(str(r.get(k) or "") for k in ("source", "path", "stage",
                                                                                    "error_type", "message")))
    write_manifest(path, merged, FAILURES_SCHEMA)


def natural_key(path: Path) -> list:
    """Sort key of a path with its numbers as numbers: ``episode2`` before ``episode10`` (the order recordings are
    numbered in)."""
    import re

    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(path))]


def _message_count(rec: Path) -> int:
    try:
        with _reader(rec) as reader:
            return int(reader.message_count)
    except Exception:  # noqa: BLE001 - an unreadable recording fails (and is reported) when imported
        return 0


def import_recordings(recordings: list[Path], out: Path, task: str, description: str = "",
                      options: ImportOptions | None = None, progress=None) -> ImportSummary:
    """Import each recording as one episode of ``task`` under ``out`` (``OUT/<task>/all_variations/episodes/
    episode<N>``), the rules of the module docstring; ``description`` (default: the task's name) is the episodes'
    variation description. Recordings already imported are skipped; one that does not read becomes a row of
    ``OUT/failures.parquet``. ``progress``: ``set_total(messages)``, then ``update(k)`` as messages are read."""
    _require_rosbags()
    o = options or ImportOptions()
    o.check()
    out = Path(out)
    recs = sorted(dict.fromkeys(Path(r) for r in recordings), key=natural_key)
    if not recs:
        raise Mov3dError("no recordings given: pass ROS 1 .bag files or ROS 2 bag folders")
    missing = [str(r) for r in recs if not r.exists()]
    if missing:
        raise Mov3dError(f"no such recording: {', '.join(missing)}")
    episodes_dir = out / task / "all_variations" / "episodes"
    done, n = _imported(episodes_dir)
    s = ImportSummary(out=out, task=task, max_skew=o.max_skew)
    todo = []
    for r in recs:
        key = (recording_name(r), recording_size(r))
        if key in done:
            s.skipped.append((str(r), done[key]))
        else:
            todo.append(r)
    totals = {r: _message_count(r) for r in todo}
    if progress is not None:
        progress.set_total(sum(totals.values()))
    try:
        for r in todo:
            try:
                res = _import_one(r, episodes_dir / f"episode{n}", task, description, o, progress, totals[r])
            except Mov3dError:
                raise  # the user must change an option: stop (the episodes written so far stay)
            except Exception as e:  # noqa: BLE001 - a bad recording never stops the others
                log.warning("%s not imported: %s: %s", r, type(e).__name__, e)
                s.failures.append(_failure_row(r, e))
                continue
            s.imported.append((str(r), n, res["frames"], res["keyframes"]))
            c = res["counts"]
            s.frames += c["frames"]
            s.dropped_unpaired += c["unpaired_color"] + c["unpaired_depth"]
            s.dropped_no_pose += c["no_pose"]
            s.dropped_no_gripper += c["no_gripper"]
            n += 1
    finally:
        _write_failures(out, s.failures, recs)
    return s


def read_frame(recording: Path, at: float = 0.0, options: ImportOptions | None = None) -> RecordingFrame:
    """The colour/depth pair nearest ``at`` seconds after the recording's first colour image (among pairs the tf
    tree, or the calibration, places), decoded. The gripper and the end effector are not read."""
    _require_rosbags()
    o = options or ImportOptions()
    o.check()
    rec = Path(recording)
    if not rec.exists():
        raise Mov3dError(f"no such recording: {rec}")
    try:
        with _reader(rec) as reader:
            scan = _scan(reader, rec, o, need_gripper=False)
            _place_camera(rec, scan, o)
            pairs = pair_stamps(scan.color, scan.depth, int(round(o.max_skew * 1e9)))
            target = int(scan.color.min()) + int(round(at * 1e9))
            best = None
            for i, j in sorted(pairs, key=lambda p: (abs(int(scan.color[p[0]]) - target), p[0])):
                T = scan.tf.lookup(o.base_frame, scan.camera_frame, int(scan.color[i]))
                if T is not None:
                    best = (i, j, T)
                    break
            if best is None:
                raise Mov3dError(f"{rec}: no colour/depth pair within {o.max_skew} s that the tf tree places "
                                 f"({len(pairs)} pairs of {len(scan.color)} colour and {len(scan.depth)} depth images)")
            i, j, T = best
            colors, depths = _decode(reader, rec, scan, o, [i], [j])
    except (Mov3dError, InputError) as e:
        raise Mov3dError(str(e) if isinstance(e, Mov3dError) else f"{rec}: {e}") from None
    except Exception as e:  # noqa: BLE001 - one recording asked for: a user error with its reason
        raise Mov3dError(f"cannot read {rec}: {type(e).__name__}: {e}") from None
    return RecordingFrame(colors[i], depths[j], scan.K.copy(), T, int(scan.color[i]), scan.camera_frame)

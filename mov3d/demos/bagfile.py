"""Write what a robot records: RGB-D images, camera_info, tf, joint states and a gripper signal in a ROS bag.

``RecordingWriter`` writes the messages a RealSense-equipped arm records (../shared/design/robot.md), for tests and
for ``mov3d demos generate --as-bags``, in one of three containers:

- ``"mcap"``    a ROS 2 bag folder with MCAP storage (the ROS 2 default since Iron),
- ``"sqlite3"`` a ROS 2 bag folder with sqlite3 storage (``.db3``, the Humble default),
- ``"ros1"``    a ROS 1 ``.bag`` file.

ROS 2 bags are serialised with the ROS2_HUMBLE typestore (``serialize_cdr``) at the newest bag version rosbags
writes (``Writer.VERSION_LATEST``); ROS 1 bags with the ROS1_NOETIC typestore (``serialize_ros1``). Topics and
message types, as realsense2_camera (ROS 2 wrapper 4.x), robot_state_publisher and joint_state_broadcaster
publish them:

    colour       <color_topic>                 sensor_msgs/Image            rgb8 | bgr8
                 <color_topic>/compressed      sensor_msgs/CompressedImage  jpeg | png (image_transport's name)
    depth        <depth_topic>                 sensor_msgs/Image            16UC1 millimetres | 32FC1 metres
    intrinsics   <info_topic>                  sensor_msgs/CameraInfo       K row-major, plumb_bob, d = 0
    transforms   /tf, /tf_static               tf2_msgs/TFMessage           (tf_static latched / transient-local)
    joints       /joint_states                 sensor_msgs/JointState
    gripper      any topic                     std_msgs/Bool | Float32 | Float64 (no header)

Every message with a header carries ``stamp_ns`` in its header; the bag's receipt time is ``stamp_ns`` too unless
``receipt_ns`` is given (a recorder receives messages late; readers must use header stamps). Headerless
messages (the gripper) are stamped by their receipt time only. The same calls give the same bytes (the MCAP header
names the rosbags version that wrote it).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from mov3d.geometry import split_transform

COLOR_TOPIC = "/camera/camera/color/image_raw"
DEPTH_TOPIC = "/camera/camera/aligned_depth_to_color/image_raw"
INFO_TOPIC = "/camera/camera/color/camera_info"
JOINT_STATES_TOPIC = "/joint_states"
CAMERA_FRAME = "camera_color_optical_frame"  # realsense2_camera's colour optical frame; aligned depth shares it
CAMERA_LINK = "camera_link"

STORAGES = ("mcap", "sqlite3", "ros1")
COLOR_ENCODINGS = ("rgb8", "bgr8", "jpeg", "png")
DEPTH_ENCODINGS = ("16UC1", "32FC1")
GRIPPER_TYPES = ("std_msgs/msg/Bool", "std_msgs/msg/Float32", "std_msgs/msg/Float64")
TF_MESSAGE_ROS1 = "geometry_msgs/TransformStamped[] transforms"  # tf2_msgs/TFMessage.msg
MAX_16UC1_M = 65.535  # the largest depth a 16UC1 millimetre image holds


def depth_to_16uc1(depth_m: np.ndarray) -> np.ndarray:
    """Depth (H, W) metres -> (H, W) uint16 millimetres, round(1000 d); 0 (no reading) where d is NaN, <= 0 or
    beyond 65.535 m."""
    d = np.asarray(depth_m, np.float64)
    ok = np.isfinite(d) & (d > 0) & (d <= MAX_16UC1_M)
    return np.where(ok, np.floor(np.where(ok, d, 0.0) * 1000.0 + 0.5), 0).astype(np.uint16)


def depth_to_32fc1(depth_m: np.ndarray) -> np.ndarray:
    """Depth (H, W) metres -> (H, W) float32 metres, NaN (no reading) where d is not finite or <= 0."""
    d = np.asarray(depth_m, np.float32)
    return np.where(np.isfinite(d) & (d > 0), d, np.float32(np.nan)).astype(np.float32)


def encode_image(rgb: np.ndarray, fmt: str) -> bytes:
    """(H, W, 3) uint8 RGB -> JPEG (quality 95) or PNG bytes (PIL; the same array gives the same bytes)."""
    from PIL import Image

    buf = io.BytesIO()
    if fmt == "jpeg":
        Image.fromarray(np.ascontiguousarray(rgb)).save(buf, format="JPEG", quality=95)
    else:
        Image.fromarray(np.ascontiguousarray(rgb)).save(buf, format="PNG")
    return buf.getvalue()


class RecordingWriter:
    """A ROS bag being written, one method per message kind; a context manager (the bag is complete on exit).

    ``path``: the bag folder to create (``mcap``, ``sqlite3``; must not exist) or the ``.bag`` file (``ros1``).
    Connections are created on first use, in call order, so the same calls give the same bag."""

    def __init__(self, path, storage: str = "mcap", color_topic: str = COLOR_TOPIC, depth_topic: str = DEPTH_TOPIC,
                 info_topic: str = INFO_TOPIC, joint_states_topic: str = JOINT_STATES_TOPIC):
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        if storage not in STORAGES:
            raise ValueError(f"storage {storage!r}: one of {', '.join(STORAGES)}")
        self.path, self.storage = Path(path), storage
        self.color_topic, self.depth_topic, self.info_topic = color_topic, depth_topic, info_topic
        self.joint_states_topic = joint_states_topic
        self.ros1 = storage == "ros1"
        if self.ros1:
            from rosbags.rosbag1 import Writer

            if self.path.suffix != ".bag":
                raise ValueError(f"{self.path}: a ROS 1 bag's name ends in .bag")
            self.ts = get_typestore(Stores.ROS1_NOETIC)
            # rosbags' Noetic store lacks tf2_msgs; its definition (md5 94810edda583a504dfda3829e70d7eec, as ROS 1's)
            self.ts.register(get_types_from_msg(TF_MESSAGE_ROS1, "tf2_msgs/msg/TFMessage"))
            self._writer = Writer(self.path)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self.ts = get_typestore(Stores.ROS2_HUMBLE)
            self._writer = Writer(self.path, version=Writer.VERSION_LATEST, storage_plugin=plugin)
        self._conns: dict = {}  # (topic, msgtype) -> connection
        self._seq: dict = {}  # topic -> next ROS 1 header seq

    # -- the container
    def open(self) -> "RecordingWriter":
        self._writer.open()
        return self

    def close(self) -> None:
        self._writer.close()

    def __enter__(self) -> "RecordingWriter":
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> None:
        self._writer.__exit__(exc_type, exc, tb)

    def _conn(self, topic: str, msgtype: str, latched: bool = False):
        key = (topic, msgtype)
        if key not in self._conns:
            if self.ros1:
                self._conns[key] = self._writer.add_connection(topic, msgtype, typestore=self.ts,
                                                               latching=1 if latched else None)
            else:
                self._conns[key] = self._writer.add_connection(topic, msgtype, typestore=self.ts,
                                                               offered_qos_profiles=_qos(latched))
        return self._conns[key]

    def _write(self, topic: str, msgtype: str, msg, t_ns: int, latched: bool = False) -> None:
        raw = self.ts.serialize_ros1(msg, msgtype) if self.ros1 else self.ts.serialize_cdr(msg, msgtype)
        self._writer.write(self._conn(topic, msgtype, latched), int(t_ns), raw)

    def _t(self, name: str):
        return self.ts.types[name]

    def _header(self, topic: str, stamp_ns: int, frame_id: str):
        stamp_ns = int(stamp_ns)
        if stamp_ns < 0:
            raise ValueError(f"stamp {stamp_ns} ns: stamps are nanoseconds since the epoch, >= 0")
        stamp = self._t("builtin_interfaces/msg/Time")(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
        if self.ros1:
            seq = self._seq.get(topic, 0)
            self._seq[topic] = seq + 1
            return self._t("std_msgs/msg/Header")(seq=seq, stamp=stamp, frame_id=frame_id)
        return self._t("std_msgs/msg/Header")(stamp=stamp, frame_id=frame_id)

    # -- messages
    def camera_info(self, stamp_ns: int, K_ros, width: int, height: int, frame_id: str = CAMERA_FRAME,
                    receipt_ns: int | None = None) -> None:
        """sensor_msgs/CameraInfo on ``info_topic``: K (3 x 3, ROS: a pixel's centre at integer coordinates),
        R = I, P = [K | 0], plumb_bob with zero distortion."""
        K = np.asarray(K_ros, np.float64).reshape(3, 3)
        P = np.concatenate([K, np.zeros((3, 1))], axis=1).ravel()
        roi = self._t("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        fields = dict(header=self._header(self.info_topic, stamp_ns, frame_id), height=int(height), width=int(width),
                      distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi)
        arrays = dict(d=np.zeros(5), k=K.ravel().copy(), r=np.eye(3).ravel(), p=P)
        fields.update({k.upper(): v for k, v in arrays.items()} if self.ros1 else arrays)
        msg = self._t("sensor_msgs/msg/CameraInfo")(**fields)
        self._write(self.info_topic, "sensor_msgs/msg/CameraInfo", msg, _receipt(stamp_ns, receipt_ns))

    def color(self, stamp_ns: int, rgb: np.ndarray, encoding: str = "rgb8", frame_id: str = CAMERA_FRAME,
              receipt_ns: int | None = None) -> None:
        """A colour image (H, W, 3) uint8 RGB: ``rgb8`` / ``bgr8`` as sensor_msgs/Image on ``color_topic``;
        ``jpeg`` / ``png`` as sensor_msgs/CompressedImage on ``color_topic + "/compressed"`` (image_transport's
        topic; format ``"rgb8; jpeg compressed bgr8"`` as compressed_image_transport writes it)."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"colour image of shape {rgb.shape} {rgb.dtype}: expected (H, W, 3) uint8")
        if encoding not in COLOR_ENCODINGS:
            raise ValueError(f"colour encoding {encoding!r}: one of {', '.join(COLOR_ENCODINGS)}")
        t = _receipt(stamp_ns, receipt_ns)
        if encoding in ("jpeg", "png"):
            topic = self.color_topic + "/compressed"
            data = np.frombuffer(encode_image(rgb, encoding), np.uint8)
            msg = self._t("sensor_msgs/msg/CompressedImage")(header=self._header(topic, stamp_ns, frame_id),
                                                              format=f"rgb8; {encoding} compressed bgr8", data=data)
            self._write(topic, "sensor_msgs/msg/CompressedImage", msg, t)
            return
        pixels = rgb if encoding == "rgb8" else rgb[..., ::-1]
        self._image(self.color_topic, stamp_ns, pixels, encoding, frame_id, t)

    def depth(self, stamp_ns: int, depth_m: np.ndarray, encoding: str = "16UC1", frame_id: str = CAMERA_FRAME,
              receipt_ns: int | None = None) -> None:
        """A depth image (H, W) metres on ``depth_topic``: ``16UC1`` millimetres (0 = no reading: NaN, <= 0 and
        beyond 65.535 m become 0) or ``32FC1`` metres (NaN = no reading: NaN, inf and <= 0 become NaN)."""
        if encoding not in DEPTH_ENCODINGS:
            raise ValueError(f"depth encoding {encoding!r}: one of {', '.join(DEPTH_ENCODINGS)}")
        d = np.asarray(depth_m)
        if d.ndim != 2:
            raise ValueError(f"depth image of shape {d.shape}: expected (H, W)")
        pixels = depth_to_16uc1(d) if encoding == "16UC1" else depth_to_32fc1(d)
        self._image(self.depth_topic, stamp_ns, pixels, encoding, frame_id, _receipt(stamp_ns, receipt_ns))

    def _image(self, topic: str, stamp_ns: int, pixels: np.ndarray, encoding: str, frame_id: str, t: int) -> None:
        pixels = np.ascontiguousarray(pixels)
        if pixels.dtype.byteorder == ">":
            pixels = pixels.astype(pixels.dtype.newbyteorder("<"))
        h, w = pixels.shape[:2]
        msg = self._t("sensor_msgs/msg/Image")(header=self._header(topic, stamp_ns, frame_id), height=h, width=w,
                                              encoding=encoding, is_bigendian=0, step=pixels.nbytes // h,
                                              data=pixels.view(np.uint8).ravel())
        self._write(topic, "sensor_msgs/msg/Image", msg, t)

    def tf(self, stamp_ns: int, parent: str, child: str, T, static: bool = False,
           receipt_ns: int | None = None) -> None:
        """One transform ``parent -> child`` (4 x 4 ``T_parent_child``: p_parent = T p_child) as a
        tf2_msgs/TFMessage on ``/tf``, or on ``/tf_static`` (latched) when ``static``."""
        topic = "/tf_static" if static else "/tf"
        t, q = split_transform(T)
        vec = self._t("geometry_msgs/msg/Vector3")(x=float(t[0]), y=float(t[1]), z=float(t[2]))
        rot = self._t("geometry_msgs/msg/Quaternion")(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
        stamped = self._t("geometry_msgs/msg/TransformStamped")(
            header=self._header(topic, stamp_ns, parent), child_frame_id=child,
            transform=self._t("geometry_msgs/msg/Transform")(translation=vec, rotation=rot))
        msg = self._t("tf2_msgs/msg/TFMessage")(transforms=[stamped])
        self._write(topic, "tf2_msgs/msg/TFMessage", msg, _receipt(stamp_ns, receipt_ns), latched=static)

    def joint_state(self, stamp_ns: int, names, positions, receipt_ns: int | None = None) -> None:
        """sensor_msgs/JointState on ``joint_states_topic``: ``names`` [J] with ``positions`` [J] (rad or m)."""
        names = [str(n) for n in names]
        pos = np.asarray(positions, np.float64).reshape(-1)
        if len(names) != len(pos):
            raise ValueError(f"{len(names)} joint names, {len(pos)} positions")
        msg = self._t("sensor_msgs/msg/JointState")(header=self._header(self.joint_states_topic, stamp_ns, ""),
                                                   name=names, position=pos, velocity=np.zeros(0), effort=np.zeros(0))
        self._write(self.joint_states_topic, "sensor_msgs/msg/JointState", msg, _receipt(stamp_ns, receipt_ns))

    def gripper(self, stamp_ns: int, value, topic: str, msgtype: str = "std_msgs/msg/Bool") -> None:
        """A headerless gripper signal on ``topic`` at receipt time ``stamp_ns``: std_msgs Bool (True = closed, the
        importer's convention) or Float32/Float64 (a joint-like opening value)."""
        if msgtype not in GRIPPER_TYPES:
            raise ValueError(f"gripper message type {msgtype!r}: one of {', '.join(GRIPPER_TYPES)}")
        data = bool(value) if msgtype.endswith("Bool") else float(value)
        self._write(topic, msgtype, self._t(msgtype)(data=data), int(stamp_ns))


def _receipt(stamp_ns: int, receipt_ns: int | None) -> int:
    return int(stamp_ns if receipt_ns is None else receipt_ns)


def _qos(latched: bool) -> list:
    """The offered QoS of a ROS 2 connection: reliable, keep last 1 (10 for streams), transient-local when latched
    (as /tf_static is published)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    never = QosTime(sec=9223372036, nsec=854775807)  # rclcpp's "infinite" duration
    return [Qos(QosHistory.KEEP_LAST, 1 if latched else 10, QosReliability.RELIABLE,
                QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE, never, never,
                QosLiveliness.AUTOMATIC, never, False)]

"""The LeRobotDataset v3.0 layout as lerobot 0.6.1 writes and reads it: the one home of its paths, feature
specs, video settings and depth quantisation in mov3d (``../shared/design/lerobot.md``; docs/data-formats.md).

    ROOT/meta/info.json                               features, fps, totals, path templates, codebase_version
    ROOT/meta/stats.json                              per-feature statistics (what LeRobot normalises with)
    ROOT/meta/tasks.parquet                           task strings (pandas index ``task``, column ``task_index``)
    ROOT/meta/episodes/chunk-000/file-000.parquet     one row per episode: length, where its rows and videos
                                                      lie, its statistics flattened (``stats/<feature>/<stat>``)
    ROOT/data/chunk-CCC/file-FFF.parquet              one row per frame: state, action, timestamp, indices
    ROOT/videos/<feature>/chunk-CCC/file-FFF.mp4      a camera's frames (several episodes per file, or one)
    ROOT/meta/mov3d.json                              mov3d's sidecar (below); LeRobot does not read it

A camera is a feature ``observation.images.<camera>`` of shape (H, W, 3); its depth, as LeRobot's robots name it
(``so_follower``: ``f"{cam}_depth"``), ``observation.images.<camera>_depth`` of shape (H, W, 1) with
``info.is_depth_map`` true. RGB video: AV1 (libsvtav1, yuv420p, GOP 2, CRF 30, preset 12), LeRobot's
``RGBEncoderConfig`` defaults. Depth video: HEVC Main 12 lossless (libx265, gray12le), LeRobot's
``DepthEncoderConfig`` defaults, of 12-bit codes from ``DepthCoding``: logarithmic over [0.01, 10] m with a shift
of 3.5 m (BEHAVIOR-1K's quantiser, ported by LeRobot):

    code = rint((log(d + s) - log(d_min + s)) / (log(d_max + s) - log(d_min + s)) * 4095), clipped to [0, 4095]
    d    = exp(log(d_min + s) + code (log(d_max + s) - log(d_min + s)) / 4095) - s

so one code spans (d + s) ln((d_max + s) / (d_min + s)) / 4095 = 3.29e-4 (d + 3.5 m): 1.3 mm at 0.5 m, 1.5 mm at
1 m, 2.0 mm at 2.5 m; the codec is lossless, so that is all a round trip loses (half a code at most). A pixel
without a reading (depth 0, as a RealSense gives it) quantises to code 0, read back as d_min = 10 mm; mov3d
reads codes 0 and 4095 (at or beyond the range) as no reading.

Camera calibration has no standard field in LeRobot (users ask for one: lerobot#2604's follow-ups). mov3d writes
it into each camera feature's ``info`` (``camera.intrinsics``: the 3 x 3 K of OpenCV / ROS camera_info, a pixel's
centre at integer coordinates; ``camera.extrinsics``: the 4 x 4 ``T_base_camera`` of the optical frame, x right,
y down, z forward, metres; ``camera.frame``: the frame it is in) and reads it back from there. The sidecar
``meta/mov3d.json`` holds what LeRobot has no place for: the simulator, the frame the poses are in, and per
episode its task, seeds and the keyframe frames its demonstration declares.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk (LeRobot's DEFAULT_CHUNK_SIZE)
DATA_FILES_SIZE_MB, VIDEO_FILES_SIZE_MB = 100, 200  # LeRobot's defaults, recorded in info.json

INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
SIDECAR_PATH = "meta/mov3d.json"
RECORDS_DIR = "meta/mov3d-episodes"  # one JSON per finished episode: what finalize() assembles (resume)

IMAGES_PREFIX = "observation.images."
DEPTH_SUFFIX = "_depth"
STATE = "observation.state"
ACTION = "action"
INDEX_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)  # LeRobot's DEFAULT_QUANTILES: stats q01 .. q99

#: mov3d's names for ``observation.state``: the end effector's position (m) and orientation (quaternion x y z w)
#: in the episode's frame, the gripper's opening (m between the fingers), then the arm's joint positions (rad)
POSE_NAMES = ("ee_x", "ee_y", "ee_z", "ee_qx", "ee_qy", "ee_qz", "ee_qw")
GRIPPER_NAME = "gripper_opening"

RGB_VIDEO = {"codec": "libsvtav1", "stream_codec": "av1", "pix_fmt": "yuv420p", "g": 2, "crf": 30, "preset": 12,
             "fast_decode": 0, "extra_options": {}}
DEPTH_VIDEO = {"codec": "libx265", "stream_codec": "hevc", "pix_fmt": "gray12le", "g": 2, "crf": 30, "preset": None,
               "fast_decode": 0, "extra_options": {"x265-params": "lossless=1"}}
DEPTH_QMAX = 4095  # 12-bit codes


@dataclass(frozen=True)
class CameraSpec:
    """One RGB-D camera of a dataset: its name, image size and calibration (OpenCV / ROS conventions)."""

    name: str
    height: int
    width: int
    K: np.ndarray  # [3, 3] camera_info K: a pixel's centre at integer coordinates
    T_base_camera: np.ndarray  # [4, 4] optical frame (x right, y down, z forward) -> the dataset's frame


def resize_rgb(image: np.ndarray, size: int | None) -> np.ndarray:
    """An RGB image resized to ``size`` x ``size`` by area (None, or already that size: as it is): what
    ``--lerobot-size`` writes and what a LeRobot policy trained on it is given."""
    if size is None or image.shape[:2] == (size, size):
        return image
    import cv2

    return cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA)


def resize_depth(depth: np.ndarray, size: int | None) -> np.ndarray:
    """Depth resized by nearest neighbour (an average would invent depths across edges and no-reading holes)."""
    if size is None or depth.shape[:2] == (size, size):
        return depth
    import cv2

    return cv2.resize(depth, (size, size), interpolation=cv2.INTER_NEAREST)


def camera_key(camera: str) -> str:
    return IMAGES_PREFIX + camera


def depth_key(camera: str) -> str:
    return IMAGES_PREFIX + camera + DEPTH_SUFFIX


def state_names(n_joints: int) -> list[str]:
    """mov3d's ``observation.state`` names: pose, gripper opening, ``joint_0`` .. ``joint_{n-1}``."""
    return [*POSE_NAMES, GRIPPER_NAME, *(f"joint_{i}" for i in range(n_joints))]


@dataclass(frozen=True)
class DepthCoding:
    """LeRobot's depth quantiser (``lerobot.datasets.depth_utils``; module docstring): metres <-> 12-bit codes."""

    depth_min: float = 0.01
    depth_max: float = 10.0
    shift: float = 3.5
    use_log: bool = True

    @classmethod
    def from_info(cls, info: dict | None) -> DepthCoding:
        """The coding a depth feature's ``info`` records (``video.depth_min`` ...; LeRobot's defaults if absent)."""
        info = info or {}
        d = cls()
        return cls(float(info.get("video.depth_min", d.depth_min)), float(info.get("video.depth_max", d.depth_max)),
                   float(info.get("video.shift", d.shift)), bool(info.get("video.use_log", d.use_log)))

    def _range(self) -> tuple[float, float]:
        if self.use_log:
            return math.log(self.depth_min + self.shift), math.log(self.depth_max + self.shift)
        return self.depth_min, self.depth_max

    def quantize(self, depth_m: np.ndarray) -> np.ndarray:
        """Depth [H, W] metres (float32, as LeRobot computes) -> codes [H, W] uint16 in [0, 4095]."""
        d = np.asarray(depth_m, np.float32)
        lo, hi = self._range()
        x = np.log(d + np.float32(self.shift)) if self.use_log else d
        with np.errstate(invalid="ignore", divide="ignore"):
            norm = (x - lo) / (hi - lo)
        norm = np.nan_to_num(norm, nan=0.0, neginf=0.0)
        return np.rint(norm * DEPTH_QMAX).clip(0, DEPTH_QMAX).astype(np.uint16)

    def dequantize(self, codes: np.ndarray) -> np.ndarray:
        """Codes [H, W] -> metres [H, W] float32 (within [depth_min, depth_max])."""
        lo, hi = self._range()
        x = np.asarray(codes, np.float32) * np.float32((hi - lo) / DEPTH_QMAX) + np.float32(lo)
        d = np.exp(x) - np.float32(self.shift) if self.use_log else x
        return np.clip(d, self.depth_min, self.depth_max).astype(np.float32)

    def step_m(self, depth_m: float) -> float:
        """The depth one code spans at ``depth_m`` metres."""
        lo, hi = self._range()
        return (depth_m + self.shift) * (hi - lo) / DEPTH_QMAX if self.use_log else (hi - lo) / DEPTH_QMAX

    def info(self) -> dict:
        return {"video.depth_min": self.depth_min, "video.depth_max": self.depth_max, "video.shift": self.shift,
                "video.use_log": self.use_log}


def video_info(settings: dict, height: int, width: int, fps: int, channels: int) -> dict:
    """A video feature's ``info`` block as lerobot 0.6.1 records it (``video.*`` keys)."""
    return {"video.height": int(height), "video.width": int(width), "video.codec": settings["stream_codec"],
            "video.pix_fmt": settings["pix_fmt"], "video.fps": int(fps), "video.channels": int(channels),
            "has_audio": False, "video.g": settings["g"], "video.crf": settings["crf"],
            "video.preset": settings["preset"], "video.fast_decode": settings["fast_decode"],
            "video.video_backend": "pyav", "video.extra_options": dict(settings["extra_options"])}


def camera_features(camera: str, height: int, width: int, fps: int, K: np.ndarray, T_base_camera: np.ndarray,
                    frame: str, coding: DepthCoding = DepthCoding()) -> dict:
    """The two features of one RGB-D camera: colour and depth, each with the calibration in its ``info``."""
    calib = {"camera.intrinsics": np.asarray(K, float).round(12).tolist(),
             "camera.extrinsics": np.asarray(T_base_camera, float).round(12).tolist(),
             "camera.convention": "opencv (x right, y down, z forward; pixel centres at integers)",
             "camera.frame": frame}
    names = ["height", "width", "channels"]
    rgb = {"dtype": "video", "shape": [height, width, 3], "names": names,
           "info": {**video_info(RGB_VIDEO, height, width, fps, 3), "is_depth_map": False, **calib}}
    depth = {"dtype": "video", "shape": [height, width, 1], "names": names,
             "info": {"is_depth_map": True, "depth_unit": "m", **video_info(DEPTH_VIDEO, height, width, fps, 1),
                      **coding.info(), **calib}}
    return {camera_key(camera): rgb, depth_key(camera): depth}


def vector_feature(names: list[str]) -> dict:
    return {"dtype": "float32", "shape": [len(names)], "names": list(names)}


def index_features() -> dict:
    f32 = {"dtype": "float32", "shape": [1], "names": None}
    i64 = {"dtype": "int64", "shape": [1], "names": None}
    return {"timestamp": f32, "frame_index": i64, "episode_index": i64, "index": i64, "task_index": i64}


def info_json(features: dict, fps: int, total_episodes: int, total_frames: int, total_tasks: int,
              robot_type: str | None) -> dict:
    """``meta/info.json`` as lerobot 0.6.1's ``DatasetInfo.to_dict`` writes it."""
    return {"codebase_version": CODEBASE_VERSION, "fps": int(fps), "features": features,
            "total_episodes": int(total_episodes), "total_frames": int(total_frames), "total_tasks": int(total_tasks),
            "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILES_SIZE_MB,
            "video_files_size_in_mb": VIDEO_FILES_SIZE_MB, "data_path": DATA_PATH, "video_path": VIDEO_PATH,
            "robot_type": robot_type, "splits": {"train": f"0:{int(total_episodes)}"}}


def is_camera(spec: dict) -> bool:
    return spec.get("dtype") in ("video", "image") and len(spec.get("shape") or ()) == 3


def is_depth(spec: dict) -> bool:
    info = spec.get("info") or {}
    return is_camera(spec) and bool(info.get("is_depth_map") or info.get("video.is_depth_map"))

"""A LeRobotDataset -> mov3d episodes (``mov3d demos import DATASET --out DEMOS --task NAME``): one episode per
LeRobot episode, in the format every other command reads, by the same steps as the ROS import
(``mov3d.demos.ros.importer``; docs/robot.md "LeRobot datasets").

Per LeRobot episode (frames t = 0 .. T-1, in ``frame_index`` order):

1. **the end effector's pose** from ``--state`` (``observation.state``) by ``--pose``: ``mov3d`` (the elements
   named ``ee_x ee_y ee_z ee_qx ee_qy ee_qz ee_qw``, what ``demos generate --as-lerobot`` writes; the default when
   they are there), ``pos-quat`` (x y z qx qy qz qw), ``pos-quat-wxyz`` (x y z qw qx qy qz), ``pos-axisangle``
   (x y z and a rotation vector, as the LIBERO ports store it), ``pos-euler`` (x y z and Euler angles in radians,
   ``--euler`` order, scipy's: lower case extrinsic) or ``matrix`` (a 4 x 4 row-major, 16 numbers), starting at
   element ``--pose-at``. A state without a pose (an SO-101's joint positions need the arm's kinematics) is refused;
2. **the gripper** from ``--gripper`` — an element of the state by name, or ``FEATURE:INDEX`` of any vector
   feature (``observation.state:6``, ``action:6``); default mov3d's ``gripper_opening`` — read open / closed with
   the ROS import's hysteresis (``mov3d.demos.ros.gripper``: ``--gripper-threshold``, ``--gripper-closes-increasing``);
3. **the camera** ``--camera`` (default: the first colour camera that has a depth feature, named in the summary)
   and its depth; its intrinsics from the feature's ``info.camera.intrinsics`` (mov3d's datasets), else
   ``--intrinsics`` ("fx fy cx cy", or a camera_info YAML); its pose from ``info.camera.extrinsics``, else
   ``--calibration`` (every layout the ROS import reads: the file's edge, realsense2_camera's fixed
   ``camera_link -> camera_color_optical_frame`` rotation, and, for a camera on the arm, ``--base-frame ->
   --ee-frame`` from the state's pose at each frame);
4. **keyframes**: frame 0 is the initial observation; the keyframes are the frames the dataset declares (mov3d's
   sidecar, ``keyframe_frames``: what the demonstration's expert declared) unless ``--keyframes RULE`` is given,
   else the keyframe rule over frames 1 .. T-1 (their indices + 1), as every import finds them;
5. only frame 0 and the keyframes' images are decoded and stored, with the pose, the gripper state and the camera
   in mov3d's convention (``geometry.camera_from_ros``). ``meta.json`` records the source (``"lerobot"``), the
   dataset, the LeRobot episode, the frames stored, how the camera was placed and the options.

A dataset without depth, a camera it does not have, a state that cannot give the pose, a missing calibration: one
line naming what is missing (``Mov3dError``, exit 2) before any episode is written. An episode that does not read
(a missing or truncated video, rows that do not match the index) is a row of ``DEMOS/failures.parquet`` and the
others are imported. A rerun skips the episodes already imported (known by dataset name, episode and length).
"""

from __future__ import annotations

import logging
import math
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from mov3d.demos.format import Episode, Frame, episode_dir, write_episode
from mov3d.demos.imports import ImportSummary, failure_row, imported_episodes, write_failures
from mov3d.demos.keyframes import keyframe_indices, rule_options
from mov3d.demos.lerobot.layout import GRIPPER_NAME, POSE_NAMES, STATE
from mov3d.demos.lerobot.reader import LeRobotSource, open_dataset
from mov3d.errors import Mov3dError

log = logging.getLogger(__name__)

SOURCE = "lerobot"
CAMERA_NAME = "camera"  # the episode's one camera, as the ROS import names it
DEPTH_NEAR, DEPTH_FAR = 0.0, 10.0
POSES = ("mov3d", "pos-quat", "pos-quat-wxyz", "pos-axisangle", "pos-euler", "matrix")
POSE_WIDTH = {"mov3d": 7, "pos-quat": 7, "pos-quat-wxyz": 7, "pos-axisangle": 6, "pos-euler": 6, "matrix": 16}


@dataclass
class LeRobotImportOptions:
    """What to read from a LeRobotDataset (module docstring)."""

    camera: str | None = None
    state: str = STATE
    pose: str | None = None  # None: mov3d's names when the state has them
    pose_at: int = 0
    euler: str = "xyz"
    gripper: str | None = None  # None: the state's gripper_opening
    gripper_threshold: float | None = None
    gripper_closes_increasing: bool = False
    intrinsics: str | None = None  # "fx fy cx cy" or a camera_info YAML
    calibration: Path | None = None
    base_frame: str = "base_link"
    ee_frame: str = "tool0"
    keyframes: str | None = None  # None: the dataset's declared keyframes, else pause

    def as_dict(self) -> dict:
        d = asdict(self)
        d["calibration"] = None if self.calibration is None else str(self.calibration)
        return d


# -- what the dataset gives ---------------------------------------------------------------------------------------

def vector_names(src: LeRobotSource, key: str) -> list[str]:
    spec = src.features[key]
    names = spec.get("names")
    if isinstance(names, dict):  # older ports: {"motors": [...]}
        names = next(iter(names.values()), None)
    n = int(np.prod(spec.get("shape") or [0]))
    return [str(x) for x in names] if isinstance(names, list) and len(names) == n else [f"{key}[{i}]" for i in range(n)]


def pose_reader(src: LeRobotSource, o: LeRobotImportOptions):
    """(state [T, D] -> (positions [T, 3], quaternions [T, 4] x y z w), the convention's name)."""
    from scipy.spatial.transform import Rotation

    if o.state not in src.features:
        raise Mov3dError(f"{src.root}: no feature {o.state!r} to read the end effector's pose from (vector features: "
                         f"{', '.join(k for k, s in src.features.items() if s.get('dtype') in ('float32', 'float64'))}"
                         f"); pass --state FEATURE")
    names = vector_names(src, o.state)
    pose = o.pose
    if pose is None:
        if not all(n in names for n in POSE_NAMES):
            raise Mov3dError(f"{o.state} ({len(names)} numbers: {', '.join(names[:10])}{' ...' if len(names) > 10 else ''}) "
                             f"does not name the end effector's pose ({' '.join(POSE_NAMES)}): pass --pose "
                             f"{'|'.join(POSES[1:])} and --pose-at INDEX (joint positions alone need the arm's kinematics, "
                             f"which mov3d does not have)")
        pose = "mov3d"
    if pose not in POSES:
        raise Mov3dError(f"--pose {pose}: one of {', '.join(POSES)}")
    if pose == "mov3d":
        missing = [n for n in POSE_NAMES if n not in names]
        if missing:
            raise Mov3dError(f"--pose mov3d: {o.state} has no {', '.join(missing)}")
        idx = [names.index(n) for n in POSE_NAMES]
    else:
        if not 0 <= o.pose_at <= len(names) - POSE_WIDTH[pose]:
            raise Mov3dError(f"--pose {pose} --pose-at {o.pose_at}: needs {POSE_WIDTH[pose]} numbers from there, "
                             f"{o.state} has {len(names)}")
        idx = list(range(o.pose_at, o.pose_at + POSE_WIDTH[pose]))

    def read(S: np.ndarray):
        x = np.asarray(S, np.float64)[:, idx]
        if pose == "matrix":
            M = x.reshape(-1, 4, 4)
            return M[:, :3, 3], Rotation.from_matrix(M[:, :3, :3]).as_quat()
        p = x[:, :3]
        if pose in ("mov3d", "pos-quat"):
            q = x[:, 3:7]
        elif pose == "pos-quat-wxyz":
            q = x[:, [4, 5, 6, 3]]
        elif pose == "pos-axisangle":
            q = Rotation.from_rotvec(x[:, 3:6]).as_quat()
        else:
            q = Rotation.from_euler(o.euler, x[:, 3:6]).as_quat()
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        return p, np.where(q[:, 3:4] < 0, -q, q)

    return read, pose


def gripper_source(src: LeRobotSource, o: LeRobotImportOptions) -> tuple[str, int, str, bool]:
    """(feature, element index, label, closes increasing) of the gripper's reading: ``--gripper``, else the signal
    mov3d's sidecar declares (the action's gripper command), else the one state element named like a gripper."""
    g = o.gripper
    declared = (src.sidecar or {}).get("gripper")
    if g is None and declared:
        key, name = declared["feature"], declared["element"]
        names = vector_names(src, key)
        if key in src.features and name in names:
            return key, names.index(name), f"{key} {name} (the dataset's)", bool(declared.get("closes_increasing"))
    if g is None:
        names = vector_names(src, o.state)
        found = [n for n in names if "gripper" in n.lower() or "finger" in n.lower()]
        if len(found) != 1:
            raise Mov3dError(f"{o.state} names {'no' if not found else 'several'} gripper elements"
                             f"{' (' + ', '.join(found) + ')' if found else ''}: pass --gripper NAME (an element of "
                             f"{o.state}: {', '.join(names[:12])}) or --gripper FEATURE:INDEX (e.g. action:6)")
        return o.state, names.index(found[0]), f"{o.state} {found[0]}", o.gripper_closes_increasing
    if ":" in g:
        key, _, i = g.rpartition(":")
        if key not in src.features or not i.lstrip("-").isdigit():
            raise Mov3dError(f"--gripper {g}: FEATURE:INDEX with FEATURE one of the dataset's vectors "
                             f"({', '.join(k for k, s in src.features.items() if len(s.get('shape') or []) == 1)})")
        n = int(np.prod(src.features[key]["shape"]))
        i = int(i)
        if not -n <= i < n:
            raise Mov3dError(f"--gripper {g}: {key} has {n} numbers")
        return key, i % n, f"{key}[{i % n}]", o.gripper_closes_increasing
    names = vector_names(src, o.state)
    if g not in names:
        raise Mov3dError(f"--gripper {g}: not an element of {o.state} ({', '.join(names[:12])}); or FEATURE:INDEX")
    return o.state, names.index(g), f"{o.state} {g}", o.gripper_closes_increasing


def gripper_readings(values: np.ndarray, key: str) -> np.ndarray:
    """A frame's gripper reading: a state element as it is; an action element is a command, so a frame's state is
    the command before it (the one it was observed after; frame 0: the first command)."""
    v = np.asarray(values, np.float64)
    return v if key.startswith("observation.") else np.r_[v[:1], v[:-1]]


def pick_camera(src: LeRobotSource, o: LeRobotImportOptions) -> tuple[str, str, str]:
    """(camera, colour key, depth key); one line naming what is missing."""
    cams = src.cameras()
    with_depth = [c for c in cams if src.depth_key(c)]
    if not src.depth_keys():
        raise Mov3dError(f"{src.root}: no depth — mov3d needs RGB-D, and none of its camera features is a depth map "
                         f"(info.is_depth_map; cameras: {', '.join(cams) or 'none'}); record with use_depth")
    if o.camera is None:
        if not with_depth:
            raise Mov3dError(f"{src.root}: no colour camera pairs with its depth features ({', '.join(src.depth_keys())});"
                             f" pass --camera NAME")
        cam = with_depth[0]
    else:
        cam = o.camera[len("observation.images."):] if o.camera.startswith("observation.images.") else o.camera
        if cam not in cams:
            raise Mov3dError(f"--camera {o.camera}: {src.root} has {', '.join(cams) or 'no colour camera'}")
        if not src.depth_key(cam):
            raise Mov3dError(f"--camera {cam}: it has no depth feature ({src.color_key(cam)}_depth); cameras with "
                             f"depth: {', '.join(with_depth) or 'none'}")
    return cam, src.color_key(cam), src.depth_key(cam)


def read_intrinsics(text: str) -> np.ndarray:
    """``--intrinsics``: "fx fy cx cy" (camera_info's convention) or a camera_info YAML (``K`` / ``k``, or
    camera_calibration's ``camera_matrix: {data: [...]}``) -> K [3, 3]."""
    parts = text.replace(",", " ").split()
    if len(parts) == 4 and all(_is_number(p) for p in parts):
        fx, fy, cx, cy = map(float, parts)
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    path = Path(text)
    if not path.is_file():
        raise Mov3dError(f"--intrinsics {text}: four numbers 'fx fy cx cy' or a camera_info YAML file")
    from ruamel.yaml import YAML

    try:
        doc = YAML(typ="safe").load(path.read_text())
    except Exception as e:  # noqa: BLE001 - a user's file: one line
        raise Mov3dError(f"--intrinsics {path}: not YAML ({type(e).__name__})") from None
    k = None
    if isinstance(doc, dict):
        k = doc.get("K", doc.get("k"))
        if k is None and isinstance(doc.get("camera_matrix"), dict):
            k = doc["camera_matrix"].get("data")
    if k is None or len(k) != 9:
        raise Mov3dError(f"--intrinsics {path}: no K (9 numbers) or camera_matrix.data")
    return np.asarray(k, float).reshape(3, 3)


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def camera_placement(src: LeRobotSource, key: str, o: LeRobotImportOptions, calibration):
    """(K [3, 3] ROS, a function of the end effector's poses [T, 4, 4] -> T_base_optical [T, 4, 4], how placed)."""
    info = src.features[key].get("info") or {}
    if o.intrinsics is not None:
        K = read_intrinsics(o.intrinsics)
    elif "camera.intrinsics" in info:
        K = np.asarray(info["camera.intrinsics"], float)
    else:
        raise Mov3dError(f"{key}: the dataset does not give the camera's intrinsics: pass --intrinsics 'fx fy cx cy' "
                         f"(or a camera_info YAML)")
    if calibration is None and "camera.extrinsics" in info:
        T = np.asarray(info["camera.extrinsics"], float)
        return K, (lambda E: np.repeat(T[None], len(E), axis=0)), f"dataset ({key} info.camera.extrinsics)"
    if calibration is None:
        raise Mov3dError(f"{key}: the dataset does not place the camera: pass --calibration FILE (a hand-eye "
                         f"calibration, docs/robot.md 'The calibration file')")
    from mov3d.demos.bagfile import CAMERA_FRAME, CAMERA_LINK
    from mov3d.demos.ros.calibration import place_camera
    from mov3d.demos.ros.tf import TfBuffer
    from mov3d.geometry import T_LINK_OPTICAL

    def tree(E):
        tf = TfBuffer()
        tf.add(CAMERA_LINK, CAMERA_FRAME, T_LINK_OPTICAL, static=True)
        for t, T_ee in enumerate(E):
            tf.add(o.base_frame, o.ee_frame, T_ee, stamp=t)
        return tf

    how = place_camera(src.root, tree(np.eye(4)[None]), o.base_frame, CAMERA_FRAME, calibration)

    def poses(E):
        tf = tree(E)
        place_camera(src.root, tf, o.base_frame, CAMERA_FRAME, calibration)
        return np.stack([tf.lookup(o.base_frame, CAMERA_FRAME, t) for t in range(len(E))])

    return K, poses, how


# -- one episode --------------------------------------------------------------------------------------------------

def import_episode(src: LeRobotSource, ep: dict, folder: Path, task: str, description: str, o: LeRobotImportOptions,
                   plan: dict) -> tuple[int, int]:
    """One LeRobot episode -> the mov3d episode ``folder`` -> (frames, keyframes)."""
    from mov3d.demos.ros.gripper import gripper_states
    from mov3d.geometry import camera_from_ros, make_transform

    e = int(ep["episode_index"])
    gkey, gi, _, closes_increasing = plan["gripper"]
    rows = src.rows(ep, list(dict.fromkeys([o.state, gkey])))
    pos, quat = plan["pose"](rows[o.state])
    T = len(pos)
    if T < 2:
        raise ValueError(f"episode {e}: {T} frames (need 2: the initial observation and a keyframe)")
    g = gripper_states(gripper_readings(rows[gkey][:, gi], gkey), o.gripper_threshold, closes_increasing)
    declared = src.sidecar_episode(e).get("keyframe_frames")
    if o.keyframes is None and declared:
        stored = [0] + [int(k) for k in declared if 0 < int(k) < T]
        rule = "dataset"
    else:
        rule = o.keyframes or "pause"
        stored = [0] + [k + 1 for k in keyframe_indices(pos[1:], g.open[1:], **rule_options(rule))]
    E = np.stack([make_transform(p, q) for p, q in zip(pos, quat)])
    cams = plan["camera_poses"](E)
    rgb = src.frames(ep, plan["color_key"], stored)
    depth = src.frames(ep, plan["depth_key"], stored)
    far = max(DEPTH_FAR, math.ceil(max((float(d.max()) for d in depth.values()), default=0.0)) + 1.0)
    frames = []
    for n, i in enumerate(stored):
        K, Ex = camera_from_ros(plan["K"], cams[i])
        cam = {"rgb": rgb[i], "depth": depth[i], "intrinsics": K, "extrinsics": Ex, "near": DEPTH_NEAR, "far": far}
        frames.append(Frame({CAMERA_NAME: cam}, np.r_[pos[i], quat[i]], float(g.open[i]), -1 if n == 0 else i - 1))
    meta = {"source": SOURCE, "recording": str(src.root), "recording_name": recording_name(src, e),
            "recording_size": T, "lerobot_episode": e, "keyframe_steps": [i - 1 for i in stored[1:]],
            "keyframe_rule": rule, "frame_indices": stored, "fps": src.fps, "camera": plan["camera"],
            "camera_placed_by": plan["placed_by"], "pose": plan["pose_name"], "gripper": plan["gripper"][2],
            "gripper_threshold": g.threshold, "gripper_band": None if g.band is None else list(g.band),
            "gripper_idle": g.idle, "gripper_flips": g.flips, "intrinsics_ros": np.asarray(plan["K"]).tolist(),
            "options": o.as_dict(), **{k: v for k, v in src.sidecar_episode(e).items()
                                        if k in ("seed", "episode_seed", "sim")}}
    if folder.exists():
        shutil.rmtree(folder)
    write_episode(folder, Episode(task, frames, list(range(1, len(frames))), description, meta))
    return T, len(stored) - 1


def recording_name(src: LeRobotSource, e: int) -> str:
    return f"{src.root.name}/episode_{e:06d}"


def import_lerobot(dataset: Path, out: Path, task: str, description: str = "",
                   options: LeRobotImportOptions | None = None, progress=None) -> ImportSummary:
    """Every episode of the LeRobotDataset ``dataset`` as an episode of ``task`` under ``out`` (module docstring);
    ``description`` default: the episode's LeRobot task. ``progress``: ``set_total(episodes)``, ``update(1)``."""
    o = options or LeRobotImportOptions()
    if o.keyframes is not None:
        rule_options(o.keyframes)
    calibration = None
    if o.calibration is not None:
        from mov3d.demos.ros.calibration import load_calibration

        if not Path(o.calibration).is_file():
            raise Mov3dError(f"--calibration {o.calibration}: no such file")
        calibration = load_calibration(o.calibration)
    src = open_dataset(dataset)
    camera, ckey, dkey = pick_camera(src, o)  # depth first: without it nothing else matters
    read_pose, pose_name = pose_reader(src, o)
    gripper = gripper_source(src, o)
    K, camera_poses, placed_by = camera_placement(src, ckey, o, calibration)
    plan = {"pose": read_pose, "pose_name": pose_name, "gripper": gripper, "camera": camera,
            "color_key": ckey, "depth_key": dkey, "K": K, "camera_poses": camera_poses, "placed_by": placed_by}
    out = Path(out)
    done, n = imported_episodes(out, task, SOURCE)
    s = ImportSummary(out=out, task=task, source=SOURCE)
    others = [c for c in src.cameras() if src.depth_key(c) and c != camera]
    if progress is not None:
        progress.set_total(len(src.episodes))
    given = []
    try:
        for ep in src.episodes:
            e = int(ep["episode_index"])
            name = recording_name(src, e)
            given.append(name)
            key = (name, int(ep["length"]))
            if key in done:
                s.skipped.append((name, done[key]))
            else:
                desc = description or (ep.get("tasks") or [task])[0]
                try:
                    frames, keys = import_episode(src, ep, episode_dir(out, task, n), task, desc, o, plan)
                except Mov3dError:
                    raise
                except Exception as err:  # noqa: BLE001 - a bad episode never stops the others
                    log.warning("%s not imported: %s: %s", name, type(err).__name__, err)
                    s.failures.append(failure_row(Path(name), SOURCE, err))
                else:
                    s.imported.append((name, n, frames, keys))
                    s.frames += frames
                    n += 1
            if progress is not None:
                progress.update(1)
    finally:
        write_failures(out, s.failures, [Path(g) for g in given], SOURCE)
    s.header = (f"camera {camera} ({ckey}, depth {dkey})" + (f"; other cameras with depth: {', '.join(others)} "
                f"(--camera)" if others else "") + f"; pose: {pose_name}; gripper: {plan['gripper'][2]}; "
                f"camera placed by {placed_by}")
    return s

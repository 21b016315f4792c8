"""One recording -> one episode (``mov3d demos import``), and one frame of a recording (``mov3d predict``).

Per recording, two passes over the bag, so memory stays flat:

1. ``scan.scan_recording``: stamps, the tf tree, camera_info, the gripper signal; colour and depth paired by header
   stamp (``scan.pair_stamps``); the camera placed by the tree or the calibration file (``calibration.place_camera``).
2. ``track``: at each pair's stamp the camera's pose ``T_base_optical`` and the end effector's ``T_base_ee`` from the
   tf buffer (pairs outside a dynamic edge's time range are dropped and counted), and the gripper's state from the
   latest reading at or before it (``gripper.gripper_states``; pairs before the first reading are dropped and
   counted). Frame 0 (the first usable pair) is the initial observation; ``keyframe_indices(ee_pos, gripper_open)``
   over frames 1..end gives the keyframes (their indices + 1), as ``mov3d demos generate`` finds them.
3. ``decode_frames`` (the second pass) decodes only the stored frames' images: frame 0 and one per keyframe. Each
   stores the gripper pose (position + quaternion x, y, z, w of ``T_base_ee``), gripper open 1/0, and one camera
   ``"camera"`` (``geometry.camera_from_ros``: mov3d's OpenGL-convention intrinsics and extrinsics; depth stored
   between near 0 and far max(10 m, the largest depth + 1 m)). ``meta.json`` records the source (``"rosbag"``), the
   recording (as given), its name and size (``mov3d.demos.imports``: what a rerun skips), the keyframe steps, the
   stamps of the stored frames, the counts, how the camera was placed, the gripper's reading and the options.
"""

from __future__ import annotations

import logging
import math
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mov3d.demos.bagfile import CAMERA_FRAME
from mov3d.demos.format import Episode, Frame, write_episode
from mov3d.demos.imports import Imported, ImportSummary, import_each, recording_name, recording_size
from mov3d.demos.keyframes import keyframe_indices, rule_options
from mov3d.demos.ros.calibration import Calibration, load_calibration, place_camera
from mov3d.demos.ros.gripper import GripperStates, gripper_states
from mov3d.demos.ros.messages import decode_color, decode_depth, frame_id, message_count, open_reader, require_rosbags
from mov3d.demos.ros.options import ImportOptions
from mov3d.demos.ros.scan import Scan, check_size, pair_stamps, scan_recording
from mov3d.geometry import camera_from_ros, split_transform
from mov3d.errors import InputError, Mov3dError

log = logging.getLogger(__name__)

SOURCE = "rosbag"  # meta.json's source, the failure rows' source
CAMERA_NAME = "camera"  # the episode's one camera
DEPTH_NEAR, DEPTH_FAR = 0.0, 10.0  # metres: the stored depth range (far grows to the largest depth + 1 m)


@dataclass
class RecordingFrame:
    """One decoded colour/depth pair of a recording (``read_frame``)."""

    rgb: np.ndarray  # [H, W, 3] uint8
    depth: np.ndarray  # [H, W] float32 metres, 0 = no reading
    intrinsics: np.ndarray  # [3, 3] camera_info K (ROS: a pixel's centre at integer coordinates)
    camera_to_base: np.ndarray  # [4, 4] T_base_optical: optical-frame points -> base frame
    stamp_ns: int  # the colour image's header stamp
    camera_frame: str = CAMERA_FRAME
    at_s: float = 0.0  # the frame's time after the recording's first colour frame (the pair nearest what was asked)


@dataclass
class Track:
    """The usable frames of a recording, in time order."""

    color_idx: list  # [N] colour message index
    depth_idx: list  # [N] depth message index
    stamps: list  # [N] ns
    ee: np.ndarray  # [N, 4, 4] T_base_ee
    cam: np.ndarray  # [N, 4, 4] T_base_optical
    open: np.ndarray  # [N] 1.0 / 0.0
    counts: dict
    gripper: GripperStates


def track(rec, scan: Scan, o: ImportOptions) -> Track:
    """The usable frames (pass 1's pairs that the tf tree poses and a gripper reading precedes)."""
    base, ee, cam = frame_id(o.base_frame), frame_id(o.ee_frame), scan.camera_frame
    if scan.tf.path(base, ee) is None:
        raise Mov3dError(f"{rec}: no tf chain from {base} to the end effector {ee}: {scan.tf.gap(base, ee)}; pass "
                         f"--ee-frame FRAME (ROS-Industrial: tool0; Franka: panda_hand) or --base-frame FRAME")
    pairs = pair_stamps(scan.color, scan.depth, int(round(o.max_skew * 1e9)))
    reading = np.searchsorted(scan.gripper_times, scan.color[[i for i, _ in pairs]], side="right") - 1
    states = gripper_states(scan.gripper_values, o.gripper_threshold, o.gripper_closes_increasing, scan.gripper_bool)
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
        g.append(float(states.open[r]))
    counts = {"color": len(scan.color), "depth": len(scan.depth), "paired": len(pairs),
              "unpaired_color": len(scan.color) - len(pairs), "unpaired_depth": len(scan.depth) - len(pairs),
              "no_pose": no_pose, "no_gripper": no_gripper, "frames": len(st)}
    if len(st) < 2:
        raise InputError("empty", f"{len(st)} usable frames (need 2: the initial observation and a keyframe): "
                                  f"{counts['paired']} colour/depth pairs within {o.max_skew} s of "
                                  f"{counts['color']} colour and {counts['depth']} depth images, {no_pose} outside "
                                  f"the tf time range, {no_gripper} before the first gripper reading")
    return Track(ci, di, st, np.stack(E), np.stack(C), np.array(g), counts, states)


def decode_frames(reader, rec, scan: Scan, o: ImportOptions, color_idx: list, depth_idx: list) -> tuple[dict, dict]:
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
                check_size(rec, "colour", scan.color_topic, rgb.shape[1], rgb.shape[0], scan.width, scan.height,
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


def import_one(rec: Path, folder: Path, task: str, description: str, o: ImportOptions,
               calibration: Calibration | None, progress=None) -> Imported:
    """One recording -> the episode ``folder`` (the module docstring's steps)."""
    with open_reader(rec) as reader:
        scan = scan_recording(reader, rec, o, need_gripper=True, progress=progress)
        pose_source = place_camera(rec, scan.tf, o.base_frame, scan.camera_frame, calibration)
        tr = track(rec, scan, o)
        ee_pos = tr.ee[:, :3, 3]  # [N, 3]
        keys = keyframe_indices(ee_pos[1:], tr.open[1:], **rule_options(o.keyframes))  # the steps after frame 0
        stored = [0] + [k + 1 for k in keys]
        colors, depths = decode_frames(reader, rec, scan, o, [tr.color_idx[i] for i in stored],
                                       [tr.depth_idx[i] for i in stored])
    valid = [d[d > 0] for d in depths.values()]
    far = max(DEPTH_FAR, math.ceil(max((float(v.max()) for v in valid if v.size), default=0.0)) + 1.0)
    frames = []
    for n, i in enumerate(stored):
        K_mov3d, E = camera_from_ros(scan.K, tr.cam[i])
        cam = {"rgb": colors[tr.color_idx[i]], "depth": depths[tr.depth_idx[i]], "intrinsics": K_mov3d,
               "extrinsics": E, "near": DEPTH_NEAR, "far": far}
        t, q = split_transform(tr.ee[i])
        frames.append(Frame({CAMERA_NAME: cam}, np.r_[t, q], float(tr.open[i]), -1 if n == 0 else i - 1))
    g = tr.gripper
    meta = {"source": SOURCE, "recording": str(rec), "recording_name": recording_name(rec),
            "recording_size": recording_size(rec), "keyframe_steps": keys,
            "stamps_ns": [int(tr.stamps[i]) for i in stored], "frame_indices": stored, "counts": tr.counts,
            "options": o.as_dict(), "camera_frame": scan.camera_frame,
            "camera_pose": "tf" if pose_source == "tf" else "calibration", "camera_placed_by": pose_source,
            "color_topic": scan.color_topic, "gripper": scan.gripper_source, "gripper_threshold": g.threshold,
            "gripper_band": None if g.band is None else list(g.band), "gripper_idle": g.idle,
            "gripper_flips": g.flips, "intrinsics_ros": scan.K.tolist()}
    if folder.exists():  # an episode a killed run left without its meta.json
        shutil.rmtree(folder)
    write_episode(folder, Episode(task, frames, list(range(1, len(frames))), description or task, meta))
    log.info("%s -> %s: %d frames, %d keyframes", rec, folder, tr.counts["frames"], len(keys))
    c = tr.counts
    return Imported(c["frames"], len(keys), {"unpaired": c["unpaired_color"] + c["unpaired_depth"],
                                             "no_pose": c["no_pose"], "no_gripper": c["no_gripper"]},
                    note="" if pose_source == "tf" else f"camera placed by {pose_source}")


def import_recordings(recordings: list[Path], out: Path, task: str, description: str = "",
                      options: ImportOptions | None = None, progress=None) -> ImportSummary:
    """Import each recording as one episode of ``task`` under ``out`` (``format.episode_dir``) by the rules of the
    module docstring, with ``mov3d.demos.imports``' bookkeeping: recordings already imported are skipped, one that
    does not read becomes a row of ``OUT/failures.parquet``. ``description`` (default: the task's name) is the
    episodes' variation description. ``progress``: ``set_total(messages)``, then ``update(k)`` as messages are read."""
    require_rosbags()
    o = options or ImportOptions()
    o.check()
    calibration = load_calibration(o.calibration) if o.calibration is not None else None
    if not recordings:
        raise Mov3dError("no recordings given: pass ROS 1 .bag files or ROS 2 bag folders")
    labels = {"unpaired": f"unpaired colour/depth images (max skew {1000 * o.max_skew:g} ms)",
              "no_pose": "frames outside the tf time range", "no_gripper": "before the first gripper reading"}
    return import_each(recordings, out, task, SOURCE,
                       lambda rec, folder, bar: import_one(rec, folder, task, description, o, calibration, bar),
                       drop_labels=labels, units=message_count, progress=progress)


def read_frame(recording: Path, at: float = 0.0, options: ImportOptions | None = None) -> RecordingFrame:
    """The colour/depth pair nearest ``at`` seconds after the recording's first colour image (among pairs the tf
    tree, or the calibration, places), decoded. The gripper and the end effector are not read."""
    require_rosbags()
    o = options or ImportOptions()
    o.check()
    calibration = load_calibration(o.calibration) if o.calibration is not None else None
    rec = Path(recording)
    if not rec.exists():
        raise Mov3dError(f"no such recording: {rec}")
    try:
        with open_reader(rec) as reader:
            scan = scan_recording(reader, rec, o, need_gripper=False)
            place_camera(rec, scan.tf, o.base_frame, scan.camera_frame, calibration)
            pairs = pair_stamps(scan.color, scan.depth, int(round(o.max_skew * 1e9)))
            length = (int(scan.color.max()) - int(scan.color.min())) / 1e9 if len(scan.color) else 0.0
            if not -1e-9 <= at <= length + 1e-9:
                raise Mov3dError(f"--at {at:g}: the recording's colour frames span 0 to {length:.2f} s (its first "
                                 f"frame at 0)")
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
            colors, depths = decode_frames(reader, rec, scan, o, [i], [j])
    except (Mov3dError, InputError) as e:
        raise Mov3dError(str(e) if isinstance(e, Mov3dError) else f"{rec}: {e}") from None
    except Exception as e:  # noqa: BLE001 - one recording asked for: a user error with its reason
        raise Mov3dError(f"cannot read {rec}: {type(e).__name__}: {e}") from None
    return RecordingFrame(colors[i], depths[j], scan.K.copy(), T, int(scan.color[i]), scan.camera_frame,
                          (int(scan.color[i]) - int(scan.color.min())) / 1e9)

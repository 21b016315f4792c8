"""Synthetic robot recordings for the import tests, with their truth (tests/test_rosbag_import.py,
tests/test_calibration.py).

A 32 x 24 RGB-D camera looking down at a depth ramp whose every pixel's depth is known to the millimetre (and encodes
the frame number), placed by a static tf chain base_link -> camera_link -> camera_color_optical_frame; tool0 moves
1 cm per frame, pauses while the gripper closes, moves on. Truth is float64, computed with ROS's optical-frame formulas
(x = (u - cx) z / fx), independently of mov3d's OpenGL-convention camera dicts."""

import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mov3d.demos.bagfile import RecordingWriter
from mov3d.demos.format import episode_dir, read_episode
from mov3d.demos.keyframes import keyframe_indices
from mov3d.geometry import T_LINK_OPTICAL, make_transform
from mov3d.policy.views import frames_to_cloud

W, H = 32, 24
K_ROS = np.array([[30.0, 0.0, 15.5], [0.0, 30.0, 11.5], [0.0, 0.0, 1.0]])
T0 = 1_700_000_000 * 10**9  # ns
DT = 33_333_333  # ns: 30 Hz
N = 40
CLOSE_AT = 19  # the first closed frame
T_BASE_LINK = make_transform([0.9, 0.05, 0.7], Rotation.from_euler("ZY", [180, 40], degrees=True).as_quat())
T_TOOL_LINK = make_transform([0.0, 0.05, 0.02], Rotation.from_euler("Y", 90, degrees=True).as_quat())  # wrist camera
EVERYWHERE = [-100, -100, -100, 100, 100, 100]


def trajectory(n: int = N):
    """tool0 poses [n, 4, 4] and gripper open [n]: +x 1 cm/frame (frames 1-14), rest (15-24, closing at 19),
    then up and sideways; yawing throughout."""
    p, out = np.array([0.4, 0.0, 0.3]), []
    for k in range(n):
        if 1 <= k <= 14:
            p = p + [0.01, 0.0, 0.0]
        elif k > 24:
            p = p + [0.0, 0.005, 0.01]
        out.append(make_transform(p, Rotation.from_euler("z", 0.01 * k).as_quat()))
    return np.stack(out), (np.arange(n) < CLOSE_AT).astype(float)


def depth_of(k: int) -> np.ndarray:
    """Frame k's depth [H, W] metres, whole millimetres: 600 + 2u + v + 10k mm."""
    v, u = np.mgrid[0:H, 0:W]
    return (600 + 2 * u + v + 10 * k) / 1000.0


def rgb_of(k: int) -> np.ndarray:
    """Frame k's colour [H, W, 3]: red = 5k, green and blue smooth ramps."""
    v, u = np.mgrid[0:H, 0:W]
    return np.stack([np.full((H, W), 5 * k), 40 + 6 * u, 30 + 8 * v], -1).astype(np.uint8)


def record(path, storage="mcap", n=N, color_enc="rgb8", depth_enc="16UC1", camera_tf="static", wrist=False,
           skip_depth=(), extra_depth=(), depth_offset_ns=5_000_000, receipt_delay_ns=0, tf_from=0,
           gripper="joint", gripper_offset_ns=0, gripper_noise=0.0, holes=False, topics=("color", "depth", "info"),
           path_of=None):
    """Write a synthetic recording; returns the truth: stamps [n], T_base_tool0 [n], open [n], T_base_optical [n].

    ``camera_tf``: "static" (base_link -> camera_link, or tool0 -> camera_link for a ``wrist`` camera, and the
    driver's camera_link -> camera_color_optical_frame on /tf_static), "link_only" (the driver's edge alone) or "none".
    ``gripper``: "joint" (panda_finger_joint1, 0.04 m open, with Gaussian ``gripper_noise`` m), "robotiq" (finger_joint,
    0.8 rad closed), "bool" (/gripper/closed) or "idle" (panda_finger_joint1 at 0.02 m, ``gripper_noise`` around it).
    ``path_of``: (tool0 positions [n, 3], gripper open [n]) instead of ``trajectory``'s (n is their length)."""
    if path_of is None:
        ee, opened = trajectory(n)
    else:
        n = len(path_of[0])
        ee = np.stack([make_transform(p, [0.0, 0.0, 0.0, 1.0]) for p in path_of[0]])
        opened = np.asarray(path_of[1], float)
    if gripper == "idle":
        opened = np.ones(n)
    noise = np.random.default_rng(7).normal(0.0, gripper_noise, n) if gripper_noise else np.zeros(n)
    cams = []
    with RecordingWriter(path, storage) as w:
        if camera_tf == "static":
            w.tf(T0, "tool0" if wrist else "base_link", "camera_link", T_TOOL_LINK if wrist else T_BASE_LINK,
                 static=True)
        if camera_tf in ("static", "link_only"):
            w.tf(T0, "camera_link", "camera_color_optical_frame", T_LINK_OPTICAL, static=True)
        for k in range(n):
            s = T0 + k * DT
            late = receipt_delay_ns + (k % 3) * 7_000_000  # a recorder receives late, with jitter
            if "info" in topics:
                w.camera_info(s, K_ROS, W, H, receipt_ns=s + late)
            if "color" in topics:
                w.color(s, rgb_of(k), color_enc, receipt_ns=s + late)
            if "depth" in topics and k not in skip_depth:
                d = depth_of(k)
                if holes:
                    d = d.copy()
                    d[::5, ::7] = np.nan if depth_enc == "32FC1" else 0.0
                w.depth(s + depth_offset_ns, d, depth_enc, receipt_ns=s + late)
            if k >= tf_from:
                w.tf(s, "base_link", "tool0", ee[k], receipt_ns=s + late)
            if gripper in ("joint", "idle"):
                finger = (0.04 * opened[k] if gripper == "joint" else 0.02) + noise[k]
                w.joint_state(s + gripper_offset_ns, ["shoulder_joint", "panda_finger_joint1"], [0.1 * k, finger],
                              receipt_ns=s + late)
            elif gripper == "robotiq":
                w.joint_state(s, ["finger_joint"], [0.8 * (1 - opened[k])], receipt_ns=s + late)
            elif gripper == "bool":
                w.gripper(s, not opened[k], "/gripper/closed")
            T_link = ee[k] @ T_TOOL_LINK if wrist else T_BASE_LINK
            cams.append(T_link @ T_LINK_OPTICAL)
        for s in extra_depth:
            w.depth(s, depth_of(0), depth_enc)
    return {"stamps": T0 + np.arange(n) * DT, "ee": ee, "open": opened, "cam": np.stack(cams)}


def truth_points(k: int, T_base_optical: np.ndarray, holes=False) -> np.ndarray:
    """Frame k's pixels back-projected in float64 with ROS's formulas, in frames_to_cloud's order (row-major)."""
    v, u = np.mgrid[0:H, 0:W]
    z = depth_of(k)
    ok = np.ones((H, W), bool)
    if holes:
        ok[::5, ::7] = False
    x, y = (u - K_ROS[0, 2]) * z / K_ROS[0, 0], (v - K_ROS[1, 2]) * z / K_ROS[1, 1]
    p = np.stack([x[ok], y[ok], z[ok], np.ones(ok.sum())], 1)  # [N, 4] optical frame
    return (p @ T_base_optical.T)[:, :3]


def episode(out: Path, n: int = 0, task: str = "pick"):
    folder = episode_dir(out, task, n)
    return read_episode(folder), json.loads((folder / "meta.json").read_text())


def frame_numbers(meta) -> list:
    return [(s - T0) // DT for s in meta["stamps_ns"]]


def check_episode(out, truth, kept=None, n=0, holes=False, points=True):
    """The stored frames are frame 0 + the keyframes of the kept frames' trajectory; poses, gripper states and
    back-projected points match the truth."""
    ep, meta = episode(out, n)
    kept = list(range(len(truth["stamps"]))) if kept is None else kept
    ee_pos, opened = truth["ee"][kept, :3, 3], truth["open"][kept]
    keys = keyframe_indices(ee_pos[1:], opened[1:])
    assert len(keys) >= 2 and meta["keyframe_steps"] == keys
    expect = [kept[0]] + [kept[k + 1] for k in keys]
    assert frame_numbers(meta) == expect
    assert len(ep.frames) == len(expect) and ep.keyframes == list(range(1, len(expect)))
    assert sorted(set(opened[[0] + [k + 1 for k in keys]])) == [0.0, 1.0]  # both gripper states stored
    for fr, k in zip(ep.frames, expect):
        np.testing.assert_allclose(fr.gripper_pose[:3], truth["ee"][k][:3, 3], atol=1e-9)
        q = Rotation.from_matrix(truth["ee"][k][:3, :3]).as_quat()
        assert min(np.abs(fr.gripper_pose[3:] - q).max(), np.abs(fr.gripper_pose[3:] + q).max()) < 1e-9
        assert fr.gripper_open == truth["open"][k]
        cam = fr.cameras["camera"]
        assert cam["rgb"].shape == (H, W, 3) and cam["depth"].shape == (H, W)
        assert int(np.median(cam["rgb"][..., 0])) == 5 * k  # the colour image of that frame
        if points:
            xyz, _ = frames_to_cloud({"camera": cam}, EVERYWHERE)
            np.testing.assert_allclose(xyz, truth_points(k, truth["cam"][k], holes), atol=1e-4)
    return ep, meta


# -- an arm that rests at waypoints, as kinesthetic and teleoperated demonstrations do

HZ = 30
WAYPOINTS = np.array([[0.55, 0.10, 0.25], [0.50, 0.25, 0.12], [0.62, 0.05, 0.08], [0.45, -0.12, 0.20],
                      [0.40, 0.08, 0.30], [0.58, -0.05, 0.15]])
START = np.array([0.40, 0.0, 0.40])


def _min_jerk(a, b, n):
    """n steps from a (excluded) to b (included) along a minimum-jerk profile: s = 10 u^3 - 15 u^4 + 6 u^5."""
    u = np.linspace(0.0, 1.0, n + 1)[1:, None]
    return a + (b - a) * (10 * u**3 - 15 * u**4 + 6 * u**5)


def recorded_rests(rest_s, jitter, seed=0, waypoints=WAYPOINTS, start_s=0.5, close=None):
    """A demonstration as an arm records it at 30 Hz: at rest at START for ``start_s`` s, then to each waypoint at
    about 15 cm/s (minimum jerk) and resting there ``rest_s`` s ((lo, hi): uniform per rest), every position with
    jitter ``jitter``: (kind, m) per axis, Gaussian ("normal", sigma) or uniform ("uniform", amplitude).
    ``close``: (i, j) closes the gripper in the middle of rest i and opens it in the middle of rest j.
    -> (positions [T, 3], gripper open [T], [(first, last) step of each rest])."""
    rng = np.random.default_rng(seed)
    parts, spans, at = [np.repeat(START[None], int(start_s * HZ), 0)], [], START
    for w in waypoints:
        parts.append(_min_jerk(at, w, max(8, int(HZ * np.linalg.norm(w - at) / 0.15 * 1.2))))
        n = int(round(rng.uniform(*rest_s) * HZ))
        first = sum(len(x) for x in parts)
        parts.append(np.repeat(w[None], n, 0))
        spans.append((first, first + n - 1))
        at = w
    pos = np.concatenate(parts)
    grip = np.ones(len(pos))
    if close is not None:
        i, j = close
        grip[sum(spans[i]) // 2:sum(spans[j]) // 2] = 0.0
    kind, size = jitter
    noise = rng.normal(0.0, size, pos.shape) if kind == "normal" else rng.uniform(-size, size, pos.shape)
    return pos + noise, grip, spans

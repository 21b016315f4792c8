"""Tiny LeRobotDatasets written by lerobot 0.6.1's own writer, for tests/test_lerobot.py (committed under
tests/data/lerobot/; regenerate with `make lerobot-fixtures`, which runs this file in .venv-lerobot).

Each dataset is what a LeRobot user brings, with its truth beside it (``<name>.truth.json``, float64, computed
here with ROS's optical-frame formulas and numpy/scipy only, independently of mov3d):

- ``libero_rgbd``: a LIBERO port with depth — ``observation.state`` = end-effector position, axis-angle, two finger
  positions (8 numbers), ``action`` = 7-number delta + gripper; one 32 x 24 camera ``agentview`` and its depth
  ``agentview_depth`` as a RealSense gives it (uint16 millimetres); no calibration in the dataset (the test passes
  ``--intrinsics`` and the easy_handeye2 file ``libero_rgbd.calib``, base_link -> camera_link); 3 episodes of 40
  frames at 30 fps in one data file and one video file per camera (lerobot packs them);
- ``rgb_only``: the same without depth (mov3d refuses it, naming depth);
- ``images_rgbd``: images instead of videos (``use_videos=False``: PNG colour and TIFF depth in the data files),
  the pose as position + quaternion w x y z, 2 episodes.

The end effector moves +x 1 cm per frame (frames 1-14), rests (15-24; the gripper closes at 19), then goes up and
sideways, yawing throughout; episode e starts 2 cm further along y. Depth of frame k at pixel (u, v):
600 + 2u + v + 10k mm; colour (5k, 40 + 6u, 30 + 8v).
"""

import json
import shutil
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

W, H, N, FPS, CLOSE_AT = 32, 24, 40, 30, 19
K = np.array([[30.0, 0.0, 15.5], [0.0, 30.0, 11.5], [0.0, 0.0, 1.0]])
#: base_link -> camera_link (what the calibration file holds); camera_link -> optical: realsense2_camera's rotation
T_BASE_LINK = np.eye(4)
T_BASE_LINK[:3, :3] = Rotation.from_euler("ZY", [180, 40], degrees=True).as_matrix()
T_BASE_LINK[:3, 3] = [0.9, 0.05, 0.7]
T_LINK_OPTICAL = np.array([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
TASK = "put the cube in the bowl"


def trajectory(e: int):
    p, poses = np.array([0.4, 0.02 * e, 0.3]), []
    for k in range(N):
        if 1 <= k <= 14:
            p = p + [0.01, 0.0, 0.0]
        elif k > 24:
            p = p + [0.0, 0.005, 0.01]
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("z", 0.01 * k).as_matrix()
        T[:3, 3] = p
        poses.append(T)
    return np.stack(poses), (np.arange(N) < CLOSE_AT).astype(float)


def depth_mm(k: int) -> np.ndarray:
    v, u = np.mgrid[0:H, 0:W]
    return (600 + 2 * u + v + 10 * k).astype(np.uint16)


def rgb(k: int) -> np.ndarray:
    v, u = np.mgrid[0:H, 0:W]
    return np.stack([np.full((H, W), 5 * k), 40 + 6 * u, 30 + 8 * v], -1).astype(np.uint8)


def write(root: Path, depth: bool, videos: bool, pose: str, episodes: int) -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    shutil.rmtree(root, ignore_errors=True)
    kind = "video" if videos else "image"
    feats = {"observation.images.agentview": {"dtype": kind, "shape": (H, W, 3), "names": ["height", "width", "channels"]}}
    if depth:
        feats["observation.images.agentview_depth"] = {"dtype": kind, "shape": (H, W, 1),
                                                       "names": ["height", "width", "channels"],
                                                       "info": {"is_depth_map": True}}
    names = (["x", "y", "z", "axis_angle_x", "axis_angle_y", "axis_angle_z", "gripper_left", "gripper_right"]
             if pose == "pos-axisangle" else ["x", "y", "z", "qw", "qx", "qy", "qz", "gripper"])
    feats["observation.state"] = {"dtype": "float32", "shape": (len(names),), "names": names}
    feats["action"] = {"dtype": "float32", "shape": (7,), "names": ["dx", "dy", "dz", "drx", "dry", "drz", "gripper"]}
    ds = LeRobotDataset.create("local/" + root.name, fps=FPS, features=feats, root=root, use_videos=videos)
    truth = {"poses": [], "open": []}
    for e in range(episodes):
        poses, is_open = trajectory(e)
        truth["poses"].append(poses.tolist())
        truth["open"].append(is_open.tolist())
        for k in range(N):
            p, R = poses[k, :3, 3], Rotation.from_matrix(poses[k, :3, :3])
            if pose == "pos-axisangle":
                f = 0.04 if is_open[k] else 0.012  # each finger's position: closed on a 2.4 cm cube
                state = np.r_[p, R.as_rotvec(), f, -f]
            else:
                q = R.as_quat()  # x y z w
                state = np.r_[p, q[3], q[:3], 0.08 if is_open[k] else 0.024]
            nxt = poses[min(k + 1, N - 1), :3, 3] - p
            frame = {"observation.images.agentview": rgb(k), "observation.state": state.astype(np.float32),
                     "action": np.r_[nxt / 0.05, 0.0, 0.0, 0.0, -1.0 if is_open[min(k + 1, N - 1)] else 1.0].astype(np.float32),
                     "task": TASK}
            if depth:
                frame["observation.images.agentview_depth"] = depth_mm(k)[..., None]
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    truth.update({"K": K.tolist(), "T_base_optical": (T_BASE_LINK @ T_LINK_OPTICAL).tolist(), "task": TASK,
                  "frames": N, "episodes": episodes, "close_at": CLOSE_AT})
    return truth


def calibration_file(path: Path) -> None:
    """easy_handeye2's .calib of T_BASE_LINK (eye on base, tracking_base_frame camera_link)."""
    q = Rotation.from_matrix(T_BASE_LINK[:3, :3]).as_quat()
    t = T_BASE_LINK[:3, 3]
    path.write_text("parameters:\n  calibration_type: eye_on_base\n  robot_base_frame: base_link\n"
                    "  robot_effector_frame: tool0\n  tracking_base_frame: camera_link\n"
                    "transform:\n  translation: {x: %r, y: %r, z: %r}\n  rotation: {x: %r, y: %r, z: %r, w: %r}\n"
                    % (*t.tolist(), *q.tolist()))


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name, depth, videos, pose, n in (("libero_rgbd", True, True, "pos-axisangle", 3),
                                         ("rgb_only", False, True, "pos-axisangle", 1),
                                         ("images_rgbd", True, False, "pos-quat-wxyz", 2)):
        truth = write(out / name, depth, videos, pose, n)
        (out / f"{name}.truth.json").write_text(json.dumps(truth) + "\n")
    calibration_file(out / "libero_rgbd.calib")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parent / "data" / "lerobot")

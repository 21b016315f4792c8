"""What one control step takes and gives, shared by the in-process policy (``mov3d.policy.deploy``) and the client
of a policy server (``mov3d.client.PolicyClient``): the ``Action`` and the checks of a camera driver's arrays.

numpy only: a robot computer imports this without torch or the rest of mov3d (Python 3.8 and later).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Action:
    """The next keyframe: the end effector's target pose in the base frame and the gripper command."""

    position: np.ndarray  # (3,) metres, base frame
    quaternion: np.ndarray  # (4,) unit, x y z w, base frame (identity when the policy predicts no rotation)
    gripper_open: bool

    def __post_init__(self):
        for name, n in (("position", 3), ("quaternion", 4)):
            a = np.array(getattr(self, name), np.float64).reshape(n)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "gripper_open", bool(self.gripper_open))

    def __eq__(self, other) -> bool:
        return (isinstance(other, Action) and np.array_equal(self.position, other.position)
                and np.array_equal(self.quaternion, other.quaternion) and self.gripper_open == other.gripper_open)

    __hash__ = None

    def as_dict(self) -> dict:
        """Plain floats and a bool: ``{"position": [x, y, z], "quaternion": [x, y, z, w], "gripper_open": b}``."""
        return {"position": [float(v) for v in self.position], "quaternion": [float(v) for v in self.quaternion],
                "gripper_open": bool(self.gripper_open)}


def listed(x) -> list:
    """One camera's array, or a list (or tuple) of them -> a list."""
    return list(x) if isinstance(x, (list, tuple)) else [x]


def check_frames(rgb, depth, intrinsics, camera_to_base) -> list:
    """The checks ``Policy.act`` makes of its camera arrays (``Policy.cameras``), with its messages, made before a
    request leaves the robot: a ``ValueError`` for inputs in the wrong convention. Returns one tuple
    ``(rgb (H, W, 3) uint8, depth (H, W) float, K (3, 3) float64, T (4, 4) float64)`` per camera: the images as
    given, K and T read as ``act`` reads them (the server converts the rest exactly as ``act`` does)."""
    rgbs, depths, Ks, Ts = (listed(x) for x in (rgb, depth, intrinsics, camera_to_base))
    if not len(rgbs) == len(depths) == len(Ks) == len(Ts) or not rgbs:
        raise ValueError(f"give one rgb, depth, intrinsics and camera_to_base per camera (got {len(rgbs)}, "
                         f"{len(depths)}, {len(Ks)}, {len(Ts)})")
    out = []
    for i, (c, d, K, T) in enumerate(zip(rgbs, depths, Ks, Ts)):
        c, d = np.asarray(c), np.asarray(d)
        where = f"camera {i}"
        if c.dtype != np.uint8 or c.ndim != 3 or c.shape[2] != 3:
            raise ValueError(f"{where}: rgb must be (H, W, 3) uint8, got {c.shape} {c.dtype}")
        if not np.issubdtype(d.dtype, np.floating):
            raise ValueError(f"{where}: depth must be float metres, got {d.dtype} (a 16UC1 image in "
                             f"millimetres: depth_mm * 0.001)")
        if d.shape != c.shape[:2]:
            raise ValueError(f"{where}: depth {d.shape} is not aligned to rgb {c.shape[:2]} (use the driver's "
                             f"aligned depth, e.g. aligned_depth_to_color)")
        K, T = np.asarray(K, np.float64), np.asarray(T, np.float64)
        if K.size != 9:
            raise ValueError(f"{where}: intrinsics must be camera_info K (3 x 3 or 9 values), got {K.shape}")
        if T.shape != (4, 4) or not np.allclose(T[3], [0, 0, 0, 1]) or \
                not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-4):
            raise ValueError(f"{where}: camera_to_base must be a rigid 4 x 4 transform (T_base_optical)")
        out.append((c, d, K.reshape(3, 3), T))
    return out

"""Geometry: rigid transforms, rotations and camera conventions between ROS and mov3d: the one home of all three.

ROS (REP 103/105; ../shared/design/robot.md):

- a transform ``parent -> child`` with translation t and rotation q (x, y, z, w) maps child coordinates into
  the parent: ``p_parent = R(q) p_child + t``, the 4 x 4 ``T_parent_child``; chains compose left to right,
  ``T_base_camera = T_base_a @ T_a_b @ ...``;
- a camera's optical frame looks along +z with x right, y down; camera_info ``K`` puts pixel (u, v)'s centre
  at integer coordinates: ``u = fx x / z + cx``.

mov3d's camera dicts (``mov3d.demos.format.Frame.cameras``, ``mov3d.policy.views.frames_to_cloud``) follow
MuJoCo/OpenGL: ``extrinsics`` maps camera coordinates into the world with the camera looking along -z, y up,
and pixel (u, v)'s centre is at (u + 0.5, v + 0.5): ``u + 0.5 = fx x / (-z) + cx``. So

    E_mov3d = T_base_optical @ OPENGL_FROM_OPTICAL         OPENGL_FROM_OPTICAL = diag(1, -1, -1, 1)
    K_mov3d = K_ros with cx + 0.5, cy + 0.5

(``camera_from_ros`` / ``camera_to_ros``), and a ROS depth image in metres is a mov3d depth image as it is.
"""

from __future__ import annotations

import numpy as np

#: ``T_camera_link_optical``: the rotation realsense2_camera publishes on /tf_static from camera_link (x forward,
#: y left, z up) to the optical frame (x right, y down, z forward); quaternion (-0.5, 0.5, -0.5, 0.5):
#: optical x = -link y, optical y = -link z, optical z = link x.
T_LINK_OPTICAL = np.array([[0.0, 0.0, 1.0, 0.0],
                           [-1.0, 0.0, 0.0, 0.0],
                           [0.0, -1.0, 0.0, 0.0],
                           [0.0, 0.0, 0.0, 1.0]])
#: optical (x right, y down, z forward) -> OpenGL (x right, y up, z backward) camera axes, and back (its own inverse)
OPENGL_FROM_OPTICAL = np.diag([1.0, -1.0, -1.0, 1.0])


def quat_to_matrix(q) -> np.ndarray:
    """Unit quaternion (x, y, z, w) -> 3 x 3 rotation matrix (float64); q is normalised first."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(q, np.float64)).as_matrix()


def matrix_to_quat(R) -> np.ndarray:
    """3 x 3 rotation matrix -> unit quaternion (x, y, z, w) with w >= 0 (one of the two signs, always the same)."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(R, np.float64)).as_quat()
    return -q if q[3] < 0 else q


def make_transform(translation, quaternion) -> np.ndarray:
    """(t [3], q [4] x y z w) -> 4 x 4 ``T_parent_child``."""
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(quaternion)
    T[:3, 3] = np.asarray(translation, np.float64)
    return T


def split_transform(T) -> tuple[np.ndarray, np.ndarray]:
    """4 x 4 -> (translation [3], quaternion [4] x y z w, w >= 0)."""
    T = np.asarray(T, np.float64)
    return T[:3, 3].copy(), matrix_to_quat(T[:3, :3])


def invert(T) -> np.ndarray:
    """The inverse of a rigid 4 x 4 transform: (R, t) -> (R^T, -R^T t)."""
    T = np.asarray(T, np.float64)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def interpolate(T0, T1, alpha: float) -> np.ndarray:
    """The pose a fraction ``alpha`` in [0, 1] of the way from T0 to T1: translation linear, rotation slerp."""
    from scipy.spatial.transform import Rotation, Slerp

    T0, T1 = np.asarray(T0, np.float64), np.asarray(T1, np.float64)
    out = np.eye(4)
    out[:3, 3] = (1.0 - alpha) * T0[:3, 3] + alpha * T1[:3, 3]
    out[:3, :3] = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]])))([alpha]).as_matrix()[0]
    return out


def camera_from_ros(K_ros, T_base_optical) -> tuple[np.ndarray, np.ndarray]:
    """A ROS camera (camera_info K, the optical frame's pose in the base frame) -> mov3d's (intrinsics,
    extrinsics) (see the module docstring)."""
    K = np.array(K_ros, np.float64).reshape(3, 3)
    K[0, 2] += 0.5
    K[1, 2] += 0.5
    return K, np.asarray(T_base_optical, np.float64) @ OPENGL_FROM_OPTICAL


def camera_to_ros(K_mov3d, E_mov3d) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of ``camera_from_ros``: mov3d's (intrinsics, extrinsics) -> (K_ros, T_base_optical)."""
    K = np.array(K_mov3d, np.float64).reshape(3, 3)
    K[0, 2] -= 0.5
    K[1, 2] -= 0.5
    return K, np.asarray(E_mov3d, np.float64) @ OPENGL_FROM_OPTICAL


def project_points(points, K_mov3d, E_mov3d) -> tuple[np.ndarray, np.ndarray]:
    """World points [N, 3] -> (pixel coordinates [N, 2] (u, v; a pixel's centre at integers), depth [N] metres
    along the view axis) through a mov3d camera: the inverse of ``frames_to_cloud``'s back-projection."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    E = np.asarray(E_mov3d, np.float64)
    K = np.asarray(K_mov3d, np.float64)
    cam = (p - E[:3, 3]) @ E[:3, :3]  # world -> OpenGL camera axes
    z = -cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * cam[:, 0] / z + K[0, 2] - 0.5
        v = K[1, 2] - 0.5 - K[1, 1] * cam[:, 1] / z
    return np.stack([u, v], axis=1), z


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_base_optical`` of a camera at ``eye`` looking at ``target`` (optical frame: x right, y down, z forward;
    image up towards ``up``)."""
    eye, target = np.asarray(eye, np.float64), np.asarray(target, np.float64)
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = eye
    return T

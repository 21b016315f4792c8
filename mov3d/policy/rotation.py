"""The end effector's orientation as RVT discretises it: xyz Euler angles, ``bins`` classes per axis.

Quaternions are (x, y, z, w), scipy's and ROS's order (``mov3d.geometry`` is their home). Euler angles
are scipy's ``Rotation.as_euler("xyz", degrees=True)``: lower-case ``xyz`` = extrinsic rotations about the
fixed x, then y, then z axes, i.e. ``R = Rz(c) Ry(b) Rx(a)``, with a, c in [-180, 180] and b in [-90, 90].

Each axis is split into ``bins`` classes of width ``w = 360 / bins`` degrees (RVT: 72 bins, 5 degrees) over
[-180, 180). As in RVT (``rvt/utils/rvt_utils``: ``quaternion_to_discrete_euler``), class k is *centred* on
``-180 + k w``, so the orientations demonstrations hold most (0, +-90, 180 degrees about an axis: a gripper
pointing straight down) are class centres, decoded without error:

    k(e) = round((e + 180) / w) mod bins        e(k) = -180 + k w   (the centre; -180 is the same angle as 180)

so every angle is within half a bin (w / 2) of its class centre, across the +-180 wrap-around as well. The
decoded rotation is within ``3 w / 2`` of the encoded one (geodesic; the three axes' errors add at most, since
the angle between rotations is bi-invariant). Near gimbal lock (b = +-90) the xyz angles of a rotation are not
unique; the decoded rotation is still within that bound.
"""

from __future__ import annotations

import numpy as np


def _rotation():
    from scipy.spatial.transform import Rotation  # imported on use: keeps ``import mov3d.policy`` light

    return Rotation


def bin_width(bins: int) -> float:
    """Degrees per class: 360 / bins."""
    if bins <= 0:
        raise ValueError(f"rotation bins must be > 0, got {bins}")
    return 360.0 / bins


def quat_to_euler(q) -> np.ndarray:
    """Unit quaternions (x, y, z, w) [..., 4] -> xyz Euler angles [..., 3] in degrees (scipy's "xyz", float64).
    A quaternion is normalised first; a zero quaternion is an error (scipy's)."""
    q = np.asarray(q, np.float64)
    e = _rotation().from_quat(q.reshape(-1, 4)).as_euler("xyz", degrees=True)
    return e.reshape(*q.shape[:-1], 3)


def euler_to_quat(e) -> np.ndarray:
    """xyz Euler angles [..., 3] (degrees) -> unit quaternions (x, y, z, w) [..., 4], w >= 0 (one of the two
    signs of a rotation, always the same one)."""
    e = np.asarray(e, np.float64)
    q = _rotation().from_euler("xyz", e.reshape(-1, 3), degrees=True).as_quat()
    q = np.where(q[:, 3:] < 0, -q, q)
    return q.reshape(*e.shape[:-1], 4)


def euler_to_bins(e, bins: int) -> np.ndarray:
    """Degrees [..., 3] -> classes [..., 3] int64 in [0, bins): the nearest centre ``-180 + k w``, wrapped."""
    w = bin_width(bins)
    return np.mod(np.round((np.asarray(e, np.float64) + 180.0) / w), bins).astype(np.int64)


def bins_to_euler(idx, bins: int) -> np.ndarray:
    """Classes [..., 3] -> their centres in degrees [..., 3], in [-180, 180)."""
    idx = np.asarray(idx)
    if idx.size and (idx.min() < 0 or idx.max() >= bins):
        raise ValueError(f"rotation classes must lie in [0, {bins}), got {idx.min()}..{idx.max()}")
    return -180.0 + idx.astype(np.float64) * bin_width(bins)


def quat_to_bins(q, bins: int) -> np.ndarray:
    """Quaternions (x, y, z, w) [..., 4] -> classes [..., 3] int64 (RVT's discretisation, module docstring)."""
    return euler_to_bins(quat_to_euler(q), bins)


def bins_to_quat(idx, bins: int) -> np.ndarray:
    """Classes [..., 3] -> the unit quaternions (x, y, z, w) [..., 4] of their centres, w >= 0."""
    return euler_to_quat(bins_to_euler(idx, bins))


def yaw_quat(q, angle_rad: float) -> np.ndarray:
    """The orientation q (x, y, z, w) [..., 4] turned by ``angle_rad`` about the fixed vertical (z) axis:
    ``R' = Rz(a) R`` (the rotation acts in the world frame, so it composes on the left). w >= 0."""
    R = _rotation()
    q = np.asarray(q, np.float64)
    out = (R.from_euler("z", float(angle_rad)) * R.from_quat(q.reshape(-1, 4))).as_quat()
    out = np.where(out[:, 3:] < 0, -out, out)
    return out.reshape(q.shape)


def geodesic_deg(q1, q2) -> np.ndarray:
    """The angle (degrees, in [0, 180]) of the rotation taking q1 to q2, [..., 4] x [..., 4] -> [...]:
    ``2 atan2(|v|, |w|)`` of ``q1^-1 q2`` (scipy's ``magnitude``), the same for either sign of a quaternion."""
    R = _rotation()
    q1, q2 = np.broadcast_arrays(np.asarray(q1, np.float64), np.asarray(q2, np.float64))
    d = (R.from_quat(q1.reshape(-1, 4)).inv() * R.from_quat(q2.reshape(-1, 4))).magnitude()
    return np.degrees(d).reshape(q1.shape[:-1])

"""Observation -> policy input, after RVT: RGB-D cameras -> merged world cloud -> cropped to the workspace ->
re-rendered by mov3d's renderer (scene mode, fixed bounds) into N orthographic views.

Also the augmentation RVT trains with, applied to the points and the target together: a random translation
(RVT: ±0.125 m on RLBench's ≈1 m workspace; here the same fraction of the workspace size) and a yaw rotation
(±45°) about the workspace centre's vertical axis, which turns the target orientation too (``R' = Rz(a) R``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mov3d.render import PAPER_VIEWS, render_views

#: the [render] settings ``render_policy_views`` takes from a recipe (the others are its arguments)
RENDER_KEYS = ("margin", "background", "hole_target")


def frames_to_cloud(cameras: dict, bounds) -> tuple[np.ndarray, np.ndarray]:
    """Per-camera dicts (rgb, depth m, intrinsics, extrinsics cam->world) -> world cloud cropped to ``bounds``:
    (xyz [N, 3] float32 m, rgb [N, 3] uint8), cameras in order, pixels in row-major order.

    A pixel (u = column, v = row) with depth z inside (near + 1e-6, far - 1e-3) is the camera-frame point

        x_cam = ( (u + 0.5 - cx) / fx z,  -(v + 0.5 - cy) / fy z,  -z )      (OpenGL axes: looks along -z, y up)

    and p = R x_cam + t in the world (float64), kept if its float32 coordinates lie within ``bounds`` (x, y, z
    min, then max; inclusive). The per-column and per-row factors are computed once per image and gathered for
    the pixels with a reading only; the crop compares each coordinate column (the same numbers as computing every
    pixel's ray and testing all three at once, at a fraction of the cost: docs/reproducing.md's act profile)."""
    b = np.asarray(bounds, np.float32).reshape(2, 3)
    xyz, rgb = [], []
    for c in cameras.values():
        z = np.asarray(c["depth"], np.float64)
        h, w = z.shape
        K, E = np.asarray(c["intrinsics"]), np.asarray(c["extrinsics"])
        z = z.reshape(-1)
        pix = np.flatnonzero((z > c.get("near", 0.0) + 1e-6) & (z < c.get("far", 10.0) - 1e-3))  # [n] row-major
        zk = z[pix]
        ax = (np.arange(w) + 0.5 - K[0, 2]) / K[0, 0]  # [W] per column
        ay = -(np.arange(h) + 0.5 - K[1, 2]) / K[1, 1]  # [H] per row
        cam = np.empty((len(pix), 3))  # [n, 3] float64, C order (the layout np.stack of the columns gives)
        row, col = np.divmod(pix, w)
        cam[:, 0] = ax[col] * zk
        cam[:, 1] = ay[row] * zk
        cam[:, 2] = -zk
        p = (cam @ E[:3, :3].T + E[:3, 3]).astype(np.float32)  # [n, 3] world
        keep = np.flatnonzero(_inside(p, b))
        xyz.append(np.take(p, keep, axis=0))  # take: several times faster than p[keep] on rows
        rgb.append(np.take(np.asarray(c["rgb"]).reshape(-1, 3), pix[keep], axis=0))
    if not xyz:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
    return np.concatenate(xyz), np.concatenate(rgb)


def _inside(p: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[n] bool: rows of ``p`` [n, 3] within the box ``b`` [2, 3] (inclusive), column by column."""
    keep = (p[:, 0] >= b[0, 0]) & (p[:, 0] <= b[1, 0])
    for k in (1, 2):
        keep &= (p[:, k] >= b[0, k]) & (p[:, k] <= b[1, k])
    return keep


@dataclass(frozen=True)
class Augmentation:
    """One draw of RVT's augmentation: ``p' = Rz(yaw) (p - centre) + centre + shift`` for points, and
    ``R' = Rz(yaw) R`` for orientations."""

    yaw: float  # radians, about the vertical axis through ``centre``
    shift: np.ndarray  # (3,) m
    centre: np.ndarray  # (3,) m, the workspace centre

    @property
    def matrix(self) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])

    def points(self, p) -> np.ndarray:
        """[..., 3] -> [..., 3] float64."""
        return (np.asarray(p, np.float64) - self.centre) @ self.matrix.T + self.centre + self.shift

    def orientation(self, q) -> np.ndarray:
        """Quaternions (x, y, z, w) [..., 4] -> turned by the yaw [..., 4]."""
        from mov3d.policy.rotation import yaw_quat

        return yaw_quat(q, self.yaw)


def draw_augmentation(bounds, rng: np.random.Generator, translate_frac: float = 0.125,
                      yaw_deg: float = 45.0) -> Augmentation:
    """Yaw uniform in ±``yaw_deg``, then the shift uniform in ±``translate_frac`` x the workspace's largest side,
    per axis (two draws from ``rng``, in this order)."""
    b = np.asarray(bounds, np.float64).reshape(2, 3)
    a = np.deg2rad(rng.uniform(-yaw_deg, yaw_deg))
    t = rng.uniform(-translate_frac, translate_frac, 3) * float(np.max(b[1] - b[0]))
    return Augmentation(float(a), t, b.mean(axis=0))


def augment(xyz: np.ndarray, target: np.ndarray, bounds, rng: np.random.Generator, translate_frac: float = 0.125,
            yaw_deg: float = 45.0) -> tuple[np.ndarray, np.ndarray]:
    """The same random translation and yaw applied to the cloud (N, 3) and the target point (3,)."""
    aug = draw_augmentation(bounds, rng, translate_frac, yaw_deg)
    return aug.points(xyz).astype(np.float32), aug.points(target)


def render_policy_views(xyz: np.ndarray, rgb: np.ndarray, bounds, views=PAPER_VIEWS, size: int = 224,
                        radius: int = 1, blank: bool = False, render: dict | None = None):
    """(rgb uint8 [V, S, S, 3], depth uint16 [V, S, S], cameras) of the cloud in fixed workspace bounds.
    ``blank``: all-empty images with the same cameras (the blank-image control). ``render``: a recipe's
    [render] table, whose ``RENDER_KEYS`` replace base.toml's (a deployed policy passes its training recipe's,
    so acting reads no recipe file); None: base.toml's."""
    extra = {k: render[k] for k in RENDER_KEYS} if render is not None else {}
    out = render_views(xyz if not blank else np.zeros((0, 3), np.float32),
                       rgb if not blank else np.zeros((0, 3), np.uint8), views=views, size=size, bounds=bounds,
                       radius=radius, **extra)
    return out.rgb, out.depth, out.cameras

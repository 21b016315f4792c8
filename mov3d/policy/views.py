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
    """Per-camera dicts (rgb, depth m, intrinsics, extrinsics cam->world) -> world cloud cropped to ``bounds``."""
    xyz, rgb = [], []
    for c in cameras.values():
        h, w = c["depth"].shape
        K, E = np.asarray(c["intrinsics"]), np.asarray(c["extrinsics"])
        v, u = np.mgrid[0:h, 0:w]
        z = c["depth"].astype(np.float64)
        ok = (z > c.get("near", 0.0) + 1e-6) & (z < c.get("far", 10.0) - 1e-3)
        cam = np.stack([(u[ok] + 0.5 - K[0, 2]) / K[0, 0] * z[ok], -(v[ok] + 0.5 - K[1, 2]) / K[1, 1] * z[ok], -z[ok]], 1)
        xyz.append(cam @ E[:3, :3].T + E[:3, 3])
        rgb.append(c["rgb"][ok])
    xyz, rgb = np.concatenate(xyz).astype(np.float32), np.concatenate(rgb)
    b = np.asarray(bounds, np.float32).reshape(2, 3)
    keep = ((xyz >= b[0]) & (xyz <= b[1])).all(axis=1)
    return xyz[keep], rgb[keep]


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

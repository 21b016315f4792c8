"""Observation -> policy input, after RVT: RGB-D cameras -> merged world cloud -> cropped to the workspace ->
re-rendered by mov3d's renderer (scene mode, fixed bounds) into N orthographic views.

Also the augmentation RVT trains with, applied to the points and the target together: a random translation
(RVT: ±0.125 m on RLBench's ≈1 m workspace; here the same fraction of the workspace size) and a yaw rotation
(±45°) about the workspace centre's vertical axis.
"""

from __future__ import annotations

import numpy as np

from mov3d.render import PAPER_VIEWS, render_views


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


def augment(xyz: np.ndarray, target: np.ndarray, bounds, rng: np.random.Generator, translate_frac: float = 0.125,
            yaw_deg: float = 45.0) -> tuple[np.ndarray, np.ndarray]:
    """The same random translation and yaw applied to the cloud (N, 3) and the target point (3,)."""
    b = np.asarray(bounds, np.float64).reshape(2, 3)
    centre = b.mean(axis=0)
    size = float(np.max(b[1] - b[0]))
    a = np.deg2rad(rng.uniform(-yaw_deg, yaw_deg))
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    t = rng.uniform(-translate_frac, translate_frac, 3) * size
    def f(p):
        return (np.asarray(p, np.float64) - centre) @ R.T + centre + t
    return f(xyz).astype(np.float32), f(target)


def render_policy_views(xyz: np.ndarray, rgb: np.ndarray, bounds, views=PAPER_VIEWS, size: int = 224,
                        radius: int = 1, blank: bool = False):
    """(rgb uint8 [V, S, S, 3], depth uint16 [V, S, S], cameras) of the cloud in fixed workspace bounds.
    ``blank``: all-empty images with the same cameras (the blank-image control)."""
    out = render_views(xyz if not blank else np.zeros((0, 3), np.float32),
                       rgb if not blank else np.zeros((0, 3), np.uint8), views=views, size=size, bounds=bounds,
                       radius=radius)
    return out.rgb, out.depth, out.cameras

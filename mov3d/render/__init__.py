"""Stage 2, render: coloured clouds -> orthographic RGB + depth views (a library the policy reuses).

    rendered = render_views(xyz, rgb, views=("top", "front", "back", "left", "right"), size=224)
    rendered.rgb      # [V, S, S, 3] uint8
    rendered.depth    # [V, S, S] uint16, 0 = empty (see cameras.py for the encoding)
    rendered.cameras  # per view: name, 4x4 world_to_view, cube centre/half-extent, size, radius, ...
    xyz = unproject(rendered.depth[0], rendered.cameras[0])   # pixels back to world points

Camera conventions are in ``mov3d.render.cameras`` and docs/cameras.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mov3d.render.cameras import PAPER_VIEWS, VIEW_ROTATIONS, Cube, camera_dict, normalise, parse_views, unproject
from mov3d.render.holes import hole_fraction
from mov3d.render.splat import images_from_keys, zbuffer_keys


@dataclass
class Rendered:
    rgb: np.ndarray  # [V, S, S, 3] uint8
    depth: np.ndarray  # [V, S, S] uint16
    cameras: list[dict]
    views: tuple[str, ...]


def render_views(
    xyz: np.ndarray,
    rgb: np.ndarray,
    views: Sequence[str] = PAPER_VIEWS,
    size: int | None = None,
    bounds: Sequence[float] | None = None,
    radius: int | None = None,
    margin: float | None = None,
    background: Sequence[int] | None = None,
    max_radius: int | None = None,
    hole_target: float | None = None,
) -> Rendered:
    """Render a coloured cloud into orthographic views sharing one cube.

    Args:
        xyz: (N, 3) world points, z up. rgb: (N, 3) uint8.
        views: view names (``cameras.VIEW_ROTATIONS``); default the paper's five.
        size, radius, margin, background, hole_target: None = base.toml's ``[render]`` default (224 px, 1 px, 0.05,
            black, 1 %).
        size: image side in pixels.
        bounds: scene mode — fixed workspace ``[xmin, ymin, zmin, xmax, ymax, zmax]``; points outside are
            dropped and the cube is the one around the bounds (not the cloud). None: the cloud's own cube.
        radius: splat radius in pixels (square of side 2r+1); 0 = one pixel per point.
        margin: relative margin of the per-cloud cube.
        background: RGB of empty pixels.
        max_radius: density-following splats. When above ``radius``, each view whose hole fraction
            (``holes.hole_fraction``: empty pixels inside the 7 x 7-closed silhouette) exceeds ``hole_target``
            is redrawn at radius + 1, + 2, ... up to ``max_radius``, stopping at the first radius within the
            target: a sparse cloud (or a sparse view of one) gets bigger splats, a dense one keeps ``radius``.
            The radius each view used is in its camera dict. Costs one min-filter pass per extra radius.
    Returns:
        ``Rendered`` with rgb [V,S,S,3] uint8, depth [V,S,S] uint16 (0 = empty) and per-view camera dicts.
    """
    from mov3d.config import base_default

    size, radius, margin, hole_target = (base_default(f"render.{k}") if v is None else v for k, v in
                                         (("size", size), ("radius", radius), ("margin", margin),
                                          ("hole_target", hole_target)))
    background = base_default("render.background") if background is None else background
    views = tuple(views)
    for v in views:
        if v not in VIEW_ROTATIONS:
            raise ValueError(f"unknown view {v!r}; known: {', '.join(VIEW_ROTATIONS)}")
    xyz = np.asarray(xyz, np.float32).reshape(-1, 3)
    rgb = np.asarray(rgb, np.uint8).reshape(-1, 3)
    if bounds is not None:
        b = np.asarray(bounds, np.float32).reshape(2, 3)
        keep = (xyz[:, 0] >= b[0, 0]) & (xyz[:, 0] <= b[1, 0])  # inside on every axis, column by column
        for k in (1, 2):
            keep &= (xyz[:, k] >= b[0, k]) & (xyz[:, k] <= b[1, k])
        if not keep.all():  # a policy's cloud arrives already cropped: nothing to copy
            xyz, rgb = xyz[keep], rgb[keep]
        cube = Cube.from_bounds(bounds)
        xt = np.ascontiguousarray(xyz.T)
    else:
        if len(xyz) == 0:
            raise ValueError("cannot render an empty cloud")
        xt = np.ascontiguousarray(xyz.T)  # [3, N]: every pass below reads contiguous rows
        cube = Cube.around(xt, margin)
    bg = np.asarray(background, np.uint8)
    images = np.empty((len(views), size, size, 3), np.uint8)
    depths = np.empty((len(views), size, size), np.uint16)
    keys = zbuffer_keys(xyz, views, cube, size, normalise(xt, cube, transposed=True))
    rgb_ext = np.concatenate([rgb, bg[None]])  # the last row colours empty pixels
    radii = []
    for i, v in enumerate(views):
        r = radius
        images[i], depths[i] = images_from_keys(keys[v], rgb_ext, r)
        while max_radius is not None and r < max_radius and hole_fraction(depths[i]) > hole_target:
            r += 1
            images[i], depths[i] = images_from_keys(keys[v], rgb_ext, r)
        radii.append(r)
    cams = [camera_dict(v, cube, size, r, bg) for v, r in zip(views, radii)]
    return Rendered(images, depths, cams, views)


__all__ = ["PAPER_VIEWS", "VIEW_ROTATIONS", "Cube", "Rendered", "parse_views", "render_views", "unproject"]

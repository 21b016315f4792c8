"""Meshes -> coloured point clouds: area-weighted surface sampling with colour lookup.

Colour per sampled point, in this order of preference (per mesh of a flattened scene):

1. ``texture``  the base-colour texture at the point's interpolated UV (nearest texel, UVs wrap as glTF's
   default REPEAT sampler), times the PBR ``baseColorFactor``;
2. ``vertex``   vertex colours interpolated with the point's barycentric coordinates (glTF ``COLOR_0`` too);
3. ``face``     per-face colours;
4. ``material`` the material's constant colour (PBR ``baseColorFactor`` or OBJ ``Kd``), e.g. factor-only PBR
   without UVs;
5. ``none``     neutral grey (128, 128, 128).

trimesh's own ``sample_color=True`` fails on PBR materials and on textures without UVs; reading the
material ourselves handles both without converting it. Scene graphs are flattened with their node
transforms (``Scene.dump``) before sampling, so instanced parts land where the file places them.
"""

from __future__ import annotations

import numpy as np
import trimesh

from mov3d.errors import InputError

GREY = np.array([128, 128, 128], np.uint8)


def flatten(geom) -> tuple[list[trimesh.Trimesh], list[trimesh.PointCloud]]:
    """Meshes (with faces) and point clouds of a loaded file, node transforms applied."""
    parts = geom.dump(concatenate=False) if isinstance(geom, trimesh.Scene) else [geom]
    meshes = [g for g in parts if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0]
    clouds = [g for g in parts if isinstance(g, trimesh.PointCloud) and len(g.vertices) > 0]
    return meshes, clouds


def _rgba_u8(color) -> np.ndarray:
    c = np.asarray(color, dtype=np.float64).reshape(-1)
    if c.size == 3:
        c = np.append(c, 1.0 if c.max() <= 1.0 else 255.0)
    if c.max() <= 1.0 and np.issubdtype(np.asarray(color).dtype, np.floating):
        c = c * 255.0
    return np.clip(np.round(c[:4]), 0, 255).astype(np.uint8)


def _material_color_and_image(material):
    """(constant RGBA uint8 or None, texture image or None) of a trimesh material."""
    if material is None:
        return None, None
    if isinstance(material, trimesh.visual.material.PBRMaterial):
        factor = None if material.baseColorFactor is None else _rgba_u8(material.baseColorFactor)
        return factor, material.baseColorTexture
    image = getattr(material, "image", None)
    diffuse = getattr(material, "diffuse", None)
    return (None if diffuse is None else _rgba_u8(diffuse)), image


def _texture_lookup(image, uv: np.ndarray) -> np.ndarray:
    """Nearest-texel colours (n,3) uint8 for UVs (n,2); v points up in the image (glTF/OBJ convention)."""
    tex = np.asarray(image.convert("RGB"))
    h, w = tex.shape[:2]
    u = np.mod(uv[:, 0], 1.0)
    v = np.mod(uv[:, 1], 1.0)
    col = np.clip(np.floor(u * w).astype(np.int64), 0, w - 1)
    row = np.clip(np.floor((1.0 - v) * h).astype(np.int64), 0, h - 1)
    return tex[row, col]


def mesh_colors(mesh: trimesh.Trimesh, faces: np.ndarray, bary: np.ndarray) -> tuple[np.ndarray, str]:
    """Colours (n,3) uint8 of points on ``faces`` with barycentric coords ``bary`` (n,3), and their kind."""
    n = len(faces)
    vis = mesh.visual
    tri = mesh.faces[faces]  # [n, 3] vertex ids
    if isinstance(vis, trimesh.visual.TextureVisuals):
        factor, image = _material_color_and_image(vis.material)
        uv = vis.uv
        if image is not None and uv is not None and len(uv) == len(mesh.vertices):
            uvs = np.einsum("nk,nkd->nd", bary, np.asarray(uv, np.float64)[tri])
            rgb = _texture_lookup(image, uvs)
            if factor is not None:
                rgb = np.round(rgb.astype(np.float64) * (factor[:3] / 255.0)).astype(np.uint8)
            return rgb, "texture"
        vcol = vis.vertex_attributes.get("color") if hasattr(vis, "vertex_attributes") else None
        if vcol is not None and len(vcol) == len(mesh.vertices):
            return _interp(np.asarray(vcol), tri, bary), "vertex"
        if factor is not None:
            return np.broadcast_to(factor[:3], (n, 3)).copy(), "material"
        return np.broadcast_to(GREY, (n, 3)).copy(), "none"
    if isinstance(vis, trimesh.visual.ColorVisuals) and vis.defined:
        if vis.kind == "vertex":
            return _interp(np.asarray(vis.vertex_colors), tri, bary), "vertex"
        if vis.kind == "face":
            return np.asarray(vis.face_colors)[faces, :3].astype(np.uint8), "face"
    return np.broadcast_to(GREY, (n, 3)).copy(), "none"


def _interp(vcol: np.ndarray, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
    c = vcol[:, :3].astype(np.float64)
    if vcol.dtype != np.uint8 and c.max() <= 1.0:
        c = c * 255.0
    return np.clip(np.round(np.einsum("nk,nkd->nd", bary, c[tri])), 0, 255).astype(np.uint8)


def sample_meshes(meshes: list[trimesh.Trimesh], n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, str]:
    """``n`` points area-weighted over all ``meshes``: (xyz (n,3) float64, rgb (n,3) uint8, colour kinds).

    Points are split between meshes by a multinomial draw on their areas, then sampled uniformly on
    each mesh's surface (trimesh). Degenerate (zero-area or non-finite) meshes get no points.
    """
    areas = np.array([m.area if np.isfinite(m.vertices).all() else 0.0 for m in meshes], dtype=np.float64)
    areas[~np.isfinite(areas)] = 0.0
    if areas.sum() <= 0:
        raise InputError("empty", "mesh has no surface area (degenerate or empty)")
    counts = rng.multinomial(n, areas / areas.sum())
    xyz, rgb, kinds = [], [], set()
    for mesh, c in zip(meshes, counts):
        if c == 0:
            continue
        pts, faces, bary = trimesh.sample.sample_surface(mesh, int(c), return_barycentric=True,
                                                         seed=int(rng.integers(2**63 - 1)))
        col, kind = mesh_colors(mesh, faces, bary)
        xyz.append(pts)
        rgb.append(col)
        kinds.add(kind)
    return np.concatenate(xyz), np.concatenate(rgb), ",".join(sorted(kinds))


def cloud_points(clouds: list[trimesh.PointCloud], n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, str]:
    """Points of point-cloud geometry, uniformly down-sampled to at most ``n`` (kept in file order)."""
    xyz = np.concatenate([np.asarray(c.vertices, np.float64) for c in clouds])
    cols = []
    for c in clouds:
        cc = getattr(c, "colors", None)
        cc = np.asarray(cc) if cc is not None else np.zeros((0, 4))
        cols.append(cc[:, :3].astype(np.uint8) if len(cc) == len(c.vertices) else np.broadcast_to(GREY, (len(c.vertices), 3)))
    rgb = np.concatenate(cols)
    if len(xyz) > n:
        idx = np.sort(rng.choice(len(xyz), size=n, replace=False))
        xyz, rgb = xyz[idx], rgb[idx]
    return xyz, rgb, "vertex"

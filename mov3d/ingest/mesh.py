"""Meshes -> coloured point clouds: area-weighted surface sampling with colour lookup.

Colour per sampled point, in this order of preference (per mesh of a flattened scene):

1. ``texture``  the base-colour texture at the point's interpolated UV (nearest texel, UVs wrap as glTF's
   default REPEAT sampler); for glTF times ``baseColorFactor`` (in linear light, see below). An OBJ's
   ``map_Kd`` replaces its ``Kd``, as Blender's OBJ importer does;
2. ``vertex``   vertex colours interpolated with the point's barycentric coordinates (glTF ``COLOR_0`` too);
3. ``face``     per-face colours;
4. ``material`` the material's constant colour (PBR ``baseColorFactor`` or OBJ ``Kd``), e.g. factor-only PBR,
   or a mesh with UVs but no image;
5. ``none``     neutral grey (128, 128, 128).

Colour spaces: clouds store sRGB. glTF's ``baseColorFactor`` and ``COLOR_0`` are linear by the glTF spec
(``linear=True`` for glTF files), so they are converted with the sRGB transfer function (0.8 -> 231, as a
renderer shows it); base-colour textures are sRGB already and sampled as is (a texture times a factor is
``srgb(linear(texel) * factor)``). OBJ ``Kd``, PLY/OFF vertex colours and STL are stored values, taken as sRGB.

A mesh with UVs but no image (an OBJ whose ``.mtl`` is missing, say) gets trimesh's 2 x 2 grey placeholder
image; it is recognised (``is_placeholder``) and never sampled as the object's colour.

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


def linear_to_srgb_u8(c: np.ndarray) -> np.ndarray:
    """Linear-light colours (uint8 0..255 or float 0..1) -> sRGB uint8, the sRGB transfer function (IEC 61966-2-1)."""
    x = np.asarray(c, np.float64)
    if np.asarray(c).dtype == np.uint8 or x.max(initial=0.0) > 1.0:
        x = x / 255.0
    x = np.clip(x, 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.clip(np.round(s * 255.0), 0, 255).astype(np.uint8)


def srgb_u8_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB uint8 -> linear light float64 in 0..1 (inverse of ``linear_to_srgb_u8``)."""
    x = np.asarray(c, np.float64) / 255.0
    return np.where(x <= 0.04045, x / 12.92, np.power((x + 0.055) / 1.055, 2.4))


def is_placeholder(image) -> bool:
    """trimesh's stand-in for a missing texture (``visual.material.color_image()``): 2 x 2, one colour."""
    if image is None:
        return False
    if image.size != (2, 2):
        return False
    px = np.asarray(image.convert("RGBA")).reshape(-1, 4)
    return bool((px == px[0]).all())


def _is_default_material(material) -> bool:
    """trimesh's ``empty_material()`` (no material in the file): a SimpleMaterial with a placeholder image."""
    return isinstance(material, trimesh.visual.material.SimpleMaterial) and is_placeholder(material.image)


def _material_color_and_image(material):
    """(constant RGBA uint8 or None, texture image or None) of a trimesh material (placeholders dropped)."""
    if material is None or _is_default_material(material):
        return None, None
    if isinstance(material, trimesh.visual.material.PBRMaterial):
        factor = None if material.baseColorFactor is None else _rgba_u8(material.baseColorFactor)
        image = material.baseColorTexture
        return factor, (None if is_placeholder(image) else image)
    image = getattr(material, "image", None)
    diffuse = getattr(material, "diffuse", None)
    return (None if diffuse is None else _rgba_u8(diffuse)), (None if is_placeholder(image) else image)


def _texture_lookup(image, uv: np.ndarray) -> np.ndarray:
    """Nearest-texel colours (n,3) uint8 for UVs (n,2); v points up in the image (glTF/OBJ convention)."""
    tex = np.asarray(image.convert("RGB"))
    h, w = tex.shape[:2]
    u = np.mod(uv[:, 0], 1.0)
    v = np.mod(uv[:, 1], 1.0)
    col = np.clip(np.floor(u * w).astype(np.int64), 0, w - 1)
    row = np.clip(np.floor((1.0 - v) * h).astype(np.int64), 0, h - 1)
    return tex[row, col]


def mesh_colors(mesh: trimesh.Trimesh, faces: np.ndarray, bary: np.ndarray,
                linear: bool = False) -> tuple[np.ndarray, str]:
    """sRGB colours (n,3) uint8 of points on ``faces`` with barycentric coords ``bary`` (n,3), and their kind.

    ``linear``: the file's factors and vertex colours are linear light (glTF), converted to sRGB here.
    """
    n = len(faces)
    vis = mesh.visual
    tri = mesh.faces[faces]  # [n, 3] vertex ids
    to_srgb = linear_to_srgb_u8 if linear else (lambda c: np.asarray(c, np.uint8))
    if isinstance(vis, trimesh.visual.TextureVisuals):
        factor, image = _material_color_and_image(vis.material)
        uv = vis.uv
        if image is not None and uv is not None and len(uv) == len(mesh.vertices):
            uvs = np.einsum("nk,nkd->nd", bary, np.asarray(uv, np.float64)[tri])
            rgb = _texture_lookup(image, uvs)
            pbr = isinstance(vis.material, trimesh.visual.material.PBRMaterial)
            if pbr and factor is not None and (factor[:3] != 255).any():
                # glTF: base colour = factor (linear) x texture (sRGB-decoded), shown in sRGB
                rgb = linear_to_srgb_u8(srgb_u8_to_linear(rgb) * (factor[:3] / 255.0))
            return rgb, "texture"
        vcol = vis.vertex_attributes.get("color") if hasattr(vis, "vertex_attributes") else None
        if vcol is not None and len(vcol) == len(mesh.vertices):
            return to_srgb(_interp(np.asarray(vcol), tri, bary)), "vertex"
        if factor is not None:
            return np.broadcast_to(to_srgb(factor[:3]), (n, 3)).copy(), "material"
        return np.broadcast_to(GREY, (n, 3)).copy(), "none"
    if isinstance(vis, trimesh.visual.ColorVisuals) and vis.defined:
        if vis.kind == "vertex":
            return to_srgb(_interp(np.asarray(vis.vertex_colors), tri, bary)), "vertex"
        if vis.kind == "face":
            return to_srgb(np.asarray(vis.face_colors)[faces, :3].astype(np.uint8)), "face"
    return np.broadcast_to(GREY, (n, 3)).copy(), "none"


def _interp(vcol: np.ndarray, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
    c = vcol[:, :3].astype(np.float64)
    if vcol.dtype != np.uint8 and c.max() <= 1.0:
        c = c * 255.0
    return np.clip(np.round(np.einsum("nk,nkd->nd", bary, c[tri])), 0, 255).astype(np.uint8)


def sample_meshes(meshes: list[trimesh.Trimesh], n: int, rng: np.random.Generator,
                  linear: bool = False) -> tuple[np.ndarray, np.ndarray, str]:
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
        col, kind = mesh_colors(mesh, faces, bary, linear)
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

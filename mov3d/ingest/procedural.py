"""The embedded demo: deterministic procedural data written in the real source formats.

``write_procedural_sources`` writes, under ``WORK/demo-sources/``:

- ``objaverse/``  ``n`` objects cycling through the formats and colour paths ingest supports: a GLB with a
  two-colour texture, a vertex-coloured binary PLY mesh, an OBJ + MTL (material colour), an STL (no colour),
  and a GLB with a factor-only PBR material (no UVs);
- ``toscene/TO_vanilla``, ``toscene/TO_crowd``  ``n`` tabletop scenes as TO-Scene ``.npz`` (xyz, color,
  semantic and instance labels): a table with a few (vanilla) or many (crowd) objects;
- ``scannet/scans/scene09SS_RR/``  ``max(1, n // 4)`` room-like spaces scanned twice each, as ScanNet
  ``_vh_clean_2.ply`` meshes with a per-scan ``axisAlignment`` in ``sceneSSSS_RR.txt``.

Everything is drawn from ``numpy.random.default_rng(seed)``, so the same ``n`` and ``seed`` give the
same bytes; files are written only when their bytes change. ``ingest_procedural`` then runs the real
ingesters on those folders (marked ``synthetic``, licence CC0-1.0).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image
from plyfile import PlyData, PlyElement

from mov3d.ingest.mesh import srgb_u8_to_linear
from mov3d.progress import stage_of
from mov3d.store.atomic import npz_bytes, replace_if_changed

PROCEDURAL_LICENSE = "CC0-1.0"
ROOM_CELL = 0.08  # longest mesh edge of a demo room (m): ~80K-150K vertices per scan, as ScanNet's _vh_clean_2 meshes
PALETTE = np.array([
    [230, 57, 70], [241, 250, 238], [168, 218, 220], [69, 123, 157], [29, 53, 87], [244, 162, 97],
    [42, 157, 143], [233, 196, 106], [231, 111, 81], [131, 56, 236], [58, 134, 255], [255, 190, 11],
], dtype=np.uint8)


def _color(rng: np.random.Generator) -> np.ndarray:
    return PALETTE[rng.integers(len(PALETTE))]


def _primitive(rng: np.random.Generator, kind: int) -> trimesh.Trimesh:
    s = rng.uniform(0.5, 1.5, size=3)
    if kind == 0:
        m = trimesh.creation.box(extents=s)
    elif kind == 1:
        m = trimesh.creation.icosphere(subdivisions=3, radius=0.5 * s[0])
        m.apply_scale([1.0, s[1] / s[0], s[2] / s[0]])
    elif kind == 2:
        m = trimesh.creation.cylinder(radius=0.3 * s[0], height=s[2], sections=32)
    elif kind == 3:
        m = trimesh.creation.cone(radius=0.4 * s[0], height=s[2], sections=32)
    else:
        m = trimesh.creation.capsule(height=s[2], radius=0.25 * s[0], count=[16, 16])
    return m


def _textured_box(rng: np.random.Generator) -> trimesh.Trimesh:
    """A box whose texture is two-coloured (left half / right half of the image)."""
    box = trimesh.creation.box(extents=rng.uniform(0.6, 1.4, size=3))
    # explicit per-face UVs: unshare vertices so every triangle gets its own UV triangle
    verts = box.vertices[box.faces].reshape(-1, 3)
    faces = np.arange(len(verts)).reshape(-1, 3)
    # faces on the +x side get u in the left half, all others the right half
    centers = verts.reshape(-1, 3, 3).mean(axis=1)
    left = centers[:, 0] > 0
    uv = np.tile(np.array([[0.1, 0.1], [0.4, 0.1], [0.4, 0.9]]), (len(faces), 1)).reshape(-1, 3, 2)
    uv[~left] += np.array([0.5, 0.0])
    img = np.zeros((8, 8, 3), np.uint8)
    a, b = _color(rng), _color(rng)
    while np.array_equal(a, b):
        b = _color(rng)
    img[:, :4], img[:, 4:] = a, b
    mat = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(img), baseColorFactor=[255, 255, 255, 255])
    visual = trimesh.visual.TextureVisuals(uv=uv.reshape(-1, 2), material=mat)
    return trimesh.Trimesh(verts, faces, visual=visual, process=False)


def _object_bytes(i: int, rng: np.random.Generator) -> dict[str, bytes]:
    """Files of demo object ``i`` (name -> bytes); the format cycles with ``i``."""
    kind = i % 5
    name = f"demo_object_{i:04d}"
    if kind == 0:
        return {f"{name}.glb": _textured_box(rng).export(file_type="glb")}
    if kind == 1:
        m = _primitive(rng, 1)
        h = (m.vertices[:, 1] - m.vertices[:, 1].min()) / max(np.ptp(m.vertices[:, 1]), 1e-9)
        c0, c1 = _color(rng).astype(float), _color(rng).astype(float)
        vc = np.round(c0[None] * (1 - h[:, None]) + c1[None] * h[:, None]).astype(np.uint8)
        m.visual = trimesh.visual.ColorVisuals(m, vertex_colors=np.column_stack([vc, np.full(len(vc), 255, np.uint8)]))
        return {f"{name}.ply": m.export(file_type="ply", encoding="binary")}
    if kind == 2:
        m = _primitive(rng, 2)
        mat = trimesh.visual.material.SimpleMaterial(diffuse=np.append(_color(rng), 255), name=f"{name}_mat")
        m.visual = trimesh.visual.TextureVisuals(material=mat)
        text, files = trimesh.exchange.obj.export_obj(m, include_texture=True, return_texture=True,
                                                      mtl_name=f"{name}.mtl")
        out = {f"{name}.obj": text.encode()}
        out.update({k: v for k, v in files.items()})
        return out
    if kind == 3:
        return {f"{name}.stl": _primitive(rng, 3).export(file_type="stl")}
    m = _primitive(rng, 4)
    # glTF factors are linear light: write the palette's sRGB colour as the linear factor that displays it
    mat = trimesh.visual.material.PBRMaterial(baseColorFactor=np.append(srgb_u8_to_linear(_color(rng)), 1.0))
    m.visual = trimesh.visual.TextureVisuals(material=mat)
    return {f"{name}.glb": m.export(file_type="glb")}


def _sample_parts(parts: list[tuple[trimesh.Trimesh, np.ndarray, int, int]], n: int, rng: np.random.Generator):
    """Area-weighted samples of coloured, labelled parts -> xyz, rgb, semantic, instance."""
    areas = np.array([p[0].area for p in parts])
    counts = rng.multinomial(n, areas / areas.sum())
    xyz, rgb, sem, ins = [], [], [], []
    for (mesh, color, s, k), c in zip(parts, counts):
        pts, _ = trimesh.sample.sample_surface(mesh, int(c), seed=int(rng.integers(2**31)))
        xyz.append(pts)
        jitter = rng.integers(-12, 13, size=(int(c), 3))
        rgb.append(np.clip(color.astype(int)[None] + jitter, 0, 255).astype(np.uint8))
        sem.append(np.full(int(c), s, np.int32))
        ins.append(np.full(int(c), k, np.int32))
    return np.concatenate(xyz).astype(np.float32), np.concatenate(rgb), np.concatenate(sem), np.concatenate(ins)


def _tabletop_bytes(rng: np.random.Generator, crowd: bool) -> bytes:
    w, d, h = rng.uniform(1.0, 1.6), rng.uniform(0.6, 1.0), 0.75
    top = trimesh.creation.box(extents=[w, d, 0.04])
    top.apply_translation([0, 0, h])
    parts = [(top, _color(rng), 1, 0)]
    for k, (sx, sy) in enumerate([(-1, -1), (-1, 1), (1, -1), (1, 1)]):
        leg = trimesh.creation.box(extents=[0.05, 0.05, h])
        leg.apply_translation([sx * (w / 2 - 0.05), sy * (d / 2 - 0.05), h / 2])
        parts.append((leg, parts[0][1], 1, 0))
    n_obj = int(rng.integers(8, 15)) if crowd else int(rng.integers(2, 5))
    for k in range(n_obj):
        m = _primitive(rng, int(rng.integers(5)))
        m.apply_scale(rng.uniform(0.08, 0.18))
        lo = m.bounds[0]
        m.apply_translation([rng.uniform(-w / 2 + 0.1, w / 2 - 0.1), rng.uniform(-d / 2 + 0.1, d / 2 - 0.1), h + 0.02 - lo[2]])
        parts.append((m, _color(rng), 2 + int(rng.integers(5)), k + 1))
    xyz, rgb, sem, ins = _sample_parts(parts, 30000 if crowd else 20000, rng)
    return npz_bytes(xyz=xyz, color=rgb, semantic_label=sem, instance_label=ins)


def _room(rng: np.random.Generator, cell: float = ROOM_CELL) -> trimesh.Trimesh:
    """A room-like mesh: floor, four walls and some furniture blocks, vertex-coloured per part."""
    L, W, H = rng.uniform(4, 7), rng.uniform(3, 5), 2.5
    pieces = []
    def add(extents, center, color):
        b = trimesh.creation.box(extents=extents)
        b.apply_translation(center)
        b = b.subdivide_to_size(cell)  # edges <= cell: ScanNet-like vertex density
        pieces.append((b, color))
    add([L, W, 0.05], [L / 2, W / 2, -0.025], np.array([150, 120, 90], np.uint8))
    wall = np.array([220, 220, 210], np.uint8)
    add([L, 0.1, H], [L / 2, -0.05, H / 2], wall)
    add([L, 0.1, H], [L / 2, W + 0.05, H / 2], wall)
    add([0.1, W, H], [-0.05, W / 2, H / 2], wall)
    add([0.1, W, H], [L + 0.05, W / 2, H / 2], wall)
    for _ in range(int(rng.integers(3, 7))):
        e = rng.uniform([0.4, 0.4, 0.4], [1.5, 1.0, 1.2])
        add(e, [rng.uniform(e[0] / 2, L - e[0] / 2), rng.uniform(e[1] / 2, W - e[1] / 2), e[2] / 2], _color(rng))
    verts, faces, colors, off = [], [], [], 0
    for m, c in pieces:
        verts.append(m.vertices)
        faces.append(m.faces + off)
        colors.append(np.broadcast_to(c, (len(m.vertices), 3)))
        off += len(m.vertices)
    return trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces),
                           vertex_colors=np.concatenate(colors), process=False)


def _scan_bytes(room: trimesh.Trimesh, rng: np.random.Generator) -> tuple[bytes, bytes]:
    """One 'scan' of a room: the mesh in a random scanner frame + the axisAlignment that undoes it."""
    yaw = rng.uniform(-np.pi, np.pi)
    t = np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), 0.0])
    scan_from_room = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
    scan_from_room[:3, 3] = t
    v = trimesh.transform_points(room.vertices, scan_from_room) + rng.normal(0, 0.01, size=room.vertices.shape)
    col = np.asarray(room.visual.vertex_colors)[:, :3]
    vertex = np.empty(len(v), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("green", "u1"),
                                     ("blue", "u1"), ("alpha", "u1")])
    vertex["x"], vertex["y"], vertex["z"] = v[:, 0], v[:, 1], v[:, 2]
    vertex["red"], vertex["green"], vertex["blue"], vertex["alpha"] = col[:, 0], col[:, 1], col[:, 2], 255
    face = np.empty(len(room.faces), dtype=[("vertex_indices", "i4", (3,))])
    face["vertex_indices"] = room.faces
    buf = io.BytesIO()
    PlyData([PlyElement.describe(vertex, "vertex"), PlyElement.describe(face, "face", len_types={"vertex_indices": "u1"})],
            byte_order="<").write(buf)
    align = np.linalg.inv(scan_from_room)
    txt = "axisAlignment = " + " ".join(f"{x:.9g}" for x in align.reshape(-1)) + "\nsceneType = Demo room\n"
    return buf.getvalue(), txt.encode()


def write_procedural_sources(folder: Path, n: int = 8, seed: int = 0) -> dict[str, Path]:
    """Write the demo's source files under ``folder``; returns the root per source."""
    roots = {"objaverse": folder / "objaverse", "toscene": folder / "toscene", "scannet": folder / "scannet"}
    rng = np.random.default_rng([seed, 1])
    for i in range(n):
        for name, data in _object_bytes(i, rng).items():
            replace_if_changed(roots["objaverse"] / name, data)
    rng = np.random.default_rng([seed, 2])
    for i in range(n):
        crowd = i % 2 == 1
        sub = "TO_crowd" if crowd else "TO_vanilla"
        replace_if_changed(roots["toscene"] / sub / f"demo_{'crowd' if crowd else 'vanilla'}_{i:04d}.npz",
                           _tabletop_bytes(rng, crowd))
    rng = np.random.default_rng([seed, 3])
    for s in range(max(1, n // 4)):
        room = _room(rng)
        for r in range(2):
            scene = f"scene{9000 + s:04d}_{r:02d}"
            ply, txt = _scan_bytes(room, rng)
            replace_if_changed(roots["scannet"] / "scans" / scene / f"{scene}_vh_clean_2.ply", ply)
            replace_if_changed(roots["scannet"] / "scans" / scene / f"{scene}.txt", txt)
    return roots


def ingest_procedural(work, recipe: dict, n: int | None = None, seed: int | None = None, workers: int | None = None,
                limit: int | None = None, progress=None, executor=None) -> list:
    """Write the demo sources (if changed) and ingest them with the real ingesters (``progress``: one
    ``stage("ingest demo/<source>")`` per source)."""
    from mov3d.ingest.api import ingest

    n = int(recipe["demo"]["n"] if n is None else n)
    seed = int(recipe["demo"]["seed"] if seed is None else seed)
    roots = write_procedural_sources(work.procedural_sources, n, seed)
    summaries = []
    for source in ("objaverse", "toscene", "scannet"):
        summaries.append(ingest(source, work, recipe, root=roots[source], workers=workers, limit=limit,
                                executor=executor, progress=stage_of(progress, f"ingest demo/{source}"),
                                extra_params={"synthetic": True, "license": PROCEDURAL_LICENSE}))
    return summaries

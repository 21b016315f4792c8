"""ScanNet v2 scans -> axis-aligned clouds, each cut into partitions of equal point count.

Input layout (docs/data-formats.md): ``ROOT[/scans]/sceneSSSS_RR/sceneSSSS_RR_vh_clean_2.ply`` (binary PLY,
vertex x,y,z float32 + red,green,blue[,alpha] uint8, faces) and ``sceneSSSS_RR.txt`` with an
``axisAlignment = m00 m01 ... m33`` line (row-major 4x4).

Surface sampling (``points_per_partition`` > 0, the default): the mesh's vertices alone leave holes in a
224-px view of a room quarter (ScanNet meshes have ~80K-150K vertices per scan), so after alignment the
*faces* are sampled, area-weighted, ``partitions * points_per_partition`` points with barycentric vertex
colours (``surface.sample_triangles``), seeded by the scan's id and the parameter hash (deterministic). The
samples are then partitioned as below, so every partition holds exactly ``points_per_partition`` points.
``points_per_partition = 0`` keeps the mesh vertices (the cloud is the vertex set); a PLY without faces
keeps its vertices too, with a ``no_faces`` warning.

Partition rule (the paper cuts each scene into four; no official code exists):
after alignment, with P = ``partitions`` = ``nx * ny`` (``ny`` the largest divisor of P not above sqrt(P),
so 4 = 2x2, 2 = 2x1, 6 = 3x2), sort the points by x (ties broken by vertex index) and cut them into ``nx``
slabs of equal count, then sort each slab by y and cut it into ``ny`` parts of equal count. Counts differ
by at most one point; every point lands in exactly one partition. Partition ``i*ny + j`` is x-slab ``i``,
y-part ``j``; its cut values are recorded in ``partition_bounds``. Cutting both halves at the global
median y instead would leave diagonal rooms with empty quadrants.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from plyfile import PlyData

from mov3d.errors import InputError, Mov3dError
from mov3d.ingest.common import (
    Task,
    derive_seed,
    downsample_indices,
    finish_cloud,
    fingerprint,
    read_ply,
)
from mov3d.ingest.state import ItemResult
from mov3d.ingest.surface import sample_triangles
from mov3d.store.hashing import sha256_file
from mov3d.store.clouds import Cloud

NAME = "scannet"
_SCENE_DIR = re.compile(r"^scene(\d{4})_(\d{2})$")


def discover(root: Path, params: dict) -> Iterator[tuple[str, str]]:
    """Every ``sceneSSSS_RR/`` directly under ROOT or ROOT/scans, in sorted order; ROOT may also be one scene
    folder. A root with no scene folder is an error naming the layout (not "0 inputs")."""
    if _SCENE_DIR.match(root.name):
        scenes = [root]
    else:
        base = root / "scans" if (root / "scans").is_dir() else root
        scenes = sorted(p for p in base.iterdir() if p.is_dir() and _SCENE_DIR.match(p.name))
    if not scenes:
        raise Mov3dError(f"no ScanNet scene folders (sceneSSSS_RR/) in {root} or {root / 'scans'}: pass the folder "
                         f"that holds them, or one scene folder, as --root")
    for d in scenes:
        ply = d / f"{d.name}_vh_clean_2.ply"
        txt = d / f"{d.name}.txt"
        yield ply.relative_to(root).as_posix(), fingerprint(ply, txt)


def read_alignment(txt: Path) -> np.ndarray | None:
    """The 4x4 ``axisAlignment`` matrix from a scan's .txt, or None when the file or key is absent."""
    if not txt.exists():
        return None
    for line in txt.read_text(errors="replace").splitlines():
        key, sep, value = line.partition("=")
        if sep and key.strip() == "axisAlignment":
            try:
                vals = [float(v) for v in value.split()]
            except ValueError:
                raise InputError("bad_alignment", f"axisAlignment in {txt.name} is not 16 numbers") from None
            if len(vals) != 16 or not all(math.isfinite(v) for v in vals):
                raise InputError("bad_alignment",
                                 f"axisAlignment in {txt.name} has {len(vals)} values, expected 16 finite")
            m = np.array(vals, dtype=np.float64).reshape(4, 4)
            if abs(np.linalg.det(m[:3, :3])) < 1e-8:
                raise InputError("bad_alignment", f"axisAlignment in {txt.name} is singular")
            return m
    return None


def read_scannet_ply(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertex positions (N,3) float64, colours (N,3) uint8 and triangles (M,3) int64 of a ScanNet mesh PLY.

    Polygons with more than three corners are fan-triangulated; a PLY without faces gives M = 0.
    """
    if not path.exists():
        raise InputError("missing_file", f"{path.name} not found in the scene folder")
    if path.stat().st_size == 0:
        raise InputError("parse_error", "zero-byte PLY file")
    try:
        ply = read_ply(path)
        v = ply["vertex"]
        xyz = np.stack([np.asarray(v[c], dtype=np.float64) for c in ("x", "y", "z")], axis=1)
        names = v.data.dtype.names
        if all(c in names for c in ("red", "green", "blue")):
            rgb = np.stack([np.asarray(v[c]) for c in ("red", "green", "blue")], axis=1)
            if rgb.dtype != np.uint8:  # float colours in [0, 1]
                rgb = np.clip(np.round(rgb.astype(np.float64) * 255.0), 0, 255)
            rgb = rgb.astype(np.uint8)
        else:
            rgb = np.full((len(xyz), 3), 128, np.uint8)
        faces = _triangles(ply, len(xyz))
    except InputError:
        raise
    except Exception as e:  # plyfile raises several types for truncated or inconsistent files
        raise InputError("parse_error", f"unreadable PLY: {type(e).__name__}: {e}") from None
    return xyz, rgb, faces


def _triangles(ply: PlyData, n_vertices: int) -> np.ndarray:
    if "face" not in [el.name for el in ply.elements] or ply["face"].count == 0:
        return np.zeros((0, 3), np.int64)
    lists = ply["face"].data[ply["face"].data.dtype.names[0]]
    if lists.dtype != object:  # read with known_list_len: already (M, 3)
        faces = np.asarray(lists, np.int64).reshape(-1, 3)
    else:
        tris = [np.stack([np.full(len(f) - 2, f[0]), f[1:-1], f[2:]], 1) for f in lists if len(f) >= 3]
        faces = np.concatenate(tris).astype(np.int64) if tris else np.zeros((0, 3), np.int64)
    if len(faces) and (faces.min() < 0 or faces.max() >= n_vertices):
        raise InputError("parse_error", "a face refers to a vertex the PLY does not have")
    return faces


def grid_shape(partitions: int) -> tuple[int, int]:
    """(nx, ny) with nx * ny = partitions and ny the largest divisor not above sqrt(partitions)."""
    if partitions < 1:
        raise ValueError("partitions must be >= 1")
    ny = max(d for d in range(1, int(math.isqrt(partitions)) + 1) if partitions % d == 0)
    return partitions // ny, ny


def partition_indices(xyz: np.ndarray, partitions: int) -> list[tuple[np.ndarray, list[float]]]:
    """Split point indices into equal-count x-slabs, then y-parts (see module docstring).

    Returns per partition (sorted indices, [xmin, xmax, ymin, ymax] of the points it holds).
    """
    nx, ny = grid_shape(partitions)
    n = len(xyz)
    order_x = np.lexsort((np.arange(n), xyz[:, 0]))  # by x, ties by index
    out = []
    for slab in np.array_split(order_x, nx):
        order_y = slab[np.lexsort((slab, xyz[slab, 1]))]
        for part in np.array_split(order_y, ny):
            idx = np.sort(part)
            if len(idx):
                p = xyz[idx]
                bounds = [float(p[:, 0].min()), float(p[:, 0].max()), float(p[:, 1].min()), float(p[:, 1].max())]
            else:
                bounds = [math.nan] * 4
            out.append((idx, bounds))
    return out


def process(task: Task) -> ItemResult:
    ply = task.path
    scene = ply.parent.name
    space = _SCENE_DIR.match(scene).group(1)
    warnings: list[str] = []
    align = read_alignment(ply.parent / f"{scene}.txt")
    xyz, rgb, faces = read_scannet_ply(ply)
    src_sha = sha256_file(ply)
    if align is None:
        warnings.append("no_alignment: no axisAlignment, identity used")
        aligned = xyz
    else:
        aligned = xyz @ align[:3, :3].T + align[:3, 3]
    n_vertices = len(aligned)
    ok = np.isfinite(aligned).all(axis=1)
    n_bad = int((~ok).sum())
    if n_bad:
        warnings.append(f"nonfinite_dropped: {n_bad} non-finite points dropped")
    per_part = int(task.params.get("points_per_partition", 0))
    partitions = int(task.params["partitions"])
    if per_part > 0 and len(faces) == 0:
        warnings.append("no_faces: the PLY has no faces, its vertices are the cloud")
    if per_part > 0 and len(faces):
        faces = faces[ok[faces].all(axis=1)]  # triangles touching a non-finite vertex are dropped
        try:
            aligned, rgb = sample_triangles(np.where(ok[:, None], aligned, 0.0), faces, rgb, per_part * partitions,
                                            np.random.default_rng(derive_seed(f"scannet-{scene}", task.params_hash)))
        except ValueError:
            raise InputError("empty", "the mesh's faces have no area") from None
        sampled = "faces"
    else:
        aligned, rgb = aligned[ok], rgb[ok]
        sampled = "vertices"
    if len(aligned) < partitions:
        raise InputError("empty", f"{len(aligned)} valid points: too few for {partitions} partitions")

    rows = []
    max_points = int(task.params.get("max_points", 0))
    for p, (idx, bounds) in enumerate(partition_indices(aligned, task.params["partitions"])):
        sample_id = f"scannet-{scene}-p{p}"
        part = Cloud(aligned[idx], rgb[idx])
        sub = downsample_indices(len(part), max_points, derive_seed(sample_id, task.params_hash))
        n_src = len(part)
        if sub is not None:
            part = part.subset(sub)
        rows.append(finish_cloud(task, sample_id, part, {
            "group_id": f"scannet-scene{space}",
            "partition": p,
            "n_partitions": task.params["partitions"],
            "partition_bounds": bounds,
            "src_sha256": src_sha,
            "file_type": "ply",
            "n_source_points": n_src,
            "metadata": json.dumps({"sampled": sampled, "mesh_vertices": n_vertices, "mesh_faces": int(len(faces))},
                                   sort_keys=True),
            "n_dropped": n_bad if p == 0 else 0,  # counted once per scan
            "up_axis": "z",
            "axis_aligned": align is not None,
            "color_source": "vertex",
            "warnings": "; ".join(warnings),
        }))
    return ItemResult(NAME, task.relpath, task.fingerprint, task.params_hash, src_sha, rows=rows)

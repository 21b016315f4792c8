"""Writers of real-format test fixtures (ScanNet PLY + .txt, TO-Scene .npz, GLB, OBJ+MTL+PNG, STL).

Each uses the format's own library (plyfile, numpy, trimesh, PIL), independent of mov3d's readers.
"""

from __future__ import annotations

import io
import json
import struct
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image
from plyfile import PlyData, PlyElement


def write_scannet_scan(root: Path, scene: str, xyz: np.ndarray, rgb: np.ndarray, faces: np.ndarray | None = None,
                       alignment: np.ndarray | None | str = None) -> Path:
    """``root/scans/<scene>/<scene>_vh_clean_2.ply`` (binary LE, uchar RGBA, uchar-counted faces) + ``.txt``."""
    d = root / "scans" / scene
    d.mkdir(parents=True, exist_ok=True)
    v = np.empty(len(xyz), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("green", "u1"),
                                  ("blue", "u1"), ("alpha", "u1")])
    v["x"], v["y"], v["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    v["red"], v["green"], v["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    v["alpha"] = 255
    if faces is None:
        faces = np.arange(3 * (len(xyz) // 3)).reshape(-1, 3)
    f = np.empty(len(faces), dtype=[("vertex_indices", "i4", (3,))])
    f["vertex_indices"] = faces
    ply = d / f"{scene}_vh_clean_2.ply"
    PlyData([PlyElement.describe(v, "vertex"), PlyElement.describe(f, "face", len_types={"vertex_indices": "u1"})],
            byte_order="<").write(str(ply))
    txt = d / f"{scene}.txt"
    if isinstance(alignment, str):
        txt.write_text(alignment)
    elif alignment is not None:
        txt.write_text("axisAlignment = " + " ".join(repr(float(x)) for x in alignment.reshape(-1)) + "\nsceneType = Test\n")
    else:
        txt.write_text("sceneType = Test\n")
    return ply


def write_npz(path: Path, **arrays) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)
    return path


def two_colour_plane_glb(path: Path, left=(255, 0, 0), right=(0, 0, 255), y_up_tall: bool = False) -> Path:
    """A unit quad in glTF's x-y plane whose texture is ``left`` for u < 0.5 and ``right`` for u >= 0.5.

    The quad spans x in [-1, 1] with u = (x + 1) / 2, so points with x < 0 must get ``left``.
    """
    verts = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    if y_up_tall:
        verts[:, 1] *= 3.0
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    uv = (verts[:, :2] - verts[:, :2].min(0)) / np.ptp(verts[:, :2], axis=0)
    img = np.zeros((16, 16, 3), np.uint8)
    img[:, :8], img[:, 8:] = left, right
    # baseColorFactor 1: glTF multiplies the texture by it (trimesh's default material would write 0.4)
    mat = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(img),
                                              baseColorFactor=[255, 255, 255, 255])
    mesh = trimesh.Trimesh(verts, faces, visual=trimesh.visual.TextureVisuals(uv=uv, material=mat), process=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(mesh.export(file_type="glb"))
    return path


def obj_with_texture(folder: Path, stem: str, left=(0, 255, 0), right=(255, 255, 0), with_mtl: bool = True) -> Path:
    """OBJ + MTL + PNG of the same two-colour quad (x < 0 -> ``left``)."""
    folder.mkdir(parents=True, exist_ok=True)
    img = np.zeros((16, 16, 3), np.uint8)
    img[:, :8], img[:, 8:] = left, right
    Image.fromarray(img).save(folder / f"{stem}.png")
    lines = [f"mtllib {stem}.mtl", "v -1 -1 0", "v 1 -1 0", "v 1 1 0", "v -1 1 0",
             "vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1", f"usemtl {stem}_m", "f 1/1 2/2 3/3", "f 1/1 3/3 4/4"]
    (folder / f"{stem}.obj").write_text("\n".join(lines) + "\n")
    if with_mtl:
        (folder / f"{stem}.mtl").write_text(f"newmtl {stem}_m\nKd 1 1 1\nmap_Kd {stem}.png\n")
    return folder / f"{stem}.obj"


def binary_stl(path: Path, extents=(1.0, 2.0, 4.0)) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(trimesh.creation.box(extents=extents).export(file_type="stl"))
    return path


def glb_with_short_buffer(path: Path) -> Path:
    """A structurally valid GLB header + JSON whose BIN chunk is shorter than the buffer it declares."""
    doc = {"asset": {"version": "2.0"}, "buffers": [{"byteLength": 4096}], "meshes": []}
    js = json.dumps(doc).encode()
    js += b" " * ((4 - len(js) % 4) % 4)
    binary = b"\0" * 16
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(binary), 0x004E4942) + binary
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)
    return path


def draco_gltf(path: Path) -> Path:
    doc = {"asset": {"version": "2.0"}, "extensionsUsed": ["KHR_draco_mesh_compression"],
           "extensionsRequired": ["KHR_draco_mesh_compression"], "meshes": []}
    path.write_text(json.dumps(doc))
    return path


def point_cloud_ply(path: Path, n: int, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    v = np.empty(n, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    xyz = rng.normal(size=(n, 3)).astype(np.float32)
    v["x"], v["y"], v["z"] = xyz.T
    v["red"], v["green"], v["blue"] = 10, 200, 30
    path.parent.mkdir(parents=True, exist_ok=True)
    PlyData([PlyElement.describe(v, "vertex")], byte_order="<").write(str(path))
    return path


def pickled_object_npz(path: Path) -> Path:
    buf = io.BytesIO()
    np.savez(buf, xyz=np.array([object(), 1], dtype=object), color=np.zeros((2, 3), np.uint8))
    path.write_bytes(buf.getvalue())
    return path

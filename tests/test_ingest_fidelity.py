"""Issue 14: surfaces sampled (not only vertices), true colours (sRGB), up axes as Objaverse-XL's importers."""

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import trimesh
from formats import write_scannet_scan
from PIL import Image

from mov3d.ingest import ingest
from mov3d.ingest.surface import sample_triangles
from mov3d.store import read_cloud


def _rows(work):
    return {r["source_id"]: r for r in pq.read_table(work.clouds_manifest).to_pylist()}


def _row_list(work):
    return sorted(pq.read_table(work.clouds_manifest).to_pylist(), key=lambda r: r["sample_id"])


def _cloud(work, row):
    return read_cloud(work.clouds / row["cloud_path"])


# ---------------------------------------------------------------------------------------------- surfaces


def _gradient_floor(L=4.0, W=2.0):
    """Two coplanar rectangles (areas 1 x W and 3 x W) whose red channel ramps 0 -> 255 along x."""
    x = np.array([0.0, 1.0, L])
    verts = np.array([[xi, y, 0.0] for xi in x for y in (0.0, W)])  # 6 vertices
    faces = np.array([[0, 2, 3], [0, 3, 1], [2, 4, 5], [2, 5, 3]])
    rgb = np.zeros((6, 3), np.uint8)
    rgb[:, 0] = np.round(255 * verts[:, 0] / L)
    rgb[:, 1] = 40
    return verts, faces, rgb


def test_triangle_sampling_is_area_weighted_with_barycentric_colours():
    verts, faces, rgb = _gradient_floor()
    xyz, col = sample_triangles(verts, faces, rgb, 40_000, np.random.default_rng(0))
    assert xyz.shape == (40_000, 3) and col.dtype == np.uint8
    left = (xyz[:, 0] < 1.0).mean()
    assert abs(left - 0.25) < 0.01  # area 1 x 2 of 4 x 2
    # colours are interpolated: red follows x linearly (within rounding of the barycentric blend)
    np.testing.assert_allclose(col[:, 0], 255 * xyz[:, 0] / 4.0, atol=1.0)
    assert (col[:, 1] == 40).all() and (col[:, 2] == 0).all()
    xyz2, col2 = sample_triangles(verts, faces, rgb, 40_000, np.random.default_rng(0))
    assert np.array_equal(xyz, xyz2) and np.array_equal(col, col2)


def test_scannet_faces_sampled_to_the_recipe_density_deterministically(tmp_path, work, recipe):
    verts, faces, rgb = _gradient_floor()
    write_scannet_scan(tmp_path / "s", "scene0005_00", verts, rgb, faces=faces, alignment=np.eye(4))
    recipe["sources"]["scannet"]["points_per_partition"] = 3000
    s = ingest("scannet", work, recipe, root=tmp_path / "s")
    assert s.n_failures == 0
    rows = _row_list(work)
    assert [r["n_points"] for r in rows] == [3000] * 4  # 6 vertices in, 4 x 3000 surface samples out
    assert all(json.loads(r["metadata"])["sampled"] == "faces" for r in rows)
    c = np.concatenate([_cloud(work, r).xyz for r in rows])
    assert c[:, 0].min() >= 0 and c[:, 0].max() <= 4 and np.allclose(c[:, 2], 0, atol=1e-6)
    first = [r["cloud_sha256"] for r in rows]
    work2 = type(work)(tmp_path / "w2")
    ingest("scannet", work2, recipe, root=tmp_path / "s")
    assert [r["cloud_sha256"] for r in _row_list(work2)] == first


def test_scannet_scan_at_real_density_renders_with_at_most_2_percent_holes(tmp_path, work, recipe):
    """A demo room meshed at ScanNet's vertex density (~120K vertices): every partition view <= 2 % holes;
    its vertices alone (the old ingest) leave several times that."""
    from mov3d.ingest.procedural import _room, _scan_bytes
    from mov3d.render import render_views
    from mov3d.render.holes import hole_fractions

    rng = np.random.default_rng([0, 3])
    room = _room(rng)
    assert 80_000 <= len(room.vertices) <= 150_000
    ply, txt = _scan_bytes(room, rng)
    d = tmp_path / "scannet" / "scans" / "scene0001_00"
    d.mkdir(parents=True)
    (d / "scene0001_00_vh_clean_2.ply").write_bytes(ply)
    (d / "scene0001_00.txt").write_bytes(txt)

    def worst(points_per_partition, w):
        recipe["sources"]["scannet"]["points_per_partition"] = points_per_partition
        ingest("scannet", w, recipe, root=tmp_path / "scannet")
        fr = []
        for row in _row_list(w):
            c = _cloud(w, row)
            fr.append(hole_fractions(render_views(c.xyz, c.rgb, radius=1).depth))
        return np.array(fr)  # [partitions, views]

    after = worst(recipe["sources"]["scannet"]["points_per_partition"], work)
    assert after.shape == (4, 5) and after.max() <= 0.02, after
    before = worst(0, type(work)(tmp_path / "vertices"))
    assert before.max() > 0.05  # the metric sees the pepper of the vertex-only cloud


# ---------------------------------------------------------------------------------------------- colours


def _glb(path, mesh):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(mesh.export(file_type="glb"))
    return path


def _pbr_box(factor, uv=False, image=None):
    box = trimesh.creation.box(extents=(1, 1, 1))
    mat = trimesh.visual.material.PBRMaterial(baseColorFactor=factor, baseColorTexture=image)
    uvs = np.random.default_rng(0).uniform(0.1, 0.9, (len(box.vertices), 2)) if uv else None
    box.visual = trimesh.visual.TextureVisuals(uv=uvs, material=mat)
    return box


def test_gltf_linear_factor_and_color0_become_srgb_textures_stay(tmp_path, work, recipe):
    root = tmp_path / "o"
    _glb(root / "factor.glb", _pbr_box([0.8, 0.8, 0.8, 1.0]))
    _glb(root / "factor_uv_no_image.glb", _pbr_box([0.8, 0.2, 0.0, 1.0], uv=True))
    vc = trimesh.creation.box(extents=(1, 2, 3))
    vc.visual = trimesh.visual.ColorVisuals(vc, vertex_colors=np.tile([204, 51, 0, 255], (len(vc.vertices), 1)).astype(np.uint8))
    _glb(root / "color0.glb", vc)
    tex = Image.fromarray(np.full((4, 4, 3), 204, np.uint8))
    _glb(root / "texture.glb", _pbr_box([1.0, 1.0, 1.0, 1.0], uv=True, image=tex))
    _glb(root / "texture_half.glb", _pbr_box([0.5, 0.5, 0.5, 1.0], uv=True, image=tex))
    recipe["sources"]["objaverse"]["points"] = 500
    ingest("objaverse", work, recipe, root=root)
    rows = _rows(work)
    f = _cloud(work, rows["factor.glb"]).rgb
    assert rows["factor.glb"]["color_source"] == "material"
    assert np.abs(f.astype(int) - 231).max() <= 1  # linear 0.8 is sRGB 231, not 204
    g = _cloud(work, rows["factor_uv_no_image.glb"])
    assert rows["factor_uv_no_image.glb"]["color_source"] == "material"
    assert (np.abs(g.rgb.astype(int) - [231, 124, 0]).max(axis=1) <= 1).all()
    assert rows["color0.glb"]["color_source"] == "vertex"
    assert (np.abs(_cloud(work, rows["color0.glb"]).rgb.astype(int) - [231, 124, 0]) <= 1).all()
    assert rows["texture.glb"]["color_source"] == "texture"
    assert (_cloud(work, rows["texture.glb"]).rgb == 204).all()  # an sRGB texture is sampled as it is
    # factor 0.5 x texel: srgb(linear(204 / 255) * 0.5) = srgb(0.3019) = 150
    assert (np.abs(_cloud(work, rows["texture_half.glb"]).rgb.astype(int) - 150) <= 1).all()


def test_uvs_without_image_use_material_or_grey_never_the_placeholder(tmp_path, work, recipe):
    root = tmp_path / "o"
    root.mkdir()
    quad = ["v -1 -1 0", "v 1 -1 0", "v 1 1 0", "v -1 1 0", "vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1"]
    faces = ["f 1/1 2/2 3/3", "f 1/1 3/3 4/4"]
    (root / "kd.obj").write_text("\n".join(["mtllib kd.mtl", *quad, "usemtl red", *faces]) + "\n")
    (root / "kd.mtl").write_text("newmtl red\nKd 0.8 0.2 0.2\n")  # Kd, no map_Kd
    (root / "nomtl.obj").write_text("\n".join(["mtllib gone.mtl", *quad, *faces]) + "\n")
    recipe["sources"]["objaverse"]["points"] = 300
    ingest("objaverse", work, recipe, root=root)
    rows = _rows(work)
    assert rows["kd.obj"]["color_source"] == "material"
    assert (_cloud(work, rows["kd.obj"]).rgb == [204, 51, 51]).all()
    nomtl = rows["nomtl.obj"]
    assert nomtl["color_source"] == "none" and "missing_mtl" in nomtl["warnings"]
    assert (_cloud(work, nomtl).rgb == 128).all()  # grey as an STL would be, not trimesh's (40, 40, 40)


# ---------------------------------------------------------------------------------------------- up axes


def _tall(ftype, axis):
    """A box 4 long along ``axis`` (the file's up axis) and 1 x 2 across."""
    ext = {"x": (4, 1, 2), "y": (1, 4, 2), "z": (1, 2, 4)}[axis]
    return trimesh.creation.box(extents=ext)


@pytest.mark.parametrize("forced", [None, "x"])
def test_up_axis_per_format_annotation_override_and_forced(tmp_path, work, recipe, forced):
    root = tmp_path / "o"
    root.mkdir()
    # each file tall along its format's Blender-importer up axis: all must stand tall along +z
    for ftype, axis in (("glb", "y"), ("obj", "y"), ("ply", "z"), ("stl", "z")):
        data = _tall(ftype, axis).export(file_type=ftype)
        (root / f"tall.{ftype}").write_bytes(data.encode() if isinstance(data, str) else data)
    (root / "ann_y.ply").write_bytes(_tall("ply", "y").export(file_type="ply"))  # y-up PLY, said so by its row
    pq.write_table(pa.table({"fileIdentifier": ["https://example.org/ann_y.ply"], "path": ["ann_y.ply"],
                             "up_axis": ["y"]}), tmp_path / "ann.parquet")
    recipe["sources"]["objaverse"]["points"] = 2000
    recipe["sources"]["objaverse"]["annotations"] = str(tmp_path / "ann.parquet")
    if forced:
        recipe["sources"]["objaverse"]["up_axis_override"] = forced
    ingest("objaverse", work, recipe, root=root)
    rows = _rows(work)
    expected_up = {"tall.glb": "y", "tall.obj": "y", "tall.ply": "z", "tall.stl": "z", "ann_y.ply": "y"}
    for name, up in expected_up.items():
        ext = np.ptp(_cloud(work, rows[name]).xyz, axis=0)
        if forced:
            assert rows[name]["up_axis"] == forced
        else:
            assert rows[name]["up_axis"] == up, name
            assert ext[2] == pytest.approx(4, abs=0.02) and ext.max() == ext[2], (name, ext)

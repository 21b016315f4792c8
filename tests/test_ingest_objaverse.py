import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import trimesh
from formats import (
    binary_stl,
    draco_gltf,
    glb_with_short_buffer,
    obj_with_texture,
    point_cloud_ply,
    two_colour_plane_glb,
)

from mov3d.ingest import ingest
from mov3d.store.hashing import sha256_file
from mov3d.store import read_cloud


def _rows(work):
    return {r["source_id"]: r for r in pq.read_table(work.clouds_manifest).to_pylist()}


def _fails(work):
    return {f["path"]: f for f in pq.read_table(work.failures_manifest).to_pylist()}


def _cloud(work, row):
    return read_cloud(work.clouds / row["cloud_path"])


def _assert_two_colours(cloud, left, right):
    lx = cloud.xyz[:, 0] < -0.05
    rx = cloud.xyz[:, 0] > 0.05
    assert lx.sum() > 100 and rx.sum() > 100
    assert (cloud.rgb[lx] == left).all(axis=1).all()
    assert (cloud.rgb[rx] == right).all(axis=1).all()


def test_textures_up_axis_formats_and_failures(tmp_path, work, recipe):
    root = tmp_path / "objaverse"
    two_colour_plane_glb(root / "plane.glb", left=(255, 0, 0), right=(0, 0, 255))
    two_colour_plane_glb(root / "tall.glb", y_up_tall=True)
    obj_with_texture(root / "obj", "quad", left=(0, 255, 0), right=(255, 255, 0))
    obj_with_texture(root / "nomtl", "quad2", with_mtl=False)
    binary_stl(root / "box.stl", extents=(1.0, 2.0, 4.0))
    (root / "zero.glb").write_bytes(b"")
    (root / "text.glb").write_text("this is not a binary glTF file\n")
    glb_with_short_buffer(root / "short.glb")
    draco_gltf(root / "draco.gltf")
    (root / "model.fbx").write_bytes(b"Kaydara FBX Binary  \x00")
    degenerate = trimesh.Trimesh(np.zeros((3, 3)), [[0, 1, 2]], process=False)
    (root / "degenerate.ply").write_bytes(degenerate.export(file_type="ply"))
    recipe["sources"]["objaverse"]["points"] = 4000
    s = ingest("objaverse", work, recipe, root=root)

    fails = _fails(work)
    assert {k: v["error_type"] for k, v in fails.items()} == {
        "zero.glb": "parse_error", "text.glb": "parse_error", "short.glb": "parse_error",
        "draco.gltf": "unsupported", "model.fbx": "unsupported", "degenerate.ply": "empty"}
    assert "fbx" in fails["model.fbx"]["message"] and "draco" in fails["draco.gltf"]["message"].lower()
    assert s.n_failures == 6
    rows = _rows(work)
    assert set(rows) == {"plane.glb", "tall.glb", "obj/quad.obj", "nomtl/quad2.obj", "box.stl"}
    assert all(r["n_points"] == 4000 for r in rows.values())

    plane = rows["plane.glb"]
    assert plane["color_source"] == "texture" and plane["up_axis"] == "y"
    c = _cloud(work, plane)
    _assert_two_colours(c, (255, 0, 0), (0, 0, 255))
    np.testing.assert_allclose(c.xyz[:, 1], 0.0, atol=1e-6)  # the glTF x-y plane becomes the x-z plane
    tall = _cloud(work, rows["tall.glb"])
    ext = np.ptp(tall.xyz, axis=0)
    assert ext[2] > 5.9 and ext[0] < 2.1  # glTF +y (tall) -> +z
    _assert_two_colours(_cloud(work, rows["obj/quad.obj"]), (0, 255, 0), (255, 255, 0))
    nomtl = rows["nomtl/quad2.obj"]
    assert "quad2.mtl" in nomtl["warnings"] and "without texture" in nomtl["warnings"]
    box = rows["box.stl"]
    assert box["up_axis"] == "z"
    np.testing.assert_allclose(np.ptp(_cloud(work, box).xyz, axis=0), [1, 2, 4], atol=1e-3)


def test_duplicates_odd_paths_annotations_and_licence_filter(tmp_path, work, recipe):
    root = tmp_path / "src"
    a = two_colour_plane_glb(root / "a" / "uid0001.glb")
    shutil.copy(a, root / "b copy with spaces.glb")
    shutil.copy(a, root / "ünïcödé.glb")
    binary_stl(root / "uid0002.stl")
    binary_stl(root / "uid0003.stl", extents=(3, 3, 3))
    ann = pa.table({
        "fileIdentifier": ["https://sketchfab.com/3d-models/thing-uid0001", "https://example.org/x/uid0002.stl",
                           "https://example.org/y/uid0003.stl"],
        "source": ["sketchfab", "thingiverse", "thingiverse"],
        "license": ["by", "by-nc", "cc0"],
        "sha256": [sha256_file(a), "0" * 64, sha256_file(root / "uid0003.stl")],
        "metadata": [json.dumps({"k": 1}), None, None],
    })
    pq.write_table(ann, tmp_path / "ann.parquet")
    recipe["sources"]["objaverse"]["points"] = 1000
    recipe["sources"]["objaverse"]["annotations"] = str(tmp_path / "ann.parquet")
    s = ingest("objaverse", work, recipe, root=root)
    rows = list(pq.read_table(work.clouds_manifest).to_pylist())
    # one content, three names: ingested once, under the smallest path
    same = [r for r in rows if r["src_sha256"] == sha256_file(a)]
    assert len(same) == 1 and same[0]["source_id"] == "a/uid0001.glb"
    assert s.duplicates == 2
    assert same[0]["license"] == "by" and same[0]["annotation_source"] == "sketchfab"
    assert json.loads(same[0]["metadata"]) == {"k": 1}
    assert all(r["sample_id"].isascii() and "." not in r["sample_id"] for r in rows)
    fails = _fails(work)
    assert fails["uid0002.stl"]["error_type"] == "sha256_mismatch" and len(fails) == 1
    assert {r["source_id"] for r in rows} == {"a/uid0001.glb", "uid0003.stl"}

    # licence filter: only cc0 passes; the others are filtered out, not failures
    work2 = type(work)(tmp_path / "work2")
    recipe["sources"]["objaverse"]["licenses"] = ["cc0"]
    s2 = ingest("objaverse", work2, recipe, root=root)
    assert [r["source_id"] for r in pq.read_table(work2.clouds_manifest).to_pylist()] == ["uid0003.stl"]
    assert s2.filtered == 3 and s2.n_failures == 1


def test_big_point_cloud_is_downsampled(tmp_path, work, recipe):
    point_cloud_ply(tmp_path / "pc" / "scan.ply", 300_000)
    recipe["sources"]["objaverse"]["points"] = 5000
    ingest("objaverse", work, recipe, root=tmp_path / "pc")
    (row,) = _rows(work).values()
    c = _cloud(work, row)
    assert len(c) == 5000 and (c.rgb == (10, 200, 30)).all()

import numpy as np
import pyarrow.parquet as pq
import pytest
from formats import pickled_object_npz, write_npz

from mov3d.errors import Mov3dError
from mov3d.ingest import ingest
from mov3d.store import WorkDir, read_cloud


def _scene(n, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, size=(n, 3)).astype(np.float32), rng.integers(0, 256, size=(n, 3)).astype(np.uint8)


def test_variants_labels_nan_and_bad_files(tmp_path, work, recipe):
    root = tmp_path / "TO-Scene"
    xyz, rgb = _scene(500, 0)
    sem = np.arange(500) % 7
    write_npz(root / "TO_Vanilla" / "train" / "scene_a.npz", xyz=xyz, color=rgb, semantic_label=sem,
              instance_label=np.arange(500) % 3, bbox=np.zeros((3, 7)))
    nan_xyz = xyz.copy()
    nan_xyz[[3, 9, 27], 1] = np.nan
    nan_xyz[5, 2] = np.inf
    write_npz(root / "TO_Crowd" / "train" / "scene_a.npz", xyz=nan_xyz, color=rgb.astype(np.float64) / 255.0)
    write_npz(root / "TO_Crowd" / "test" / "scene_b.npz", xyz=xyz, color=rgb)  # label-less test file
    write_npz(root / "TO_Crowd" / "bad" / "nokey.npz", points_xyz=xyz, color=rgb)
    write_npz(root / "TO_Crowd" / "bad" / "badshape.npz", xyz=xyz[:, :2], color=rgb)
    pickled_object_npz(root / "TO_Crowd" / "bad" / "pickled.npz")
    (root / "TO_Crowd" / "bad" / "empty.npz").write_bytes(b"")
    s = ingest("toscene", work, recipe, root=root)
    fails = {f["path"].rsplit("/", 1)[1]: f["error_type"] for f in pq.read_table(work.failures_manifest).to_pylist()}
    assert fails == {"nokey.npz": "missing_key", "badshape.npz": "bad_shape", "pickled.npz": "pickle_refused",
                     "empty.npz": "parse_error"}
    assert s.n_failures == 4
    rows = {r["source_id"]: r for r in pq.read_table(work.clouds_manifest).to_pylist()}
    assert len(rows) == 3
    van = rows["TO_Vanilla/train/scene_a.npz"]
    assert van["variant"] == "vanilla" and van["n_points"] == 500
    c = read_cloud(work.clouds / van["cloud_path"])
    np.testing.assert_array_equal(c.labels["semantic"], sem)
    np.testing.assert_array_equal(c.rgb, rgb)
    crowd = rows["TO_Crowd/train/scene_a.npz"]
    assert crowd["variant"] == "crowd" and crowd["n_points"] == 496 and crowd["n_dropped"] == 4
    c2 = read_cloud(work.clouds / crowd["cloud_path"])
    keep = np.isfinite(nan_xyz).all(1)
    np.testing.assert_array_equal(c2.xyz, nan_xyz[keep])
    np.testing.assert_array_equal(c2.rgb, rgb[keep])  # float 0..1 colours restored to uint8
    assert "no_labels" in rows["TO_Crowd/test/scene_b.npz"]["warnings"]
    # same stem in two folders -> two distinct ids
    assert len({r["sample_id"] for r in rows.values()}) == 3


def test_variant_option_and_unknown_variant(tmp_path, work, recipe):
    xyz, rgb = _scene(50, 1)
    write_npz(tmp_path / "scenes" / "s1.npz", xyz=xyz, color=rgb)
    with pytest.raises(Mov3dError, match=r"1 of 1 TO-Scene files .*s1\.npz.*--variant vanilla"):
        ingest("toscene", work, recipe, root=tmp_path / "scenes")  # one error, before any work
    assert not work.clouds_manifest.exists() and not work.ingest_db.exists()
    # a root named after its variant is enough
    write_npz(tmp_path / "TO_Vanilla" / "s1.npz", xyz=xyz, color=rgb)
    s = ingest("toscene", WorkDir(tmp_path / "w2"), recipe, root=tmp_path / "TO_Vanilla")
    assert s.clouds == 1 and s.n_failures == 0
    recipe["sources"]["toscene"]["variant"] = "crowd"
    s = ingest("toscene", work, recipe, root=tmp_path / "scenes")
    assert s.clouds == 1 and s.n_failures == 0
    assert pq.read_table(work.failures_manifest).num_rows == 0
    assert pq.read_table(work.clouds_manifest).column("variant").to_pylist() == ["crowd"]

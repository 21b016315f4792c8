import numpy as np
import pyarrow.parquet as pq
import pytest
from scipy.spatial import cKDTree
from formats import write_scannet_scan

from mov3d.ingest import ingest
from mov3d.ingest.scannet import grid_shape, partition_indices
from mov3d.store import read_cloud


def _room(n, seed):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform([0, 0, 0], [6, 4, 2.5], size=(n, 3))
    rgb = rng.integers(0, 256, size=(n, 3)).astype(np.uint8)
    return xyz, rgb


def _rows(work):
    return pq.read_table(work.clouds_manifest).to_pylist()


def _failures(work):
    return pq.read_table(work.failures_manifest).to_pylist()


def _rot(yaw, t):
    m = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    m[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    m[:3, 3] = t
    return m


def test_partitions_equal_counts_no_point_lost_and_alignment_applied(tmp_path, work, recipe):
    xyz, rgb = _room(10_003, 0)
    align = _rot(0.7, [1.0, -2.0, 0.5])
    write_scannet_scan(tmp_path / "scannet", "scene0001_00", xyz, rgb, alignment=align)
    recipe["sources"]["scannet"]["points_per_partition"] = 0  # the vertices are the cloud
    s = ingest("scannet", work, recipe, root=tmp_path / "scannet")
    assert s.n_failures == 0 and s.clouds == 4
    rows = sorted(_rows(work), key=lambda r: r["partition"])
    assert [r["partition"] for r in rows] == [0, 1, 2, 3]
    counts = [r["n_points"] for r in rows]
    assert sum(counts) == 10_003 and max(counts) - min(counts) <= 1
    expected = (xyz.astype(np.float32).astype(np.float64) @ align[:3, :3].T + align[:3, 3])
    clouds = [read_cloud(work.clouds / r["cloud_path"]) for r in rows]
    got = np.concatenate([c.xyz for c in clouds]).astype(np.float64)
    # every aligned point appears exactly once across the four partitions
    dist, idx = cKDTree(expected).query(got)
    assert dist.max() < 1e-4 and len(np.unique(idx)) == len(expected)
    assert all(r["axis_aligned"] for r in rows)
    assert {r["group_id"] for r in rows} == {"scannet-scene0001"}
    # the documented rule: x-slab 0 holds partitions 0 and 1, all left of slab 1
    assert clouds[0].xyz[:, 0].max() <= clouds[2].xyz[:, 0].min() + 1e-6
    assert clouds[1].xyz[:, 0].max() <= clouds[3].xyz[:, 0].min() + 1e-6
    assert clouds[0].xyz[:, 1].max() <= clouds[1].xyz[:, 1].min() + 1e-6
    assert clouds[2].xyz[:, 1].max() <= clouds[3].xyz[:, 1].min() + 1e-6


def test_diagonal_room_gets_four_nonempty_quadrants():
    # a room along the diagonal: global medians would leave two quadrants empty
    t = np.linspace(0, 1, 1000)
    xyz = np.stack([t, t, np.zeros_like(t)], 1)
    parts = partition_indices(xyz, 4)
    assert [len(p[0]) for p in parts] == [250, 250, 250, 250]


@pytest.mark.parametrize("p,shape", [(1, (1, 1)), (2, (2, 1)), (4, (2, 2)), (6, (3, 2)), (9, (3, 3)), (7, (7, 1))])
def test_grid_shape(p, shape):
    assert grid_shape(p) == shape


def test_partitions_option_and_missing_alignment(tmp_path, work, recipe):
    xyz, rgb = _room(999, 1)
    write_scannet_scan(tmp_path / "s", "scene0002_00", xyz, rgb, alignment=None)
    recipe["sources"]["scannet"]["partitions"] = 2
    recipe["sources"]["scannet"]["points_per_partition"] = 0
    s = ingest("scannet", work, recipe, root=tmp_path / "s")
    rows = _rows(work)
    assert s.clouds == 2 and sorted(r["n_points"] for r in rows) == [499, 500]
    assert not any(r["axis_aligned"] for r in rows)
    assert all("identity" in r["warnings"] for r in rows)
    got = np.concatenate([read_cloud(work.clouds / r["cloud_path"]).xyz for r in rows])
    np.testing.assert_allclose(np.sort(got[:, 0]), np.sort(xyz[:, 0].astype(np.float32)))


def test_rescans_share_group_and_bad_inputs_each_one_failure(tmp_path, work, recipe):
    root = tmp_path / "scans_root"
    for r in range(2):
        xyz, rgb = _room(400, 10 + r)
        write_scannet_scan(root, f"scene0100_{r:02d}", xyz, rgb, alignment=np.eye(4))
    xyz, rgb = _room(400, 3)
    write_scannet_scan(root, "scene0200_00", xyz, rgb, alignment="axisAlignment = 1 0 0 banana\n")
    ply = write_scannet_scan(root, "scene0201_00", xyz, rgb, alignment=np.eye(4))
    ply.write_bytes(ply.read_bytes()[:-2000])  # truncated: header promises more than the file holds
    nan_xyz = xyz.copy()
    nan_xyz[:7, 0] = np.nan
    write_scannet_scan(root, "scene0202_00", nan_xyz, rgb, alignment=np.eye(4))
    zero = write_scannet_scan(root, "scene0203_00", xyz, rgb, alignment=np.eye(4))
    zero.write_bytes(b"")
    recipe["sources"]["scannet"]["points_per_partition"] = 0
    s = ingest("scannet", work, recipe, root=root)
    fails = _failures(work)
    by_path = {f["path"].split("/")[1]: f for f in fails}
    assert set(by_path) == {"scene0200_00", "scene0201_00", "scene0203_00"}
    assert by_path["scene0200_00"]["error_type"] == "bad_alignment"
    assert by_path["scene0201_00"]["error_type"] == "parse_error"
    assert by_path["scene0203_00"]["error_type"] == "parse_error"
    assert len(fails) == 3 and s.n_failures == 3
    rows = _rows(work)
    groups = {r["sample_id"]: r["group_id"] for r in rows}
    assert groups["scannet-scene0100_00-p0"] == groups["scannet-scene0100_01-p3"] == "scannet-scene0100"
    nan_rows = [r for r in rows if "scene0202_00" in r["sample_id"]]
    assert sum(r["n_points"] for r in nan_rows) == 393
    assert sum(r["n_dropped"] for r in nan_rows) == 7 and "7 non-finite" in nan_rows[0]["warnings"]
    assert len(rows) == 3 * 4


def test_a_single_scene_folder_is_a_root_and_an_empty_root_an_error(tmp_path, work, recipe):
    from mov3d.errors import Mov3dError

    xyz, rgb = _room(400, 3)
    write_scannet_scan(tmp_path / "s", "scene0004_00", xyz, rgb)
    s = ingest("scannet", work, recipe, root=tmp_path / "s" / "scans" / "scene0004_00")
    assert s.discovered == 1 and s.clouds == 4 and s.n_failures == 0
    assert sorted(r["sample_id"] for r in _rows(work)) == [f"scannet-scene0004_00-p{i}" for i in range(4)]
    (tmp_path / "empty").mkdir()
    with pytest.raises(Mov3dError, match="no ScanNet scene folders .*one scene folder"):
        ingest("scannet", work, recipe, root=tmp_path / "empty")

"""`mov3d render`: shards any WebDataset user can read, byte-identical, resumable, split by group."""

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from mov3d.config import load_recipe
from mov3d.executor import LocalExecutor
from mov3d.ingest.procedural import ingest_procedural
from mov3d.render import render_views
from mov3d.render.stage import RenderSpec, assign_splits, run_render
from mov3d.store import WorkDir, read_cloud

HERE = Path(__file__).parent
VIEWS = ("top", "front", "back", "left", "right")


@pytest.fixture(scope="module")
def demo_work(tmp_path_factory):
    work = WorkDir(tmp_path_factory.mktemp("render") / "work")
    ingest_procedural(work, load_recipe("demo"), n=6)
    s = run_render(work, RenderSpec(), n_val=4, shard_size=8)
    assert s.n_failures == 0
    return work


def _digest(work):
    paths = list(work.shards.glob("*")) + [work.manifests / "shards.parquet", work.manifests / "splits.parquet"]
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(paths)}


@pytest.mark.slow
def test_plain_webdataset_reader_gets_views_and_bit_equal_depth(demo_work):
    out = demo_work.root / "plain.npz"
    r = subprocess.run([sys.executable, str(HERE / "readers" / "read_shards_plain.py"),
                        str(demo_work.shards / "*.tar"), str(demo_work.clouds), str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    rows = pq.read_table(demo_work.clouds_manifest).to_pylist()
    assert report["samples"] == len(rows)
    assert report["worst_of_bound"] <= 1.0 + 0.01  # each view within (r + 1/2) * sqrt(2) pixels, r its radius
    assert report["worst_pixels"] <= (RenderSpec().max_radius + 0.5) * np.sqrt(2) + 0.01
    depth = np.load(out)
    for row in rows[::5]:
        cloud = read_cloud(demo_work.clouds / row["cloud_path"])
        ref = render_views(cloud.xyz, cloud.rgb, max_radius=RenderSpec().max_radius)
        for i, v in enumerate(ref.views):
            assert np.array_equal(depth[f"{row['sample_id']}.{v}"], ref.depth[i])


def test_wids_index_random_access(demo_work):
    import wids

    ds = wids.ShardListDataset(str(demo_work.shards / "train.wids.json"))
    splits = pq.read_table(demo_work.manifests / "splits.parquet").to_pylist()
    assert len(ds) == sum(1 for s in splits if s["split"] == "train")
    sample = ds[len(ds) - 1]
    assert {".json", ".top.png", ".top.depth.png", ".right.png"} <= set(sample)
    meta = sample[".json"]
    meta = meta if isinstance(meta, dict) else json.loads(meta.read())
    assert meta["split"] == "train"


def test_member_layout_and_manifests(demo_work):
    shards = pq.read_table(demo_work.manifests / "shards.parquet").to_pylist()
    for s in shards:
        path = demo_work.shards / s["shard"]
        assert hashlib.sha256(path.read_bytes()).hexdigest() == s["sha256"] and path.stat().st_size == s["bytes"]
        with tarfile.open(path) as tf:
            members = tf.getmembers()
        assert all(m.mtime == 0 and m.uname == "mov3d" and m.uid == 0 and m.mode == 0o644 for m in members)
        assert all(len(m.name) <= 100 and m.name.isascii() for m in members)
        names = [m.name for m in members]
        first = names[0].split(".")[0]
        assert names[:11] == [f"{first}.json"] + [f"{first}.{v}{ext}" for v in VIEWS for ext in (".png", ".depth.png")]
        assert len(names) == 11 * s["samples"]
    splits = pq.read_table(demo_work.manifests / "splits.parquet").to_pylist()
    group = {c["sample_id"]: c["group_id"] for c in pq.read_table(demo_work.clouds_manifest).to_pylist()}
    by_group = {}
    for s in splits:
        by_group.setdefault(group[s["sample_id"]], set()).add(s["split"])
    assert all(len(v) == 1 for v in by_group.values())  # no group on both sides
    target = min(4, len(splits) // 10)
    assert target <= sum(s["split"] == "val" for s in splits) < target + 8


def test_split_rule_keeps_groups_whole():
    ids = [f"s{i}" for i in range(100)]
    groups = [f"g{i // 4}" for i in range(100)]
    split = assign_splits(ids, groups, 10)
    val = [i for i in ids if split[i] == "val"]
    assert 10 <= len(val) < 14 and len(val) % 4 == 0
    assert assign_splits(ids, groups, 10) == split
    assert sum(v == "val" for v in assign_splits(ids, groups, 1000).values()) == 12  # a tenth, whole groups


def test_workers_and_manifest_order_do_not_change_bytes(demo_work, tmp_path):
    ref = _digest(demo_work)
    other = WorkDir(tmp_path / "w")
    shutil.copytree(demo_work.clouds, other.clouds)
    other.manifests.mkdir(parents=True)
    t = pq.read_table(demo_work.clouds_manifest)
    pq.write_table(t.take(pa.array(list(range(t.num_rows))[::-1])), other.clouds_manifest)
    run_render(other, RenderSpec(), n_val=4, shard_size=8, executor=LocalExecutor(2))
    assert _digest(other) == ref
    before = {p: p.stat().st_mtime_ns for p in other.shards.glob("*.tar")}
    s = run_render(other, RenderSpec(), n_val=4, shard_size=8, executor=LocalExecutor(2))
    assert s.shards_written == 0 and {p: p.stat().st_mtime_ns for p in other.shards.glob("*.tar")} == before


@pytest.mark.slow
def test_kill_minus_nine_mid_render_then_rerun_is_byte_identical(tmp_path):
    work = WorkDir(tmp_path / "w")
    ingest_procedural(work, load_recipe("demo"), n=10)
    ref = WorkDir(tmp_path / "ref")
    shutil.copytree(work.root, ref.root)
    run_render(ref, RenderSpec(), n_val=4, shard_size=2)
    records = work.state / "render"
    env = dict(os.environ, PYTHONPATH=str(HERE.parent))
    cmd = [sys.executable, "-m", "mov3d", "render", "--work", str(work.root), "--val", "4", "--shard-size", "2"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and (len(list(records.glob("*.json"))) if records.exists() else 0) < 3:
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(list(records.glob("*.json")))
    assert 3 <= done < len(list(ref.shards.glob("*.tar")))
    s = run_render(work, RenderSpec(), n_val=4, shard_size=2)
    assert s.shards_skipped >= 3
    assert not list(work.shards.glob(".tmp-*"))
    assert _digest(work) == _digest(ref)


def test_bad_clouds_become_render_failures(tmp_path):
    from mov3d.store.clouds import Cloud, write_cloud
    from mov3d.store.manifest import CLOUDS_SCHEMA, write_manifest

    work = WorkDir(tmp_path / "w")
    ingest_procedural(work, load_recipe("demo"), n=4)
    rows = pq.read_table(work.clouds_manifest).to_pylist()
    # one cloud file corrupted, one replaced by an empty (but manifest-consistent) cloud
    bad = work.clouds / rows[0]["cloud_path"]
    bad.write_bytes(bad.read_bytes()[:100])
    rows[1]["cloud_sha256"] = write_cloud(work.clouds / rows[1]["cloud_path"], Cloud(np.zeros((0, 3)), np.zeros((0, 3))))
    write_manifest(work.clouds_manifest, rows, CLOUDS_SCHEMA)
    s = run_render(work, RenderSpec(), n_val=2, shard_size=8)
    assert dict(s.failures) == {"sha256_mismatch": 1, "empty": 1}
    fails = pq.read_table(work.failures_manifest).to_pylist()
    assert sorted(f["error_type"] for f in fails if f["stage"] == "render") == ["empty", "sha256_mismatch"]
    assert sum(s.samples.values()) == len(rows) - 2


def test_extra_views_and_cli(tmp_path):
    import webdataset as wds
    from typer.testing import CliRunner

    from mov3d.cli import cli

    work = WorkDir(tmp_path / "w")
    ingest_procedural(work, load_recipe("demo"), n=2)
    r = CliRunner().invoke(cli, ["render", "--work", str(work.root), "--view-set", "top,front,top_front_left",
                                 "--size", "64"])
    assert r.exit_code == 0, r.output
    sample = next(iter(wds.WebDataset(str(work.shards / "train-000000.tar"), shardshuffle=False).decode("rgb8")))
    assert sample["top_front_left.png"].shape == (64, 64, 3)
    assert [v["name"] for v in sample["json"]["views"]] == ["top", "front", "top_front_left"]
    # the work dir remembers its view set: --views 3 alone keeps it (a no-op), 4 views need names
    r = CliRunner().invoke(cli, ["render", "--work", str(work.root), "--views", "3"])
    assert r.exit_code == 0 and "0 clouds rendered" in r.output, r.output
    r = CliRunner().invoke(cli, ["render", "--work", str(work.root), "--views", "4"])
    assert r.exit_code == 2 and "--view-set" in r.output
    r = CliRunner().invoke(cli, ["render", "--work", str(work.root), "--views", "5"])  # the paper's five: refused
    assert r.exit_code == 2 and "render.views: top,front,top_front_left -> top,front,back,left,right" in r.output
    assert "--rebuild" in r.output
    r = CliRunner().invoke(cli, ["render", "--work", str(tmp_path / "nothing")])
    assert r.exit_code == 2 and "ingest" in r.output

"""The render driver plans shards on disk in bounded batches, with the documented split and shard order."""

import hashlib

import pyarrow.parquet as pq

from mov3d.render import stage
from mov3d.render.stage import RenderSpec, assign_splits, plan_shards
from mov3d.store.manifest import CLOUDS_SCHEMA, write_manifest


def _h(s):
    return hashlib.sha256(s.encode()).hexdigest()


def test_plan_on_disk_matches_the_split_rule_and_hash_order(work, monkeypatch):
    monkeypatch.setattr(stage, "PLAN_BATCH", 7)  # many small batches
    ids = [f"s{i:04d}" for i in range(300)]
    groups = [f"g{i % 40}" if i % 3 else None for i in range(300)]  # a third without a group: their own
    rows = [{"sample_id": s, "source": "toscene", "source_id": f"{s}.npz", "group_id": g, "cloud_sha256": _h(s),
             "cloud_path": f"x/{s}.npz", "n_points": 10} for s, g in zip(ids, groups)]
    write_manifest(work.clouds_manifest, rows, CLOUDS_SCHEMA)
    plan = plan_shards(work, RenderSpec(), n_val=25, shard_size=16)
    try:
        expect = assign_splits(ids, groups, 25)
        got = {}
        for split in ("train", "val"):
            members = [r["sample_id"] for t in plan.tasks if t.split == split for r in plan.rows(t)]
            assert members == sorted((s for s in ids if expect[s] == split), key=_h)  # hash order across shards
            got.update({s: split for s in members})
            sizes = [len(plan.rows(t)) for t in plan.tasks if t.split == split]
            assert all(n == 16 for n in sizes[:-1]) and 0 < sizes[-1] <= 16
        assert got == expect and sum(v == "val" for v in got.values()) >= 25
        row = plan.rows(plan.tasks[0])[0]
        assert row["cloud_path"].startswith("x/") and row["n_points"] == 10  # the full manifest row comes back
    finally:
        plan.close()
    assert not plan.path.exists()
    assert pq.read_table(work.clouds_manifest).num_rows == 300

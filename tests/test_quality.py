"""Warnings surfaced (ingest summary, stats, report), `mov3d failures`, and the view-hole metric in stats."""

import json
import tarfile

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from formats import obj_with_texture, write_scannet_scan
from typer.testing import CliRunner

from mov3d.cli import cli
from mov3d.ingest import ingest, summary_lines
from mov3d.render.holes import HOLE_KERNEL, hole_fraction
from mov3d.stats.quality import summarize_holes, summarize_warnings

runner = CliRunner()


def test_hole_fraction_counts_pepper_inside_the_closed_silhouette_only():
    d = np.zeros((40, 40), np.uint16)
    d[10:30, 10:30] = 7  # a 20 x 20 square
    assert hole_fraction(d) == 0.0
    d[15, 15] = d[20, 22] = 0  # two pinholes: inside the silhouette
    assert hole_fraction(d) == pytest.approx(2 / 400)
    d[10:30, 19:19 + HOLE_KERNEL + 1] = 0  # a gap wider than the kernel: outside, not a hole
    assert hole_fraction(d) == pytest.approx(1 / (400 - 20 * (HOLE_KERNEL + 1)))
    assert hole_fraction(np.zeros((8, 8), np.uint16)) == 0.0


def test_warnings_counted_by_kind_and_failures_listed(tmp_path, work, recipe):
    rng = np.random.default_rng(0)
    xyz = rng.uniform(0, 3, (300, 3))
    write_scannet_scan(tmp_path / "sc", "scene0001_00", xyz, np.full((300, 3), 90, np.uint8), alignment=None)
    bad = write_scannet_scan(tmp_path / "sc", "scene0002_00", xyz, np.zeros((300, 3), np.uint8), alignment=np.eye(4))
    bad.write_bytes(bad.read_bytes()[:-500])
    recipe["sources"]["scannet"]["points_per_partition"] = 1000
    s = ingest("scannet", work, recipe, root=tmp_path / "sc")
    assert s.warnings == {"no_alignment": 4} and s.n_failures == 1
    lines = summary_lines(s)
    assert "4 warnings" in lines[0]
    assert any(l.startswith("  warning: 4 × no_alignment  e.g. scannet-scene0001_00-p") for l in lines)
    obj_with_texture(tmp_path / "ob", "q", with_mtl=False)
    recipe["sources"]["objaverse"]["points"] = 200
    ingest("objaverse", work, recipe, root=tmp_path / "ob")
    w = {(x["source"], x["kind"]): x for x in summarize_warnings(work).to_list()}
    assert set(w) == {("scannet", "no_alignment"), ("objaverse", "missing_mtl")}
    assert w[("scannet", "no_alignment")]["count"] == 4 and "q.mtl" in w[("objaverse", "missing_mtl")]["example"]

    r = runner.invoke(cli, ["failures", "--work", str(work.root)])
    assert r.exit_code == 0, r.output
    lines = [l for l in r.output.splitlines() if l.strip()]
    assert lines[-1] == "1 failures"
    stage, source, path, etype, message = lines[0].split("\t")
    assert (stage, source, path, etype) == ("ingest", "scannet", "scans/scene0002_00/scene0002_00_vh_clean_2.ply",
                                            "parse_error") and message

    r = runner.invoke(cli, ["stats", "--work", str(work.root), "--out", str(tmp_path / "st")])
    assert r.exit_code == 0, r.output
    assert "no_alignment" in r.output and "missing_mtl" in r.output
    html = (tmp_path / "st" / "report.html").read_text()
    assert "<h2>Warnings</h2>" in html and "missing_mtl" in html


def test_stats_hole_distribution_matches_the_depth_pngs(demo_shards, tmp_path):
    # each sample's JSON carries its views' hole fractions; recompute them from the depth PNGs
    tar = sorted(demo_shards.shards.glob("*.tar"))[0]
    with tarfile.open(tar) as tf:
        members = {m.name: tf.extractfile(m).read() for m in tf if m.isfile()}
    meta = json.loads(next(v for k, v in members.items() if k.endswith(".json")))
    for cam in meta["views"]:
        depth = cv2.imdecode(np.frombuffer(members[f"{meta['sample_id']}.{cam['name']}.depth.png"], np.uint8),
                             cv2.IMREAD_UNCHANGED)
        assert cam["hole_fraction"] == pytest.approx(hole_fraction(depth), abs=1e-6)
    h = summarize_holes(demo_shards).to_dict()
    assert set(h["per_source"]) == {"objaverse", "scannet", "toscene"}
    assert sum(v["samples"] for v in h["per_source"].values()) == len(pq.read_table(demo_shards.manifests / "splits.parquet"))
    assert h["per_source"]["scannet"]["max"] <= 0.02  # faces sampled: the demo rooms render without pepper
    all_flagged = summarize_holes(demo_shards, threshold=-1.0)
    assert all_flagged.n_flagged == sum(v["samples"] for v in h["per_source"].values())


def test_density_following_radius_fills_sparse_views_and_keeps_dense_ones():
    from mov3d.render import render_views
    from mov3d.render.holes import hole_fractions

    rng = np.random.default_rng(0)
    plane = lambda n: np.column_stack([rng.uniform(-1, 1, (n, 2)), np.zeros(n)])  # noqa: E731
    sparse, dense = plane(12_000), plane(200_000)
    grey = lambda x: np.full((len(x), 3), 90, np.uint8)  # noqa: E731
    fixed = render_views(sparse, grey(sparse), views=("top",), radius=1)
    adaptive = render_views(sparse, grey(sparse), views=("top",), radius=1, max_radius=3, hole_target=0.01)
    assert hole_fractions(fixed.depth)[0] > 0.05
    assert adaptive.cameras[0]["radius"] > 1 and hole_fractions(adaptive.depth)[0] <= 0.01
    d = render_views(dense, grey(dense), views=("top",), radius=1, max_radius=3)
    assert d.cameras[0]["radius"] == 1
    assert np.array_equal(d.depth, render_views(dense, grey(dense), views=("top",), radius=1).depth)

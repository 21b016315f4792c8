"""stats / verify / licenses / build on a demo build, checked against counts read independently."""

import hashlib
import json
import shutil
import subprocess
import tarfile
from collections import Counter
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from mov3d.cli import cli
from mov3d.stats import summarize
from mov3d.stats.verify import verify
from mov3d.store import WorkDir

runner = CliRunner()


def test_stats_numbers_match_the_shards_and_manifests(demo_shards, tmp_path):
    r = runner.invoke(cli, ["stats", "--work", str(demo_shards.root), "--out", str(tmp_path / "st"), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "st" / "summary.json").read_text())
    rows = pq.read_table(demo_shards.clouds_manifest).to_pylist()
    expect = Counter((x["source"], x["variant"] or "") for x in rows)
    got = {(c["source"], c["variant"]): c["clouds"] for c in doc["clouds"] if c["clouds"]}
    assert got == dict(expect)
    # shards, read with tarfile alone
    samples, total_bytes, splits = 0, 0, Counter()
    for tar in sorted(demo_shards.shards.glob("*.tar")):
        with tarfile.open(tar) as tf:
            keys = {m.name.split(".")[0] for m in tf.getmembers()}
        samples += len(keys)
        total_bytes += tar.stat().st_size
        splits[tar.name.split("-")[0]] += len(keys)
    assert doc["shards"] == {"count": len(list(demo_shards.shards.glob("*.tar"))), "samples": samples, "bytes": total_bytes}
    assert doc["splits"] == dict(splits)
    scannet = [x["n_points"] for x in rows if x["source"] == "scannet"]
    pts = doc["points_per_cloud"]["scannet"]
    assert (pts["min"], pts["max"]) == (min(scannet), max(scannet)) and min(scannet) <= pts["median"] <= max(scannet)
    target = next(c for c in doc["clouds"] if c["source"] == "objaverse")
    assert target["target"] == 180000 and target["missing"] == 180000 - expect[("objaverse", "")]
    for name in ("points_per_cloud.png", "bbox_extent.png", "contact_sheet.png", "thumbnails.png", "report.html"):
        assert (tmp_path / "st" / name).stat().st_size > 1000, name


def test_html_report_is_self_contained_and_renders_in_headless_chromium(demo_shards, tmp_path):
    r = runner.invoke(cli, ["stats", "--work", str(demo_shards.root), "--out", str(tmp_path / "st")])
    assert r.exit_code == 0, r.output
    report = tmp_path / "st" / "report.html"
    html = report.read_text()
    assert "src=\"data:image/png;base64," in html and "src=\"http" not in html and "href=\"http" not in html
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    assert chromium, "install Debian's chromium (the CI script does)"
    out = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                          "--disable-component-update", "--disable-sync", "--no-first-run",
                          f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=5000", "--dump-dom",
                          report.as_uri()], capture_output=True, text=True, timeout=120)
    import re

    m = re.search(r'<body data-figures="(\d+)" data-rendered="(\d+)"', out.stdout)
    assert m, out.stdout[:500] + out.stderr[-500:]
    assert int(m.group(1)) == 4 and m.group(1) == m.group(2)


def test_stats_on_a_partial_build(tmp_path):
    from mov3d.config import load_recipe
    from mov3d.ingest.procedural import ingest_procedural

    work = WorkDir(tmp_path / "w")
    ingest_procedural(work, load_recipe("demo"), n=2)
    r = runner.invoke(cli, ["stats", "--work", str(work.root)])
    assert r.exit_code == 0, r.output
    assert "shards: 0" in r.output
    assert summarize(work).total_clouds == pq.read_table(work.clouds_manifest).num_rows


def test_verify_catches_a_flipped_byte_and_a_deleted_member(demo_shards, tmp_path):
    work = WorkDir(tmp_path / "w")
    shutil.copytree(demo_shards.root, work.root, ignore=shutil.ignore_patterns("runs", "stats"))
    assert verify(work) == []
    r = runner.invoke(cli, ["verify", "--work", str(work.root)])
    assert r.exit_code == 0 and "every shard verified" in r.output
    shard = sorted(work.shards.glob("train-*.tar"))[0]
    data = bytearray(shard.read_bytes())
    data[2000] ^= 0xFF  # inside the first member's payload
    shard.write_bytes(bytes(data))
    problems = verify(work)
    assert any("sha256" in p for p in problems)
    # a deleted member: rewrite the second shard without one depth map
    from mov3d.shards.writer import TarShardWriter

    other = sorted(work.shards.glob("train-*.tar"))[1]
    with tarfile.open(other) as tf:
        members = [(m.name, tf.extractfile(m).read()) for m in tf.getmembers()]
    w = TarShardWriter(other)
    for name, d in members:
        if name != members[4][0]:
            w.add(name, d)
    w.close()
    problems = verify(work)
    assert any(f"lacks {members[4][0]}" in p for p in problems), problems
    r = runner.invoke(cli, ["verify", "--work", str(work.root)])
    assert r.exit_code == 1 and "problem:" in r.output


def test_licenses_listing(demo_shards, tmp_path):
    r = runner.invoke(cli, ["licenses", "--work", str(demo_shards.root), "--out", str(tmp_path / "lic.csv")])
    assert r.exit_code == 0, r.output
    lines = (tmp_path / "lic.csv").read_text().splitlines()
    assert lines[0].startswith("sample_id,source") and len(lines) == 1 + pq.read_table(demo_shards.clouds_manifest).num_rows
    assert "CC0-1.0" in (tmp_path / "lic.md").read_text()


def test_build_demo_twice_is_a_noop_and_bad_recipes_fail_before_work(tmp_path, monkeypatch):
    work = tmp_path / "w"
    r = runner.invoke(cli, ["build", "demo", "--work", str(work), "--set", "demo.n=2"])
    assert r.exit_code == 0, r.output
    snap = {p: p.stat().st_mtime_ns for p in (work / "shards").glob("*")} | \
           {p: p.stat().st_mtime_ns for p in (work / "manifests").glob("*")}
    r = runner.invoke(cli, ["build", "demo", "--work", str(work), "--set", "demo.n=2"])
    assert r.exit_code == 0 and "0 processed" in r.output and "0 clouds rendered" in r.output
    assert {p: p.stat().st_mtime_ns for p in snap} == snap
    r = runner.invoke(cli, ["build", "demo", "--work", str(tmp_path / "x"), "--set", "build.stagez=1"])
    assert r.exit_code == 2 and "build.stagez" in r.output and not (tmp_path / "x").exists()
    for var in ("MOV3D_SCANNET_ROOT", "MOV3D_TOSCENE_ROOT", "MOV3D_OBJAVERSE_ROOT"):
        monkeypatch.delenv(var, raising=False)
    r = runner.invoke(cli, ["build", "3dmov", "--work", str(tmp_path / "y")])
    assert r.exit_code == 2 and "MOV3D_OBJAVERSE_ROOT" in r.output and not (tmp_path / "y").exists()

"""``mov3d verify``: re-read every shard and check it against the manifests.

Checks: each shard's size and sha256 against ``shards.parquet``; every member decodes (JSON parses, PNGs decode,
depth PNGs are 16-bit); each sample has its JSON and every view's RGB and depth; sample counts per shard match
``shards.parquet`` and ``splits.parquet``; every sample is in the clouds manifest; no sample is in two splits
or two shards. Returns the list of problems (empty = the build is sound).
"""

from __future__ import annotations

import json
import tarfile
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from mov3d.shards.members import META, is_depth, sample_members
from mov3d.store.hashing import sha256_file
from mov3d.store.layout import WorkDir


def _check_member(name: str, data: bytes) -> str | None:
    import cv2

    if name.endswith(".json"):
        try:
            json.loads(data)
        except Exception as e:
            return f"{name}: JSON does not parse ({e})"
        return None
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        return f"{name}: PNG does not decode"
    if is_depth(name) and img.dtype != np.uint16:
        return f"{name}: depth is {img.dtype}, expected uint16"
    if not is_depth(name) and (img.ndim != 3 or img.shape[2] != 3):
        return f"{name}: RGB has shape {img.shape}"
    return None


def verify_lines(work: WorkDir, progress=None) -> tuple[list[str], list[str]]:
    """(problems, what ``mov3d verify`` prints): each problem and their count, or the verified totals."""
    counts: dict = {}
    problems = verify(work, progress=progress, counts=counts)
    if problems:
        return problems, [f"problem: {p}" for p in problems] + [f"{len(problems)} problems in {work.root}"]
    return problems, [f"{work.root}: every shard verified: {counts['shards']} shards, {counts['samples']} samples, "
                      f"{counts['bytes']:,} bytes ({counts['bytes'] / 1e6:.1f} MB)"]


def verify(work: WorkDir, progress=None, counts: dict | None = None) -> list[str]:
    """The problems found (empty: every shard verified). ``counts``, when given, receives what was read:
    ``shards`` (tar files read), ``samples`` (samples in them) and ``bytes`` (their size on disk)."""
    problems: list[str] = []
    counts = {} if counts is None else counts
    counts.update(shards=0, samples=0, bytes=0)
    shards_pq = work.manifests / "shards.parquet"
    if not shards_pq.exists():
        return [f"{shards_pq} is missing: run `mov3d render` first"]
    shards = pq.read_table(shards_pq).to_pylist()
    splits = pq.read_table(work.manifests / "splits.parquet").to_pylist() if (work.manifests / "splits.parquet").exists() else []
    clouds = set(pq.read_table(work.clouds_manifest, columns=["sample_id"]).column("sample_id").to_pylist()) \
        if work.clouds_manifest.exists() else set()
    by_split: dict[str, set] = {}
    for r in splits:
        by_split.setdefault(r["split"], set()).add(r["sample_id"])
    twice = set.intersection(*by_split.values()) if len(by_split) > 1 else set()
    problems += [f"sample {s} is in both splits" for s in sorted(twice)]
    listed = Counter(r["shard"] for r in splits)
    seen: dict[str, str] = {}
    if progress is not None:
        progress.set_total(len(shards))
    for s in shards:
        path = work.shards / s["shard"]
        if not path.exists():
            problems.append(f"{s['shard']}: missing")
            continue
        counts["shards"] += 1
        counts["bytes"] += path.stat().st_size
        if path.stat().st_size != s["bytes"]:
            problems.append(f"{s['shard']}: {path.stat().st_size} bytes, manifest says {s['bytes']}")
        if sha256_file(path) != s["sha256"]:
            problems.append(f"{s['shard']}: sha256 differs from shards.parquet")
        members: dict[str, set] = {}
        views_of: dict[str, list] = {}
        try:
            with tarfile.open(path) as tf:
                for m in tf:
                    if not m.isfile():
                        continue
                    key, _, ext = m.name.partition(".")
                    data = tf.extractfile(m).read()
                    err = _check_member(m.name, data)
                    if err:
                        problems.append(f"{s['shard']}: {err}")
                    members.setdefault(key, set()).add(ext)
                    if ext == META and not err:
                        views_of[key] = [v["name"] for v in json.loads(data).get("views", [])]
        except (tarfile.TarError, OSError, EOFError) as e:
            problems.append(f"{s['shard']}: unreadable tar ({e})")
            continue
        for key, exts in members.items():
            want = set(sample_members(views_of.get(key, [])))
            for miss in sorted(want - exts):
                problems.append(f"{s['shard']}: sample {key} lacks {key}.{miss}")
            if key in seen:
                problems.append(f"sample {key} is in {seen[key]} and {s['shard']}")
            seen[key] = s["shard"]
            if clouds and key not in clouds:
                problems.append(f"{s['shard']}: sample {key} is not in clouds.parquet")
        counts["samples"] += len(members)
        if len(members) != s["samples"]:
            problems.append(f"{s['shard']}: {len(members)} samples, shards.parquet says {s['samples']}")
        if splits and listed.get(s["shard"], 0) != s["samples"]:
            problems.append(f"{s['shard']}: splits.parquet lists {listed.get(s['shard'], 0)} samples, shards.parquet {s['samples']}")
        if progress is not None:
            progress.update(1)
    return problems

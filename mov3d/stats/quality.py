"""How good the clouds and views of a build are: ingest warnings by kind, view holes per source, every failure.

- Warnings: ``clouds.parquet``'s ``warnings`` column holds ``'; '``-joined ``kind: message`` entries
  (``mov3d.ingest.common.warning_kind``); counted per kind, with one example (sample id and message).
- Holes: each sample's JSON in the shards carries, per view, ``hole_fraction`` (``mov3d.render.holes``: empty
  pixels inside the 7 x 7-closed silhouette); the distribution per source is the per-sample worst view, and
  samples whose worst view exceeds ``HOLE_THRESHOLD`` are flagged. Shards written before the metric existed
  are measured from their depth PNGs.
- Failures: every row of ``failures.parquet`` (stage, file, error type, message), streamed.
"""

from __future__ import annotations

import json
import tarfile
from collections import Counter, defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from mov3d.ingest.common import split_warnings
from mov3d.shards.members import depth_member, is_depth
from mov3d.store.layout import WorkDir

HOLE_THRESHOLD = 0.02  # a sample whose worst view has more holes than this is flagged
MAX_FLAGGED = 50  # flagged samples listed (the count is always complete)


@dataclass
class WarningSummary:
    counts: Counter = field(default_factory=Counter)  # (source, kind) -> clouds with that warning
    examples: dict = field(default_factory=dict)  # (source, kind) -> "sample_id: message"

    def to_list(self) -> list[dict]:
        return [{"source": s, "kind": k, "count": n, "example": self.examples[(s, k)]}
                for (s, k), n in sorted(self.counts.items())]


def summarize_warnings(work: WorkDir) -> WarningSummary:
    out = WarningSummary()
    if not work.clouds_manifest.exists():
        return out
    cols = ["sample_id", "source", "warnings"]
    for batch in pq.ParquetFile(work.clouds_manifest).iter_batches(columns=cols, batch_size=65536):
        d = batch.to_pydict()
        for sid, src, text in zip(d["sample_id"], d["source"], d["warnings"]):
            for kind, message in split_warnings(text):
                out.counts[(src, kind)] += 1
                out.examples.setdefault((src, kind), f"{sid}: {message}")
    return out


@dataclass
class HoleSummary:
    per_source: dict = field(default_factory=lambda: defaultdict(list))  # source -> worst-view fraction per sample
    flagged: list = field(default_factory=list)  # (fraction, sample_id, worst view), largest first
    n_flagged: int = 0
    threshold: float = HOLE_THRESHOLD

    def to_dict(self) -> dict:
        dist = {}
        for src, v in sorted(self.per_source.items()):
            a = np.asarray(v)
            dist[src] = {"samples": len(a), "median": round(float(np.median(a)), 4),
                         "p95": round(float(np.percentile(a, 95)), 4), "max": round(float(a.max()), 4),
                         "above_threshold": int((a > self.threshold).sum())}
        return {"threshold": self.threshold, "per_source": dist, "flagged": self.n_flagged,
                "flagged_samples": [{"sample_id": s, "view": v, "hole_fraction": round(f, 4)}
                                    for f, s, v in self.flagged]}


def _view_holes(sample_json: dict, members: dict) -> dict[str, float]:
    views = sample_json.get("views", [])
    if views and all("hole_fraction" in v for v in views):
        return {v["name"]: float(v["hole_fraction"]) for v in views}
    import cv2

    from mov3d.render.holes import hole_fraction

    out = {}
    for v in views:
        data = members.get(depth_member(v['name']))
        if data is not None:
            out[v["name"]] = hole_fraction(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED))
    return out


def _iter_samples(tar_path: Path) -> Iterator[tuple[dict, dict]]:
    """(sample JSON, {member extension: bytes}) per sample; PNG bytes only read when the JSON lacks holes."""
    with tarfile.open(tar_path) as tf:
        members = [m for m in tf if m.isfile()]
        by_key: dict[str, list] = defaultdict(list)
        for m in members:
            by_key[m.name.partition(".")[0]].append(m)
        for key, ms in by_key.items():
            js = next((m for m in ms if m.name == f"{key}.json"), None)
            if js is None:
                continue
            meta = json.loads(tf.extractfile(js).read())
            lazy = {}
            if not all("hole_fraction" in v for v in meta.get("views", [])):
                lazy = {m.name.partition(".")[2]: tf.extractfile(m).read() for m in ms if is_depth(m.name)}
            yield meta, lazy


def summarize_holes(work: WorkDir, threshold: float = HOLE_THRESHOLD) -> HoleSummary:
    out = HoleSummary(threshold=threshold)
    if not work.shards.exists():
        return out
    import heapq

    heap: list = []
    for tar in sorted(work.shards.glob("*.tar")):
        for meta, members in _iter_samples(tar):
            holes = _view_holes(meta, members)
            if not holes:
                continue
            view, worst = max(holes.items(), key=lambda kv: kv[1])
            src = meta.get("manifest", {}).get("source", "?")
            out.per_source[src].append(worst)
            if worst > threshold:
                out.n_flagged += 1
                item = (worst, meta["sample_id"], view)
                (heapq.heappush if len(heap) < MAX_FLAGGED else heapq.heappushpop)(heap, item)
    out.flagged = sorted(heap, reverse=True)
    return out


def iter_failures(work: WorkDir, stage: str | None = None) -> Iterator[dict]:
    """Every failures row (path, source, stage, error_type, message), in manifest order."""
    if not work.failures_manifest.exists():
        return
    cols = ["path", "source", "stage", "error_type", "message"]
    for batch in pq.ParquetFile(work.failures_manifest).iter_batches(columns=cols, batch_size=65536):
        for row in batch.to_pylist():
            if stage is None or row["stage"] == stage:
                yield row


def failure_lines(work: WorkDir, stage: str | None = None) -> Iterator[str]:
    """``mov3d failures``: one tab-separated line per failed input (stage, source, path, error type, reason),
    streamed in manifest order, then the count."""
    n = 0
    for row in iter_failures(work, stage):
        yield f"{row['stage']}\t{row['source']}\t{row['path']}\t{row['error_type']}\t{row['message']}"
        n += 1
    yield f"{n} failures" + (f" at stage {stage}" if stage else "")


def quality_dict(work: WorkDir) -> dict:
    """The ``warnings`` and ``holes`` sections of ``summary.json``."""
    return {"warnings": summarize_warnings(work).to_list(), "holes": summarize_holes(work).to_dict()}


def quality_html(doc: dict, table) -> str:
    """report.html's Warnings and View holes sections (``table(headers, rows)`` renders an HTML table)."""
    w = doc.get("warnings") or []
    parts = ["<h2>Warnings</h2>" + (table(["source", "kind", "clouds", "example"],
                                          [[x["source"], x["kind"], x["count"], x["example"]] for x in w])
                                    if w else "<p>none</p>")]
    h = doc.get("holes") or {}
    if h.get("per_source"):
        parts.append(f"<h2>View holes</h2><p>Per sample, its worst view's fraction of empty pixels inside the closed "
                     f"silhouette (7&times;7 closing); flagged above {h['threshold']:.0%}: {h['flagged']}.</p>" + table(
                         ["source", "samples", "median", "p95", "max", f"> {h['threshold']:.0%}"],
                         [[k, v["samples"], f"{v['median']:.2%}", f"{v['p95']:.2%}", f"{v['max']:.2%}",
                           v["above_threshold"]] for k, v in h["per_source"].items()]))
        if h["flagged_samples"]:
            parts.append(table(["flagged sample", "view", "holes"],
                               [[f["sample_id"], f["view"], f"{f['hole_fraction']:.2%}"] for f in h["flagged_samples"]]))
    return "".join(parts)

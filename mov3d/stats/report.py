"""Pictures and a self-contained HTML report of a build (from its manifests and shards; no re-rendering).

Written to ``DIR`` (default ``WORK/stats``): ``points_per_cloud.png`` and ``bbox_extent.png`` (histograms, one
panel per source on shared bins), ``contact_sheet.png`` (sampled clouds x their views), ``thumbnails.png`` (a grid of top views per
source), ``summary.json`` and ``report.html`` with every picture embedded as a data URI (one file to share).
"""

from __future__ import annotations

import base64
import html
import io
import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from mov3d.shards.members import META, rgb_member
from mov3d.stats.figures import contact_sheet, iter_shard_samples
from mov3d.stats.quality import quality_dict, quality_html
from mov3d.stats.summary import BuildSummary
from mov3d.store.atomic import atomic_write_bytes
from mov3d.store.layout import WorkDir


def _per_cloud(work: WorkDir) -> dict[str, dict[str, list]]:
    out: dict[str, dict[str, list]] = defaultdict(lambda: {"points": [], "extent": []})
    if not work.clouds_manifest.exists():
        return out
    cols = ["source", "variant", "n_points", "bbox_min", "bbox_max"]
    for batch in pq.ParquetFile(work.clouds_manifest).iter_batches(columns=cols, batch_size=65536):
        d = batch.to_pydict()
        for src, var, n, lo, hi in zip(*(d[c] for c in cols)):
            key = src + (f"/{var}" if var else "")
            out[key]["points"].append(n)
            out[key]["extent"].append(float(np.max(np.subtract(hi, lo))))
    return out


def histogram_bins(values: dict[str, list], log: bool = False, n: int = 25) -> np.ndarray:
    """Bin edges shared by every source: the global range (widened by 10% each side when every value is the
    same), log-spaced with ``log``; so a source whose clouds all have one value still fills a whole bin."""
    allv = np.concatenate([np.asarray(v, float) for v in values.values()])
    if log:
        allv = np.maximum(allv, 1e-3)
    lo, hi = float(allv.min()), float(allv.max())
    if hi <= lo:
        lo, hi = (lo * 0.9, hi * 1.1) if lo > 0 else (lo - 0.5, hi + 0.5)
    return np.logspace(np.log10(lo), np.log10(hi * 1.01), n + 1) if log else np.linspace(lo, hi, n + 1)


def _histogram(values: dict[str, list], xlabel: str, path: Path, log: bool = False) -> Path:
    """One panel per source (its own count axis, the bins shared): a source of a few clouds, or of clouds that
    all have one value, still shows beside a source of thousands."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted(values)
    bins = histogram_bins(values, log)
    fig, axes = plt.subplots(len(names), 1, figsize=(6, 0.4 + 1.1 * len(names)), dpi=100, sharex=True, squeeze=False)
    for ax, name, color in zip(axes[:, 0], names, plt.rcParams["axes.prop_cycle"].by_key()["color"] * 10):
        v = np.asarray(values[name], float)
        ax.hist(np.maximum(v, 1e-3) if log else v, bins=bins, color=color)
        ax.set_ylabel("clouds", fontsize=7)
        ax.tick_params(labelsize=7)
        ax.text(0.01, 0.8, f"{name} ({len(v)})", transform=ax.transAxes, ha="left", fontsize=8)
    if log:
        axes[-1, 0].set_xscale("log")
    axes[-1, 0].set_xlabel(xlabel)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def thumbnails(shards: list[Path], out: Path, per_source: int = 8, view: str = "top", size: int = 96) -> Path | None:
    """A grid: one row per source, up to ``per_source`` top views each."""
    import cv2
    from PIL import Image, ImageDraw

    rows: dict[str, list] = defaultdict(list)
    for tar in sorted(shards):
        for s in iter_shard_samples(tar):
            m = s[META]["manifest"]
            key = m["source"] + (f"/{m['variant']}" if m.get("variant") else "")
            if len(rows[key]) < per_source and rgb_member(view) in s:
                img = cv2.imdecode(np.frombuffer(s[rgb_member(view)], np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
                rows[key].append(cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA))
    if not rows:
        return None
    label_w = 130
    canvas = Image.new("RGB", (label_w + per_source * size, len(rows) * size), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    for r, key in enumerate(sorted(rows)):
        draw.text((4, r * size + size // 2 - 6), key, fill=(0, 0, 0))
        for c, img in enumerate(rows[key]):
            canvas.paste(Image.fromarray(np.ascontiguousarray(img)), (label_w + c * size, r * size))
    out.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(out)
    return out


def _data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode()


def write_report(work: WorkDir, summary: BuildSummary, out_dir: Path, targets: dict | None = None) -> dict[str, Path]:
    """Every picture, ``summary.json`` and the self-contained ``report.html``; returns the written paths."""
    out_dir = Path(out_dir)
    paths: dict[str, Path] = {}
    per = _per_cloud(work)
    if per:
        paths["points_per_cloud"] = _histogram({k: v["points"] for k, v in per.items()}, "points per cloud",
                                               out_dir / "points_per_cloud.png", log=True)
        paths["bbox_extent"] = _histogram({k: v["extent"] for k, v in per.items()}, "largest bbox extent (source units)",
                                          out_dir / "bbox_extent.png", log=True)
    shards = sorted(work.shards.glob("*.tar")) if work.shards.exists() else []
    if shards:
        paths["contact_sheet"] = contact_sheet(shards, out_dir / "contact_sheet.png")
        t = thumbnails(shards, out_dir / "thumbnails.png")
        if t:
            paths["thumbnails"] = t
    doc = summary.to_dict(targets)
    doc.update(quality_dict(work))
    atomic_write_bytes(out_dir / "summary.json", (json.dumps(doc, indent=2) + "\n").encode())
    paths["summary"] = out_dir / "summary.json"
    atomic_write_bytes(out_dir / "report.html", _html(work, doc, paths).encode())
    paths["report"] = out_dir / "report.html"
    return paths


def _table(headers: list[str], rows: list[list]) -> str:
    h = "".join(f"<th>{html.escape(str(x))}</th>" for x in headers)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"


def _html(work: WorkDir, doc: dict, paths: dict[str, Path]) -> str:
    parts = [f"<h1>mov3d build: {html.escape(str(work.root))}</h1>",
             f"<p>{doc['total_clouds']} clouds; {doc['shards']['count']} shards, {doc['shards']['samples']} samples, "
             f"{doc['shards']['bytes'] / 1e6:.1f} MB</p>"]
    parts.append("<h2>Clouds</h2>" + _table(
        ["source", "variant", "clouds", "points min", "median", "max", "target", "missing"],
        [[c["source"], c["variant"] or "-", c["clouds"],
          *[doc["points_per_cloud"].get(c["key"], {}).get(k, "-") for k in ("min", "median", "max")],
          c.get("target", ""), c.get("missing", "")] for c in doc["clouds"]]))
    parts.append("<h2>Splits</h2>" + _table(["split", "samples"], [[k, v] for k, v in doc["splits"].items()]))
    parts.append("<h2>Licences</h2>" + _table(["licence", "clouds"], [[k, v] for k, v in doc["licenses"].items()]))
    parts.append("<h2>Failures</h2>" + (_table(["stage", "type", "count", "example"],
                                               [[f["stage"], f["error_type"], f["count"], f["example"]] for f in doc["failures"]])
                                        if doc["failures"] else "<p>none</p>"))
    parts.append(quality_html(doc, _table))
    for key, title in (("points_per_cloud", "Points per cloud"), ("bbox_extent", "Bounding-box extent"),
                       ("contact_sheet", "Contact sheet: sampled clouds x views"), ("thumbnails", "Top views per source")):
        if key in paths:
            parts.append(f'<h2>{title}</h2><img class="figure" id="{key}" alt="{title}" src="{_data_uri(paths[key])}">')
    style = ("body{font-family:sans-serif;margin:2em;max-width:1400px}table{border-collapse:collapse;margin:.5em 0}"
             "td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}img.figure{max-width:100%;border:1px solid #ddd}")
    # after load, the page records how many of its figures decoded (a headless browser test reads it back)
    script = ("<script>window.addEventListener('load',function(){var f=document.querySelectorAll('img.figure');"
              "var n=0;f.forEach(function(i){if(i.complete&&i.naturalWidth>0)n++;});"
              "document.body.setAttribute('data-figures',f.length);document.body.setAttribute('data-rendered',n);});</script>")
    return f"<!doctype html><html><head><meta charset='utf-8'><title>mov3d stats</title><style>{style}</style>{script}</head>" \
           f"<body>{''.join(parts)}</body></html>\n"


@dataclass
class StatsReport:
    """What ``mov3d stats`` shows: the written paths, the JSON document, and the tables and lines to print."""

    paths: dict
    json: str
    printable: list = field(default_factory=list)  # rich tables and plain lines, in order


def build_stats(work: WorkDir, out_dir: Path | None, targets: dict) -> StatsReport:
    """Summarise ``work`` from its manifests and shards (no re-rendering), write every picture and report.html
    under ``out_dir`` (default ``WORK/stats``), and assemble the tables ``mov3d stats`` prints."""
    from mov3d.errors import Mov3dError
    from mov3d.stats.summary import summarize
    from mov3d.stats.tables import rich_table

    if not work.manifests.exists():
        raise Mov3dError(f"no manifests under {work.root}: run `mov3d ingest ...` first (or pass --work)")
    s = summarize(work)
    paths = write_report(work, s, out_dir or work.root / "stats", targets)
    doc = json.loads(paths["summary"].read_text())
    cols = ("source", "variant", "clouds", "points min", "median", "max", "median extent", "target", "missing")
    rows = []
    for row in s.against_targets(targets):
        key = (row["source"], row["variant"])
        pts = s.points.get(key, ("-", "-", "-"))
        ext = f"{s.extent[key]:.2f}" if key in s.extent else "-"
        rows.append((row["source"], row["variant"] or "-", row["clouds"], *pts, ext, row.get("target", ""),
                     row.get("missing", "")))
    rows.append(("total", "", s.total_clouds, "", "", "", "", "", ""))
    out = [rich_table(f"clouds in {work.root}", cols, rows, numeric=cols[2:]),
           rich_table("licences", ("licence", "clouds"), s.licenses.most_common()),
           rich_table("splits", ("split", "samples"), sorted(s.splits.items())),
           f"shards: {s.shards['count']} ({s.shards['samples']} samples, {s.shards['bytes'] / 1e6:.1f} MB)"]
    if s.failures:
        out.append(rich_table("failures", ("stage", "type", "count", "example"),
                              [(stage, et, n, s.failure_examples[(stage, et)])
                               for (stage, et), n in sorted(s.failures.items())], numeric=("count",)))
    else:
        out.append("no failures")
    if doc.get("warnings"):
        out.append(rich_table("warnings", ("source", "kind", "clouds", "example"),
                              [(w["source"], w["kind"], w["count"], w["example"]) for w in doc["warnings"]],
                              numeric=("clouds",)))
    holes = doc.get("holes", {})
    if holes.get("per_source"):
        out.append(rich_table(
            f"view holes (worst view per sample; flagged above {holes['threshold']:.0%})",
            ("source", "samples", "median", "p95", "max", "flagged"),
            [(src, d["samples"], f"{d['median']:.2%}", f"{d['p95']:.2%}", f"{d['max']:.2%}", d["above_threshold"])
             for src, d in holes["per_source"].items()]))
        out += [f"  flagged: {f['sample_id']} {f['view']} {f['hole_fraction']:.2%}" for f in holes["flagged_samples"][:10]]
    return StatsReport(paths, json.dumps({**s.to_dict(targets), **doc}), out)

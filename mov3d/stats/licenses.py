"""``mov3d licenses``: what a build contains, per licence, and per sample its source, identifier and licence —
the listing a user needs to publish what they built lawfully."""

from __future__ import annotations

import csv
import io
from collections import Counter
from pathlib import Path

import pyarrow.parquet as pq

from mov3d.errors import Mov3dError
from mov3d.store.atomic import atomic_write_bytes
from mov3d.store.layout import WorkDir

COLUMNS = ["sample_id", "source", "variant", "source_id", "file_identifier", "annotation_source", "license", "synthetic"]


def license_rows(work: WorkDir):
    if not work.clouds_manifest.exists():
        raise Mov3dError(f"no clouds manifest in {work.root}: run `mov3d ingest ...` first")
    pf = pq.ParquetFile(work.clouds_manifest)
    for batch in pf.iter_batches(columns=COLUMNS, batch_size=65536):
        yield from batch.to_pylist()


def write_licenses(work: WorkDir, out: Path) -> tuple[Counter, Path, Path]:
    """``out`` (.csv, one row per sample) and the same name with .md (counts + attribution note)."""
    counts: Counter = Counter()
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS)
    w.writeheader()
    for row in license_rows(work):
        counts[(row["source"], row["license"] or "unknown")] += 1
        w.writerow(row)
    out = Path(out)
    atomic_write_bytes(out, buf.getvalue().encode())
    lines = ["# Licences of this build", "", "| source | licence | clouds |", "|---|---|---|"]
    lines += [f"| {s} | {lic} | {n} |" for (s, lic), n in sorted(counts.items())]
    lines += ["", f"Per-sample listing (source, identifier, licence): `{out.name}`.",
              "ScanNet and TO-Scene are used under their own terms of use; Objaverse-XL objects carry the licence of "
              "their annotation (objects without one are listed as `unknown`: filter with "
              "`mov3d ingest objaverse --license ...` before publishing)."]
    md = out.with_suffix(".md")
    atomic_write_bytes(md, ("\n".join(lines) + "\n").encode())
    return counts, out, md


def licenses_lines(work: WorkDir, out: Path | None = None) -> list[str]:
    """Write the listing (default ``WORK/licenses.csv``) and its summary; the lines ``mov3d licenses`` prints."""
    counts, csv_path, md_path = write_licenses(work, out or work.root / "licenses.csv")
    return [f"{src}: {n} × {lic}" for (src, lic), n in sorted(counts.items())] + \
        [f"listing: {csv_path}; summary: {md_path}"]

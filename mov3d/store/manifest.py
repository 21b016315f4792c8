"""Parquet manifests: their schemas, and a streaming, deterministic, atomic writer.

The schemas here are the contract; ``manifests/*.schema.json`` in the repo is generated from them
(``python -m mov3d.store.manifest``) and a test checks it is current.

Determinism: rows are written in a caller-defined stable order (sorted by key), with fixed row-group
size and no timestamps, so identical inputs give byte-identical files. A manifest whose bytes would not
change is not rewritten at all.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from mov3d import SCHEMA_VERSION
from mov3d.store.atomic import TMP_PREFIX
from mov3d.store.hashing import sha256_file

ROW_GROUP = 1024  # rows buffered as Python objects while writing: bounds the writer's memory

CLOUDS_SCHEMA = pa.schema(
    [
        ("sample_id", pa.string()),  # stable, dot-free ASCII key used by every later stage
        ("source", pa.string()),  # objaverse | scannet | toscene
        ("source_id", pa.string()),  # path relative to the source root (posix)
        ("group_id", pa.string()),  # split unit: ScanNet space, TO-Scene scene, Objaverse object
        ("variant", pa.string()),  # TO-Scene vanilla|crowd; null elsewhere
        ("partition", pa.int32()),  # 0..n_partitions-1 (ScanNet); 0 elsewhere
        ("n_partitions", pa.int32()),
        ("partition_bounds", pa.list_(pa.float64(), 4)),  # [xmin, xmax, ymin, ymax] of the cut, or null
        ("license", pa.string()),
        ("src_sha256", pa.string()),  # sha256 of the source file's bytes
        ("cloud_sha256", pa.string()),  # sha256 of the cloud file's bytes
        ("cloud_path", pa.string()),  # relative to WORK/clouds
        ("file_type", pa.string()),  # ply, npz, glb, obj, stl, ...
        ("n_points", pa.int64()),  # points stored
        ("n_source_points", pa.int64()),  # points before down-sampling (or sampled surface points)
        ("n_dropped", pa.int64()),  # non-finite points dropped
        ("bbox_min", pa.list_(pa.float32(), 3)),
        ("bbox_max", pa.list_(pa.float32(), 3)),
        ("up_axis", pa.string()),  # the source's up axis before conversion to z-up
        ("axis_aligned", pa.bool_()),  # ScanNet: axisAlignment applied; false = identity used
        ("color_source", pa.string()),  # texture | vertex | face | material | none | file
        ("file_identifier", pa.string()),  # Objaverse-XL annotation columns, when given
        ("annotation_source", pa.string()),
        ("metadata", pa.string()),  # JSON text
        ("synthetic", pa.bool_()),  # procedurally generated demo data
        ("warnings", pa.string()),  # '; '-joined, empty when none
        ("params_hash", pa.string()),  # hash of the ingest parameters that produced this cloud
        ("schema_version", pa.int32()),
    ]
)

FAILURES_SCHEMA = pa.schema(
    [
        ("path", pa.string()),  # the input's path relative to its source root
        ("source", pa.string()),
        ("stage", pa.string()),  # ingest | render | ...
        ("error_type", pa.string()),
        ("message", pa.string()),
        ("schema_version", pa.int32()),
    ]
)


def _conform(row: dict, schema: pa.Schema) -> dict:
    out = {name: row.get(name) for name in schema.names}
    out["schema_version"] = SCHEMA_VERSION
    return out


def write_manifest(path: str | os.PathLike, rows: Iterable[dict], schema: pa.Schema) -> bool:
    """Stream ``rows`` (already in their final order) into a Parquet file at ``path``.

    Memory is bounded by one row group. The file is written to a temporary name and renamed over ``path``
    only if its bytes differ from what is there. Returns True when ``path`` was (re)written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=TMP_PREFIX, dir=path.parent, suffix=".parquet")
    os.fchmod(fd, 0o644)
    os.close(fd)
    try:
        with pq.ParquetWriter(tmp, schema, compression="zstd", write_statistics=True) as writer:
            for batch in _batches(rows, schema):
                writer.write_table(pa.Table.from_pylist(batch, schema=schema), row_group_size=ROW_GROUP)
            # an empty manifest still gets its schema
        if path.exists() and _same_file(tmp, path):
            os.unlink(tmp)
            return False
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        return True
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _batches(rows: Iterable[dict], schema: pa.Schema) -> Iterator[list[dict]]:
    batch: list[dict] = []
    for row in rows:
        batch.append(_conform(row, schema))
        if len(batch) == ROW_GROUP:
            yield batch
            batch = []
    if batch:
        yield batch


def _same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    return os.path.getsize(a) == os.path.getsize(b) and sha256_file(a) == sha256_file(b)


def schema_json(schema: pa.Schema) -> list[dict]:
    return [{"name": f.name, "type": str(f.type)} for f in schema]


def write_schema_files(folder: str | os.PathLike) -> None:
    """Regenerate the checked-in ``manifests/*.schema.json`` from the schemas above."""
    folder = Path(folder)
    for name, schema in (("clouds", CLOUDS_SCHEMA), ("failures", FAILURES_SCHEMA)):
        doc = {"schema_version": SCHEMA_VERSION, "columns": schema_json(schema)}
        (folder / f"{name}.schema.json").write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":  # pragma: no cover - developer helper
    write_schema_files(Path(__file__).resolve().parents[2] / "manifests")

"""``manifests/failures.parquet`` is the union of every stage's failures.

Each stage owns one part, ``WORK/state/failures/<stage>.parquet``, rewritten whole when that stage runs;
``merge_failures`` then rebuilds the manifest from all parts (sorted, deterministic, rewritten only when
its bytes change). So re-running ingest never drops render failures, and the other way round.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable, Iterator

import pyarrow.parquet as pq

from mov3d.store.layout import WorkDir
from mov3d.store.manifest import FAILURES_SCHEMA, write_manifest

_ORDER = ("source", "path", "stage", "error_type", "message")


def _key(row: dict) -> tuple:
    return tuple(row[k] or "" for k in _ORDER)


def write_stage_failures(work: WorkDir, stage: str, rows: Iterable[dict]) -> None:
    """Replace ``stage``'s part with ``rows`` (sorted here)."""
    rows = sorted(rows, key=_key)
    write_manifest(work.state / "failures" / f"{stage}.parquet", rows, FAILURES_SCHEMA)


def _iter_part(path) -> Iterator[dict]:
    for batch in pq.ParquetFile(path).iter_batches(batch_size=8192):
        yield from batch.to_pylist()


def merge_failures(work: WorkDir) -> bool:
    """Rebuild ``manifests/failures.parquet`` from all stage parts (a streaming k-way merge)."""
    folder = work.state / "failures"
    parts = sorted(folder.glob("*.parquet")) if folder.exists() else []
    merged = heapq.merge(*(_iter_part(p) for p in parts), key=_key)
    return write_manifest(work.failures_manifest, merged, FAILURES_SCHEMA)

"""Ingest bookkeeping in SQLite: what was ingested from which input, with which parameters.

This is what makes ingest resumable and a rerun a no-op: every finished input is one committed
transaction (its cloud files were written atomically before). A run killed with kill -9 loses at most
the uncommitted results, which the next run simply redoes (cloud files are deterministic, so a redo
rewrites identical bytes). The manifests are derived from this database in sorted order, so they do not
depend on the order in which workers finished or the file system listed inputs.

Deduplication: several inputs may produce the same ``sample_id`` (Objaverse objects keyed by content
hash). Each candidate row is kept; the manifest takes the one from the smallest input key, so which copy
"wins" does not depend on timing. The others count as duplicates.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class ItemResult:
    """What processing one input produced. Built in a worker, recorded by the driver."""

    source: str
    key: str  # the input's path relative to its root (posix); unique per source
    fingerprint: str  # sizes and mtimes of the files read: cheap change detection
    params_hash: str
    src_sha256: str | None = None
    rows: list[dict] = field(default_factory=list)  # manifest rows (one per cloud)
    failures: list[dict] = field(default_factory=list)  # failures rows
    status: str = "ok"  # ok | failed | filtered


_SCHEMA = """
CREATE TABLE IF NOT EXISTS inputs (
    source TEXT NOT NULL, key TEXT NOT NULL, fingerprint TEXT NOT NULL, params_hash TEXT NOT NULL,
    src_sha256 TEXT, status TEXT NOT NULL,
    PRIMARY KEY (source, key));
CREATE TABLE IF NOT EXISTS clouds (
    sample_id TEXT NOT NULL, source TEXT NOT NULL, key TEXT NOT NULL, row TEXT NOT NULL,
    PRIMARY KEY (sample_id, source, key));
CREATE INDEX IF NOT EXISTS clouds_by_input ON clouds (source, key);
CREATE TABLE IF NOT EXISTS failures (
    source TEXT NOT NULL, key TEXT NOT NULL, stage TEXT NOT NULL, path TEXT NOT NULL,
    error_type TEXT NOT NULL, message TEXT NOT NULL,
    PRIMARY KEY (source, key, stage, error_type, message));
"""


class IngestState:
    """The SQLite database at ``WORK/state/ingest.sqlite``."""

    def __init__(self, path: str | Path):
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(str(path), timeout=60)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=NORMAL")
        self.db.executescript(_SCHEMA)
        self.db.commit()

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> "IngestState":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def is_current(self, source: str, key: str, fingerprint: str, params_hash: str) -> bool:
        """True when this input was already processed, unchanged, with these parameters."""
        row = self.db.execute(
            "SELECT fingerprint, params_hash FROM inputs WHERE source=? AND key=?", (source, key)
        ).fetchone()
        return row is not None and row[0] == fingerprint and row[1] == params_hash

    def record(self, r: ItemResult) -> None:
        """Replace everything known about input ``(r.source, r.key)`` by ``r``, in one transaction."""
        with self.db:
            self.db.execute("DELETE FROM clouds WHERE source=? AND key=?", (r.source, r.key))
            self.db.execute("DELETE FROM failures WHERE source=? AND key=?", (r.source, r.key))
            self.db.execute(
                "INSERT OR REPLACE INTO inputs VALUES (?,?,?,?,?,?)",
                (r.source, r.key, r.fingerprint, r.params_hash, r.src_sha256, r.status),
            )
            self.db.executemany(
                "INSERT OR REPLACE INTO clouds VALUES (?,?,?,?)",
                [(row["sample_id"], r.source, r.key, json.dumps(row, sort_keys=True)) for row in r.rows],
            )
            self.db.executemany(
                "INSERT OR REPLACE INTO failures VALUES (?,?,?,?,?,?)",
                [(r.source, r.key, f["stage"], f["path"], f["error_type"], f["message"]) for f in r.failures],
            )

    def iter_cloud_rows(self) -> Iterator[dict]:
        """Manifest rows sorted by sample_id; for duplicated ids, the row of the smallest input key."""
        cur = self.db.execute(
            "SELECT row FROM (SELECT sample_id, row, ROW_NUMBER() OVER "
            "(PARTITION BY sample_id ORDER BY source, key) AS rn FROM clouds) WHERE rn = 1 ORDER BY sample_id"
        )
        for (row,) in cur:
            yield json.loads(row)

    def iter_failure_rows(self) -> Iterator[dict]:
        cur = self.db.execute(
            "SELECT path, source, stage, error_type, message FROM failures "
            "ORDER BY source, path, stage, error_type, message"
        )
        for path, source, stage, error_type, message in cur:
            yield {"path": path, "source": source, "stage": stage, "error_type": error_type, "message": message}

    def duplicate_count(self, source: str | None = None) -> int:
        q = "SELECT COUNT(*) - COUNT(DISTINCT sample_id) FROM clouds"
        args: tuple = ()
        if source:
            q += " WHERE source=?"
            args = (source,)
        return int(self.db.execute(q, args).fetchone()[0])

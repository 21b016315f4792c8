"""The render stage: every cloud in ``clouds.parquet`` -> five views -> WebDataset shards + manifests.

Plan (driver, deterministic):

1. Validation split by group: groups (ScanNet spaces, else the sample) ordered by sha256(group_id); whole
   groups join ``val`` in that order until it holds at least ``min(val, max(1, clouds // 10))`` clouds
   (so a tiny build keeps most clouds for training). Everything else is ``train``.
2. Within a split, samples are ordered by sha256(sample_id) — sources mix across shards — and cut into
   shards of ``shard_size``: ``{split}-{NNNNNN}.tar``.

Work (executor, one task per shard): read each cloud (its sha256 checked against the manifest), render
its views, encode PNGs, write the tar to a temporary name, rename it into place. A shard whose tar and
record (``WORK/state/render/<shard>.json``: spec hash, content hash, size, sha256) match is skipped, so a
killed render continues where it stopped and the result is byte-identical to an uninterrupted run.

Outputs: ``WORK/shards/{split}-NNNNNN.tar``, ``WORK/shards/{split}.wids.json``,
``WORK/manifests/shards.parquet``, ``WORK/manifests/splits.parquet``; per-sample failures (e.g. an empty
cloud) become failures rows (stage ``render``) and the sample is left out of its shard.
"""

from __future__ import annotations

import json
import logging
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from mov3d import SCHEMA_VERSION
from mov3d.errors import Mov3dError
from mov3d.executor import Executor, LocalExecutor, report_progress
from mov3d.store.atomic import atomic_write_bytes, clean_temporaries
from mov3d.store.failures import merge_failures, write_stage_failures
from mov3d.shards.members import META, depth_member, member_name, rgb_member
from mov3d.store.hashing import json_hash, sha256_bytes, sha256_text
from mov3d.store.layout import WorkDir
from mov3d.store.manifest import write_manifest

log = logging.getLogger(__name__)

RENDER_CODE_VERSION = 2  # 2: per-view hole_fraction in the sample JSON

SHARDS_SCHEMA = pa.schema([
    ("shard", pa.string()), ("split", pa.string()), ("samples", pa.int64()), ("bytes", pa.int64()),
    ("sha256", pa.string()), ("spec_hash", pa.string()), ("schema_version", pa.int32()),
])
SPLITS_SCHEMA = pa.schema([
    ("sample_id", pa.string()), ("split", pa.string()), ("shard", pa.string()), ("index", pa.int64()),
    ("schema_version", pa.int32()),
])


def _render_default(key: str, cast=None):
    """A field default read from base.toml's ``[render]`` table when a spec is made (never at import time)."""
    from mov3d.config import base_default

    return field(default_factory=lambda: (cast or (lambda v: v))(base_default(f"render.{key}")))


@dataclass(frozen=True)
class RenderSpec:
    """Everything that determines a shard's bytes besides its clouds. Every default is base.toml's ``[render]``
    value (``RenderSpec()`` == ``RenderSpec.from_recipe(load_recipe("base")["render"])``)."""

    views: tuple[str, ...] = _render_default("views", tuple)
    size: int = _render_default("size")
    radius: int = _render_default("radius")
    margin: float = _render_default("margin")
    background: tuple[int, int, int] = _render_default("background", tuple)
    png_level: int = _render_default("png_level")
    max_radius: int = _render_default("max_radius")  # > radius: density-following splats; <= radius: all at `radius`
    hole_target: float = _render_default("hole_target")

    @classmethod
    def from_recipe(cls, r: dict, views: tuple[str, ...] | None = None) -> "RenderSpec":
        """The spec of a recipe's ``[render]`` table (``views`` overrides its view names)."""
        from mov3d.render.cameras import parse_views

        return cls(views=tuple(views) if views else parse_views(r["views"]), size=int(r["size"]),
                   radius=int(r["radius"]), margin=float(r["margin"]),
                   background=tuple(int(v) for v in r["background"]), png_level=int(r["png_level"]),
                   max_radius=int(r["max_radius"]), hole_target=float(r["hole_target"]))

    def to_dict(self) -> dict:
        return {"views": list(self.views), "size": self.size, "radius": self.radius, "margin": self.margin,
                "background": list(self.background), "max_radius": self.max_radius, "hole_target": self.hole_target,
                "png": {"encoder": "opencv", "compression": self.png_level, "strategy": "rle", "filter": "up"}}

    @property
    def hash(self) -> str:
        doc = {"spec": self.to_dict(), "code": RENDER_CODE_VERSION, "schema": SCHEMA_VERSION}
        return json_hash(doc)


@dataclass(frozen=True)
class ShardTask:
    name: str  # e.g. train-000000
    split: str
    rows: list | None  # manifest rows of its samples, in shard order (filled in just before submission)
    clouds_dir: str
    shards_dir: str
    spec: RenderSpec
    content_hash: str
    indices: tuple = ()  # (shard number in the plan,): ShardPlan.rows reads the shard's rows back
    plan_path: str = ""  # the plan database: a task without rows reads them from it in the worker


@dataclass
class ShardResult:
    name: str
    split: str
    sample_ids: list
    bytes: int
    sha256: str
    failures: list
    spec_hash: str
    content_hash: str

    def record(self) -> dict:
        return dict(self.__dict__)


@dataclass
class RenderSummary:
    clouds: int = 0  # rendered in this run
    shards_written: int = 0
    shards_skipped: int = 0
    samples: Counter = field(default_factory=Counter)  # split -> samples in shards
    failures: Counter = field(default_factory=Counter)
    failure_examples: dict = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def n_failures(self) -> int:
        return sum(self.failures.values())


# ---------------------------------------------------------------------------------------------- planning


def assign_splits(sample_ids: list[str], group_ids: list[str], n_val: int) -> dict[str, str]:
    """sample_id -> "train"|"val": whole groups, in sha256(group_id) order, until val holds enough clouds."""
    total = len(sample_ids)
    target = min(n_val, max(1, total // 10)) if total >= 2 and n_val > 0 else 0
    members: dict[str, list[str]] = {}
    for s, g in zip(sample_ids, group_ids):
        members.setdefault(g or s, []).append(s)
    split = {s: "train" for s in sample_ids}
    count = 0
    for g in sorted(members, key=sha256_text):
        if count >= target:
            break
        for s in members[g]:
            split[s] = "val"
        count += len(members[g])
    return split


PLAN_BATCH = 512  # manifest rows read (and plan rows written) at a time: bounds the driver's memory


class ShardPlan:
    """The shard plan, held on disk (``WORK/state/render-plan.sqlite``, rebuilt by every run), never in memory.

    Built in bounded batches from ``clouds.parquet``: per cloud its manifest row (JSON), sha256(sample_id) and
    sha256(group_id or sample_id). Then (the same rule as ``assign_splits``) whole groups in sha256(group_id)
    order join ``val`` until it holds ``min(val, max(1, clouds // 10))`` clouds; each split is ordered by
    sha256(sample_id) and cut into shards of ``shard_size``. Only the task list (one entry per shard) is kept
    in memory; a shard's rows are read back by the worker that renders it (``plan_rows``).
    """

    def __init__(self, work: WorkDir, spec: RenderSpec, n_val: int, shard_size: int):
        import sqlite3

        if not work.clouds_manifest.exists():
            raise Mov3dError(f"no {work.clouds_manifest}: run `mov3d ingest ...` first (or pass --work)")
        if shard_size < 1:
            raise Mov3dError("--shard-size must be at least 1")
        work.state.mkdir(parents=True, exist_ok=True)
        self.path = work.state / "render-plan.sqlite"
        for suffix in ("", "-wal", "-shm", "-journal"):
            Path(str(self.path) + suffix).unlink(missing_ok=True)
        self.db = sqlite3.connect(str(self.path))
        self.db.execute("PRAGMA journal_mode=OFF")
        self.db.execute("PRAGMA synchronous=OFF")
        self.db.execute("PRAGMA cache_size=-1024")  # 1 MiB of page cache, whatever the build size
        self.db.execute("CREATE TABLE s (sh TEXT, gh TEXT, split TEXT DEFAULT 'train', shard INTEGER, "
                        "sample_id TEXT, sha TEXT, row TEXT)")
        total = 0
        pf = pq.ParquetFile(work.clouds_manifest)
        for batch in pf.iter_batches(batch_size=PLAN_BATCH):
            rows = batch.to_pylist()
            total += len(rows)
            self.db.executemany("INSERT INTO s (sh, gh, sample_id, sha, row) VALUES (?,?,?,?,?)", [
                (sha256_text(r["sample_id"]), sha256_text(r.get("group_id") or r["sample_id"]), r["sample_id"], r["cloud_sha256"],
                 json.dumps(r, sort_keys=True)) for r in rows])
        self.db.execute("CREATE INDEX s_gh ON s (gh)")
        target = min(n_val, max(1, total // 10)) if total >= 2 and n_val > 0 else 0
        count = 0
        val_groups = []
        for gh, n in self.db.execute("SELECT gh, COUNT(*) FROM s GROUP BY gh ORDER BY gh"):
            if count >= target:
                break
            val_groups.append((gh,))
            count += n
        self.db.executemany("UPDATE s SET split='val' WHERE gh=?", val_groups)
        self.db.execute("CREATE INDEX s_order ON s (split, sh)")
        self.tasks: list[ShardTask] = []
        self.sizes: list[int] = []  # clouds per shard, by shard number
        self._pending: list[tuple[int, int]] = []  # (shard number, rowid) not yet written
        shard_no = 0
        for split in ("train", "val"):
            cur = self.db.execute("SELECT rowid, sample_id, sha FROM s WHERE split=? ORDER BY sh", (split,))
            k = 0
            while True:
                chunk = cur.fetchmany(shard_size)
                if not chunk:
                    break
                content = sha256_text("\n".join(f"{sid}:{sha}" for _, sid, sha in chunk))
                self.tasks.append(ShardTask(f"{split}-{k:06d}", split, None, str(work.clouds), str(work.shards),
                                            spec, content, (shard_no,), str(self.path)))
                self.sizes.append(len(chunk))
                self._pending.extend((shard_no, rid) for rid, _, _ in chunk)
                if len(self._pending) >= PLAN_BATCH:
                    self._flush()
                k += 1
                shard_no += 1
        self._flush()
        self.db.execute("CREATE INDEX s_shard ON s (shard, sh)")
        self.db.commit()
        self.total = total

    def _flush(self) -> None:
        if self._pending:
            self.db.executemany("UPDATE s SET shard=? WHERE rowid=?", self._pending)
        self._pending = []

    def rows(self, task: ShardTask) -> list[dict]:
        """The manifest rows of one shard, in shard order."""
        return _shard_rows(self.db, task.indices[0])

    def close(self) -> None:
        self.db.close()
        self.path.unlink(missing_ok=True)


def _shard_rows(db, shard_no: int) -> list[dict]:
    return [json.loads(r) for (r,) in db.execute("SELECT row FROM s WHERE shard=? ORDER BY sh", (shard_no,))]


def plan_rows(task: ShardTask) -> list[dict]:
    """A task's rows: its own, else read (in the worker) from the plan database, read-only."""
    import sqlite3

    if task.rows is not None:
        return task.rows
    db = sqlite3.connect(f"file:{task.plan_path}?mode=ro", uri=True)
    try:
        return _shard_rows(db, task.indices[0])
    finally:
        db.close()


def plan_shards(work: WorkDir, spec: RenderSpec, n_val: int, shard_size: int) -> ShardPlan:
    """The shard plan (``ShardPlan``: ``.tasks`` without their rows, ``.rows(task)`` to fill one in)."""
    return ShardPlan(work, spec, n_val, shard_size)


# ---------------------------------------------------------------------------------------------- work


def _png(img: np.ndarray, level: int) -> bytes:
    import cv2

    params = [cv2.IMWRITE_PNG_COMPRESSION, level, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
              cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP]
    if img.ndim == 3:
        img = img[..., ::-1]  # RGB -> BGR for OpenCV
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img), params)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


class RenderFailure(Exception):
    def __init__(self, error_type: str, message: str):
        super().__init__(message)
        self.error_type, self.message = error_type, message


def load_checked_cloud(clouds_dir: Path, row: dict):
    """The row's cloud, verified against the manifest (sha256, finite, non-empty)."""
    from mov3d.store.clouds import read_cloud

    path = clouds_dir / row["cloud_path"]
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise RenderFailure("missing_file", f"cloud file {row['cloud_path']} is missing") from None
    if sha256_bytes(data) != row["cloud_sha256"]:
        raise RenderFailure("sha256_mismatch", f"cloud file {row['cloud_path']} does not match its manifest sha256")
    try:
        import io

        cloud = read_cloud(io.BytesIO(data))
    except Exception as e:
        raise RenderFailure("parse_error", f"unreadable cloud file: {type(e).__name__}: {e}") from None
    if len(cloud) == 0:
        raise RenderFailure("empty", "cloud has no points")
    if not np.isfinite(cloud.xyz).all():
        raise RenderFailure("invalid_value", "cloud has non-finite coordinates")
    return cloud


def sample_members(row: dict, split: str, cloud, spec: RenderSpec) -> list[tuple[str, bytes]]:
    """The tar members of one sample, in their fixed order."""
    from mov3d.render import render_views
    from mov3d.render.holes import hole_fraction

    out = render_views(cloud.xyz, cloud.rgb, views=spec.views, size=spec.size, radius=spec.radius,
                       margin=spec.margin, background=spec.background,
                       max_radius=spec.max_radius or None, hole_target=spec.hole_target)
    for cam, depth in zip(out.cameras, out.depth):
        cam["hole_fraction"] = round(hole_fraction(depth), 6)  # empty pixels inside the closed silhouette
    sid = row["sample_id"]
    meta = {"schema_version": SCHEMA_VERSION, "sample_id": sid, "split": split, "manifest": row,
            "render": {**spec.to_dict(), "spec_hash": spec.hash}, "views": out.cameras}
    members = [(member_name(sid, META), json.dumps(meta, sort_keys=True, separators=(",", ":")).encode())]
    for i, v in enumerate(spec.views):
        members.append((member_name(sid, rgb_member(v)), _png(out.rgb[i], spec.png_level)))
        members.append((member_name(sid, depth_member(v)), _png(out.depth[i], spec.png_level)))
    return members


def render_shard(task: ShardTask) -> ShardResult:
    """Render one shard (runs in a worker)."""
    from mov3d.shards.writer import TarShardWriter

    clouds_dir = Path(task.clouds_dir)
    failures, ids = [], []
    with TarShardWriter(Path(task.shards_dir) / f"{task.name}.tar") as w:
        for row in plan_rows(task):
            try:
                cloud = load_checked_cloud(clouds_dir, row)
                members = sample_members(row, task.split, cloud, task.spec)
            except RenderFailure as e:
                failures.append({"path": row["source_id"], "source": row["source"], "stage": "render",
                                 "error_type": e.error_type, "message": f"{row['sample_id']}: {e.message}"})
            except Exception as e:  # never lose the shard for one bad sample
                failures.append({"path": row["source_id"], "source": row["source"], "stage": "render",
                                 "error_type": "error", "message": f"{row['sample_id']}: {type(e).__name__}: {e}"})
            else:
                for name, data in members:
                    w.add(name, data)
                ids.append(row["sample_id"])
            report_progress(1)
        size, sha = w.close()
    return ShardResult(task.name, task.split, ids, size, sha, failures, task.spec.hash, task.content_hash)


# ---------------------------------------------------------------------------------------------- driver


def _record_path(work: WorkDir, name: str) -> Path:
    return work.state / "render" / f"{name}.json"


def _is_done(work: WorkDir, task: ShardTask) -> dict | None:
    rec_path = _record_path(work, task.name)
    tar = work.shards / f"{task.name}.tar"
    try:
        rec = json.loads(rec_path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None
    ok = (rec.get("spec_hash") == task.spec.hash and rec.get("content_hash") == task.content_hash
          and tar.exists() and tar.stat().st_size == rec.get("bytes"))
    return rec if ok else None


def run_render(work: WorkDir, spec: RenderSpec, n_val: int = 1000, shard_size: int = 1000,
               executor: Executor | None = None, progress=None) -> RenderSummary:
    """Render every cloud of ``work`` into shards (resumable, deterministic)."""
    t0 = time.perf_counter()
    executor = executor or LocalExecutor(1)
    summary = RenderSummary()
    plan = plan_shards(work, spec, n_val, shard_size)
    try:
        return _run_plan(work, plan, executor, progress, summary, t0)
    finally:
        plan.close()


def _run_plan(work: WorkDir, plan: ShardPlan, executor: Executor, progress, summary: RenderSummary,
              t0: float) -> RenderSummary:
    from mov3d.shards.writer import write_wids_index

    tasks = plan.tasks
    work.shards.mkdir(parents=True, exist_ok=True)
    clean_temporaries(work.shards)
    todo = []
    for t in tasks:
        if _is_done(work, t) is None:
            todo.append(t)
        else:
            summary.shards_skipped += 1
    n_todo = sum(plan.sizes[t.indices[0]] for t in todo)
    if progress is not None:
        progress.set_total(n_todo)
    log.info("render: %d shards planned, %d already done, %d clouds to render on %d worker(s)", len(tasks),
             summary.shards_skipped, n_todo, executor.workers)
    # tasks travel without rows: each worker reads its shard's rows from the plan database, so the driver
    # never holds more than the task list (one small entry per shard), whatever the shard size or the queue
    live = getattr(executor, "live_progress", True)
    on_progress = progress.update if progress is not None and live else None
    if isinstance(executor, LocalExecutor) and executor.workers > 1:
        executor = LocalExecutor(executor.workers, recycle_after=4)  # fresh workers keep their memory flat
    for res in executor.imap_unordered(render_shard, todo, on_progress=on_progress):
        if progress is not None and not live:
            progress.update(len(res.sample_ids) + len(res.failures))
        atomic_write_bytes(_record_path(work, res.name), json.dumps(res.record(), sort_keys=True).encode())
        summary.shards_written += 1
        summary.clouds += len(res.sample_ids)
    _remove_stale(work, {t.name for t in tasks})
    # manifests, in plan order, one shard record at a time (read back from WORK/state/render/)
    shard_rows, fail_rows = [], []
    plan.db.execute("CREATE TABLE splits (sample_id TEXT, split TEXT, shard TEXT, idx INTEGER)")
    for t in tasks:
        rec = _is_done(work, t)
        if rec is None:
            raise Mov3dError(f"shard {t.name} has no valid record after rendering")
        n = len(rec["sample_ids"])
        shard_rows.append({"shard": f"{t.name}.tar", "split": t.split, "samples": n,
                           "bytes": rec["bytes"], "sha256": rec["sha256"], "spec_hash": rec["spec_hash"]})
        plan.db.executemany("INSERT INTO splits VALUES (?,?,?,?)",
                            [(sid, t.split, f"{t.name}.tar", i) for i, sid in enumerate(rec["sample_ids"])])
        summary.samples[t.split] += n
        for f in rec["failures"]:
            fail_rows.append(f)
            summary.failures[f["error_type"]] += 1
            summary.failure_examples.setdefault(f["error_type"], f"{f['path']}: {f['message']}")
    write_manifest(work.manifests / "shards.parquet", shard_rows, SHARDS_SCHEMA)
    split_rows = ({"sample_id": a, "split": b, "shard": c, "index": d} for a, b, c, d in
                  plan.db.execute("SELECT sample_id, split, shard, idx FROM splits ORDER BY sample_id"))
    write_manifest(work.manifests / "splits.parquet", split_rows, SPLITS_SCHEMA)
    for split in ("train", "val"):
        listed = [{"url": r["shard"], "nsamples": r["samples"], "filesize": r["bytes"], "sha256": r["sha256"]}
                  for r in shard_rows if r["split"] == split and r["samples"] > 0]
        write_wids_index(work.shards / f"{split}.wids.json", split, listed)
    write_stage_failures(work, "render", fail_rows)
    merge_failures(work)
    summary.seconds = time.perf_counter() - t0
    return summary


def _remove_stale(work: WorkDir, keep: set[str]) -> None:
    """Shards (and their records) of an earlier plan that this plan no longer has."""
    for tar in work.shards.glob("*-*.tar"):
        if tar.stem not in keep:
            tar.unlink()
            _record_path(work, tar.stem).unlink(missing_ok=True)


def summary_lines(s: RenderSummary) -> list[str]:
    lines = [f"render: {s.clouds} clouds rendered into {s.shards_written} shards ({s.shards_skipped} shards already "
             f"done); train {s.samples['train']} / val {s.samples['val']} samples; {s.n_failures} failures "
             f"({s.seconds:.1f}s)"]
    for et, n in sorted(s.failures.items()):
        lines.append(f"  {n} × {et}  e.g. {s.failure_examples[et]}")
    return lines

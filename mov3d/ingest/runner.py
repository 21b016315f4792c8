"""The ingest loop shared by every source: discover -> skip what is current -> process on an executor ->
record in the state database -> write the manifests.

A source is a module with::

    NAME: str
    def discover(root: Path, params: dict) -> Iterator[tuple[str, str]]   # (relpath, fingerprint)
    def process(task: Task) -> ItemResult                                 # runs in a worker; may raise InputError
"""

from __future__ import annotations

import importlib
import logging
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from mov3d.errors import InputError, Mov3dError
from mov3d.executor import Executor, LocalExecutor
from mov3d.ingest.common import Task, failure, params_hash, split_warnings
from mov3d.progress import Progress
from mov3d.ingest.state import IngestState, ItemResult
from mov3d.store.atomic import clean_temporaries
from mov3d.store.layout import WorkDir
from mov3d.store.failures import merge_failures, write_stage_failures
from mov3d.store.manifest import CLOUDS_SCHEMA, write_manifest

log = logging.getLogger(__name__)

SOURCES = {
    "scannet": "mov3d.ingest.scannet",
    "toscene": "mov3d.ingest.toscene",
    "objaverse": "mov3d.ingest.objaverse",
}


def source_module(name: str):
    try:
        return importlib.import_module(SOURCES[name])
    except KeyError:
        raise Mov3dError(f"unknown source {name!r}; known: {', '.join(SOURCES)}") from None


@dataclass
class IngestSummary:
    source: str
    discovered: int = 0
    processed: int = 0  # inputs worked on in this run
    skipped: int = 0  # already current from an earlier run
    filtered: int = 0  # excluded by a filter (e.g. --license)
    clouds: int = 0  # clouds written in this run
    duplicates: int = 0  # inputs whose content another input already provides (whole store)
    failures: Counter = field(default_factory=Counter)  # error_type -> count (this run)
    failure_examples: dict = field(default_factory=dict)  # error_type -> "path: message"
    warnings: Counter = field(default_factory=Counter)  # warning kind -> clouds with it (this run)
    warning_examples: dict = field(default_factory=dict)  # kind -> "sample_id: message"
    manifest_rows: int = 0
    manifests_rewritten: bool = False
    seconds: float = 0.0

    @property
    def n_failures(self) -> int:
        return sum(self.failures.values())


def process_task(task: Task) -> ItemResult:
    """Run one input through its source, turning every error into failures rows (runs in a worker)."""
    mod = source_module(task.source)
    try:
        return mod.process(task)
    except InputError as e:
        err = failure(task, e.error_type, e.message)
    except MemoryError:
        err = failure(task, "out_of_memory", "ran out of memory while processing this input")
    except Exception as e:  # a bug or an unforeseen library error: still one row, never a crash
        last = traceback.extract_tb(e.__traceback__)[-1]
        err = failure(task, "error", f"{type(e).__name__}: {e} (at {Path(last.filename).name}:{last.lineno})")
    return ItemResult(task.source, task.relpath, task.fingerprint, task.params_hash, failures=[err],
                      status="failed")


def run_ingest(
    source: str,
    root: str | Path,
    work: WorkDir,
    params: dict,
    executor: Executor | None = None,
    limit: int | None = None,
    progress: Progress | None = None,
) -> IngestSummary:
    """Ingest every input of ``source`` under ``root`` into ``work``; returns what happened."""
    mod = source_module(source)
    root = Path(root).expanduser().resolve()
    if not root.is_dir():
        raise Mov3dError(f"{source} root {root} is not a folder")
    preflight = getattr(mod, "preflight", None)
    if preflight is not None:  # a question about the whole root (TO-Scene's variant) is one error, before any work
        preflight(root, params)
    executor = executor or LocalExecutor(1)
    progress = progress or Progress()
    t0 = time.perf_counter()
    summary = IngestSummary(source)
    phash = params_hash(source, params)
    work.clouds.mkdir(parents=True, exist_ok=True)
    clean_temporaries(work.clouds)

    with IngestState(work.ingest_db) as state:
        todo: list[tuple[str, str]] = []  # (relpath, fingerprint): Tasks are built lazily as they are submitted
        for relpath, fp in mod.discover(root, params):
            if limit is not None and summary.discovered >= limit:
                break
            summary.discovered += 1
            if state.is_current(source, relpath, fp, phash):
                summary.skipped += 1
                continue
            todo.append((relpath, fp))
        log.info("%s: %d inputs, %d already current, %d to process with %d worker(s)", source,
                 summary.discovered, summary.skipped, len(todo), executor.workers)
        progress.set_total(len(todo))
        root_s, clouds_s = str(root), str(work.clouds)
        tasks = (Task(source, root_s, relpath, fp, params, phash, clouds_s) for relpath, fp in todo)
        for result in executor.imap_unordered(process_task, tasks):
            state.record(result)
            summary.processed += 1
            summary.clouds += len(result.rows)
            if result.status == "filtered":
                summary.filtered += 1
            for row in result.rows:
                for kind, message in split_warnings(row.get("warnings")):
                    summary.warnings[kind] += 1
                    summary.warning_examples.setdefault(kind, f"{row['sample_id']}: {message}")
            for f in result.failures:
                summary.failures[f["error_type"]] += 1
                summary.failure_examples.setdefault(f["error_type"], f"{f['path']}: {f['message']}")
                log.info("%s failed (%s): %s", f["path"], f["error_type"], f["message"])
            progress.update(1)
            if summary.failures:
                progress.set_postfix_str(f"failures={summary.n_failures}")
        # every task has finished: a temporary left by a worker killed mid-write (and retried) is an orphan now
        clean_temporaries(work.clouds)
        summary.duplicates = state.duplicate_count(source)
        summary.manifest_rows, summary.manifests_rewritten = write_manifests(work, state)
    summary.seconds = time.perf_counter() - t0
    log.info("%s: %d processed, %d clouds, %d failures in %.1fs", source, summary.processed, summary.clouds,
             summary.n_failures, summary.seconds)
    return summary


def write_manifests(work: WorkDir, state: IngestState) -> tuple[int, bool]:
    """Derive clouds.parquet and failures.parquet from the state database (sorted, streamed)."""
    count = 0

    def rows():
        nonlocal count
        for row in state.iter_cloud_rows():
            count += 1
            yield row

    a = write_manifest(work.clouds_manifest, rows(), CLOUDS_SCHEMA)
    write_stage_failures(work, "ingest", state.iter_failure_rows())
    b = merge_failures(work)
    return count, a or b


def summary_lines(s: IngestSummary) -> list[str]:
    """A human summary of one ingest run (the CLI prints these)."""
    lines = [
        f"{s.source}: {s.discovered} inputs — {s.processed} processed, {s.skipped} already done, "
        f"{s.filtered} filtered out, {s.duplicates} duplicates; {s.clouds} clouds written; "
        f"{s.n_failures} failures; {sum(s.warnings.values())} warnings; {s.manifest_rows} clouds in the manifest "
        f"({s.seconds:.1f}s)"
    ]
    for etype, n in sorted(s.failures.items()):
        lines.append(f"  {n} × {etype}  e.g. {s.failure_examples[etype]}")
    for kind, n in sorted(s.warnings.items()):
        lines.append(f"  warning: {n} × {kind}  e.g. {s.warning_examples[kind]}")
    return lines


def report_lines(summaries: list[IngestSummary]) -> list[str]:
    """Every source's summary, then where the failures are listed (what ``mov3d ingest`` prints)."""
    n_fail = sum(s.n_failures for s in summaries)
    return ([line for s in summaries for line in summary_lines(s)]
            + ([f"{n_fail} failures are listed in manifests/failures.parquet"] if n_fail else []))


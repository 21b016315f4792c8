"""What every importer of recordings shares: one episode per recording, resumable, failures as rows, a summary.

An importer turns each recording it is given (a ROS bag: ``mov3d.demos.ros``) into one episode,
``format.episode_dir(OUT, task, N)``. ``import_each`` does the rest the same way for every importer:

- recordings are taken in natural order (``natural_key``: ``episode2`` before ``episode10``), duplicates once;
- a recording is known by its name and size (``recording_name``, ``recording_size``): an episode whose
  ``meta.json`` records the importer's ``source`` with that name and size is complete, and the recording is skipped;
  new ones take the next free episode numbers (``imported_episodes``);
- ``import_one(recording, folder, progress) -> Imported`` writes one episode (removing what a killed run left in
  ``folder``); a ``Mov3dError`` from it stops the run (the user must change an option; episodes written so far
  stay), any other exception makes the recording a row of ``OUT/failures.parquet`` (``failure_row``,
  ``FAILURES_SCHEMA``, stage ``import``), written after every run with earlier rows of recordings not given this time
  kept (``write_failures``);
- ``ImportSummary.lines()`` is what the command prints: per episode its frames and keyframes, what was skipped, the
  frames dropped by reason, the failures, the totals.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from mov3d.demos.format import episode_dir, episodes_dir
from mov3d.errors import InputError, Mov3dError

log = logging.getLogger(__name__)


def recording_name(recording: Path) -> str:
    """A recording's name: its file's or its folder's."""
    return Path(recording).name


def recording_size(recording: Path) -> int:
    """Bytes: the file's size, or the sum over a folder's files."""
    p = Path(recording)
    if p.is_dir():
        return sum(f.stat().st_size for f in sorted(p.rglob("*")) if f.is_file())
    return p.stat().st_size


def natural_key(path: Path) -> list:
    """Sort key of a path with its numbers as numbers: ``episode2`` before ``episode10`` (the order recordings are
    numbered in)."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(path))]


@dataclass
class Imported:
    """What ``import_one`` made of one recording."""

    frames: int  # usable frames
    keyframes: int
    dropped: dict = field(default_factory=dict)  # reason -> frames dropped for it
    note: str = ""  # appended to the episode's summary line (e.g. how the camera was placed)


@dataclass
class ImportSummary:
    """What ``import_each`` did; ``lines()`` is what an import command prints."""

    out: Path
    task: str
    source: str = ""
    imported: list = field(default_factory=list)  # (recording, episode number, frames, keyframes)
    skipped: list = field(default_factory=list)  # (recording, episode number): imported by an earlier run
    failures: list = field(default_factory=list)  # FAILURES_SCHEMA rows of recordings that do not import
    frames: int = 0  # usable frames over the imported recordings
    dropped: dict = field(default_factory=dict)  # reason -> frames dropped, summed over the imported recordings
    drop_labels: dict = field(default_factory=dict)  # reason -> what the summary calls it, in the order shown
    notes: dict = field(default_factory=dict)  # episode number -> note
    header: str = ""  # a first line: what was read (the LeRobot import: the camera, the pose, the gripper)

    @property
    def episodes(self) -> int:
        return len(self.imported)

    @property
    def keyframes(self) -> int:
        return sum(k for *_, k in self.imported)

    def lines(self) -> list[str]:
        """Per imported recording its episode, frames and keyframes; the recordings skipped as already imported;
        the dropped frames; the recordings that failed; the totals."""
        out = [self.header] if self.header else []
        out += [f"episode{n}: {rec}: {frames} frames, {keys} keyframes" + (f"; {self.notes[n]}" if self.notes.get(n)
                                                                          else "")
               for rec, n, frames, keys in self.imported]
        if self.skipped:
            out.append(f"{len(self.skipped)} already imported, skipped: "
                       + ", ".join(f"{rec} (episode{n})" for rec, n in self.skipped))
        if self.imported and self.drop_labels:
            out.append("dropped: " + ", ".join(f"{self.dropped.get(k, 0)} {label}"
                                               for k, label in self.drop_labels.items()))
        for f in self.failures:
            out.append(f"failed: {f['path']}: {f['error_type']}: {f['message']}")
        if self.failures:
            out.append(f"{len(self.failures)} recordings failed (rows in {Path(self.out) / 'failures.parquet'})")
        out.append(f"{self.episodes} episodes imported ({self.frames} frames, {self.keyframes} keyframes) into "
                   f"{episodes_dir(self.out, self.task)}")
        return out


def imported_episodes(out: Path, task: str, source: str) -> tuple[dict, int]:
    """({(recording name, size): episode number} of the complete episodes ``source`` imported, the next free episode
    number) of ``task`` under ``out``."""
    folder = episodes_dir(out, task)
    done, last = {}, -1
    for meta_path in sorted(folder.glob("episode*/meta.json")) if folder.exists() else []:
        digits = meta_path.parent.name[len("episode"):]
        if not digits.isdigit():
            continue
        last = max(last, int(digits))
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError):
            continue
        if meta.get("source") == source:
            done[(meta.get("recording_name"), meta.get("recording_size"))] = int(digits)
    return done, last + 1


def failure_row(recording: Path, source: str, e: BaseException) -> dict:
    """The failures row (``FAILURES_SCHEMA``) of a recording that does not import."""
    return {"path": str(recording), "source": source, "stage": "import",
            "error_type": e.error_type if isinstance(e, InputError) else type(e).__name__,
            "message": str(e) or type(e).__name__}


def write_failures(out: Path, rows: list, recordings: list, source: str) -> None:
    """``OUT/failures.parquet``: this run's rows, plus earlier rows of recordings not given this time."""
    from mov3d.store.manifest import FAILURES_SCHEMA, write_manifest

    path = Path(out) / "failures.parquet"
    if not rows and not path.exists():
        return
    given = {str(r) for r in recordings}
    kept = []
    if path.exists():
        import pyarrow.parquet as pq

        kept = [r for r in pq.read_table(path).to_pylist() if not (r["source"] == source and r["path"] in given)]
    merged = sorted(kept + rows, key=lambda r: tuple(str(r.get(k) or "") for k in ("source", "path", "stage",
                                                                                    "error_type", "message")))
    write_manifest(path, merged, FAILURES_SCHEMA)


class _Counted:
    """A progress reporter that also counts what it was told (so a recording's units can be topped up)."""

    def __init__(self, progress):
        self.progress, self.done = progress, 0

    def update(self, n: int = 1) -> None:
        self.done += n
        self.progress.update(n)


def import_each(recordings: list[Path], out: Path, task: str, source: str,
                import_one: Callable[[Path, Path, object], Imported], drop_labels: dict | None = None,
                units: Callable[[Path], int] | None = None, progress=None) -> ImportSummary:
    """Import each recording as one episode of ``task`` under ``out`` by ``import_one`` (module docstring).

    ``source``: the importer's name, recorded as ``meta.json``'s ``source`` by ``import_one`` and in failure rows.
    ``drop_labels``: reason -> label of ``Imported.dropped`` for the summary. ``units(recording)``: its size in the
    progress's unit (e.g. messages); ``progress``: ``set_total`` of all units, then ``update(k)`` — by
    ``import_one`` as it reads, topped up to the recording's units when it ends."""
    out = Path(out)
    recs = sorted(dict.fromkeys(Path(r) for r in recordings), key=natural_key)
    if not recs:
        raise Mov3dError("no recordings given")
    missing = [str(r) for r in recs if not r.exists()]
    if missing:
        raise Mov3dError(f"no such recording: {', '.join(missing)}")
    done, n = imported_episodes(out, task, source)
    s = ImportSummary(out=out, task=task, source=source, drop_labels=dict(drop_labels or {}))
    todo = []
    for r in recs:
        key = (recording_name(r), recording_size(r))
        if key in done:
            s.skipped.append((str(r), done[key]))
        else:
            todo.append(r)
    totals = {r: units(r) if units is not None else 0 for r in todo}
    if progress is not None:
        progress.set_total(sum(totals.values()))
    try:
        for r in todo:
            counted = None if progress is None else _Counted(progress)
            try:
                res = import_one(r, episode_dir(out, task, n), counted)
            except Mov3dError:
                raise  # the user must change an option: stop (the episodes written so far stay)
            except Exception as e:  # noqa: BLE001 - a bad recording never stops the others
                log.warning("%s not imported: %s: %s", r, type(e).__name__, e)
                s.failures.append(failure_row(r, source, e))
                continue
            finally:
                if counted is not None and totals[r] > counted.done:
                    progress.update(totals[r] - counted.done)
            s.imported.append((str(r), n, res.frames, res.keyframes))
            s.frames += res.frames
            for k, v in res.dropped.items():
                s.dropped[k] = s.dropped.get(k, 0) + int(v)
            if res.note:
                s.notes[n] = res.note
            n += 1
    finally:
        write_failures(out, s.failures, recs, source)
    return s

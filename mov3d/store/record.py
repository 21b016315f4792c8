"""What built a work directory (or a training run), so a rerun does the same thing.

``WORK/build.json`` holds the recipe a build was made with and, per stage, the recipe keys that decide its
outputs (dotted, e.g. ``render.shard_size``)::

    {"recipe": "demo",
     "stages": {"render": {"render.views": [...], "render.size": 224, "render.shard_size": 16, ...},
                "ingest.toscene": {"sources.toscene.variant": "auto", ...}}}

A training run folder holds the same kind of record in ``RUN/params.json`` (stage ``pretrain`` or
``finetune``: the resolved recipe, flattened, and its inputs).

Rules (``check_and_record``):

* no record for the stage yet: record what this run uses;
* same parameters: nothing to refuse (the stage itself then skips what is current: a no-op on a finished
  build);
* different parameters on a stage that has outputs: refuse with the keys that differ, unless ``rebuild``
  (the CLI's ``--rebuild``), which records the new parameters and lets the stage redo its outputs.

Commands run with no options take the recorded values as their defaults (``recorded_defaults``), so a
stage rerun as typed is always "same parameters".
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mov3d.errors import Mov3dError
from mov3d.store.atomic import atomic_write_bytes

BUILD_RECORD = "build.json"
RUN_RECORD = "params.json"


class ParamsChanged(Mov3dError):
    """A stage rerun with parameters that differ from the ones its outputs were made with."""


def read_record(path: Path) -> dict:
    """The record at ``path`` (``{}`` when there is none, or it is unreadable)."""
    try:
        doc = json.loads(Path(path).read_text())
    except (FileNotFoundError, NotADirectoryError, json.JSONDecodeError):
        return {}
    return doc if isinstance(doc, dict) else {}


def write_record(path: Path, doc: dict) -> None:
    atomic_write_bytes(Path(path), (json.dumps(doc, indent=1, sort_keys=True, default=str) + "\n").encode())


def build_record_path(work) -> Path:
    return Path(work.root) / BUILD_RECORD


def work_recipe(work) -> str | None:
    """The recipe the work directory was built with, if it remembers one."""
    return read_record(build_record_path(work)).get("recipe")


def flatten(recipe: dict, sections: tuple[str, ...], skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """``{"render": {"size": 224}}`` -> ``{"render.size": 224}`` for the given top-level sections."""
    out: dict[str, Any] = {}

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, dict):
            for k in sorted(value):
                walk(f"{prefix}.{k}", value[k])
        elif prefix not in skip:
            out[prefix] = value

    for s in sections:
        if "." in s:
            head, _, rest = s.partition(".")
            cur: Any = recipe.get(head, {})
            for part in rest.split("."):
                cur = cur.get(part, {}) if isinstance(cur, dict) else {}
            walk(s, cur)
        else:
            walk(s, recipe.get(s, {}))
    return out


def differences(old: dict, new: dict) -> list[str]:
    """``key: old -> new`` for every key whose value differs."""
    keys = sorted(set(old) | set(new))
    return [f"{k}: {_show(old.get(k))} -> {_show(new.get(k))}" for k in keys if old.get(k) != new.get(k)]


def _show(v: Any) -> str:
    if v is None:
        return "(unset)"
    if isinstance(v, list):
        return ",".join(map(str, v))
    return str(v)


def check_and_record(path: Path, stage: str, params: dict, *, has_outputs: bool, rebuild: bool,
                     what: str, recipe: str | None = None, extra: dict | None = None, dry: bool = False,
                     more: str = "", neutral: frozenset = frozenset()) -> bool:
    """Refuse ``params`` that differ from the recorded ones of ``stage`` when ``has_outputs`` (unless
    ``rebuild``); record them otherwise. Returns True when the parameters changed (a rebuild).

    Keys in ``neutral`` change how a stage runs, not what it makes (how often a run saves a checkpoint): a new
    value is recorded, never refused, and is not a change.

    ``what`` names the outputs in the message (``the shards in WORK``); ``recipe`` is recorded as the
    record's recipe when it has none yet; ``extra`` top-level keys are stored beside the stages; ``dry``:
    check only, write nothing; ``more`` ends the refusal (another way out).
    """
    doc = read_record(path)
    old = doc.get("stages", {}).get(stage)
    if old is not None:  # a key added to mov3d after the record was made, at base.toml's default: nothing changed
        old = {**{k: v for k, v in params.items() if k not in old and _is_base_default(k, v)}, **old}
    changed = old is not None and _without(old, neutral) != _without(params, neutral)
    if changed and has_outputs and not rebuild:
        diff = differences(_without(old, neutral), _without(params, neutral))
        shown = "; ".join(diff[:6]) + (f"; and {len(diff) - 6} more" if len(diff) > 6 else "")
        raise ParamsChanged(
            f"{what}: made with other {stage} parameters ({shown}). Rerun without these options to keep them, "
            f"or pass --rebuild to redo {stage} with the new ones{more}")
    if dry:
        return changed
    doc.setdefault("stages", {})[stage] = params
    if recipe and not doc.get("recipe"):
        doc["recipe"] = recipe
    for k, v in (extra or {}).items():
        doc[k] = v
    if old != params or not Path(path).exists():
        write_record(path, doc)
    return changed


def _without(params: dict, keys: frozenset) -> dict:
    return {k: v for k, v in params.items() if k not in keys}


def _is_base_default(key: str, value: Any) -> bool:
    """Whether dotted ``key`` is a recipe key whose base.toml default is ``value``."""
    from mov3d.config import base_default
    from mov3d.errors import ConfigError

    try:
        return base_default(key) == value
    except ConfigError:
        return False


def recorded_defaults(path: Path, stage: str) -> dict:
    """The recorded dotted keys of ``stage`` (the defaults of a rerun with no options), or ``{}``."""
    return dict(read_record(path).get("stages", {}).get(stage) or {})


# ------------------------------------------------------------------------------------------ training runs


def latest_run(runs_dir: Path, stage: str, marker: str) -> Path | None:
    """The most recent run folder under ``runs_dir`` of ``stage`` (by its record) holding ``marker``
    (``policy.pt``), newest ``marker`` first; folders without a record count when they hold the marker."""
    found = []
    for d in Path(runs_dir).glob("*/"):
        m = d / marker
        if not m.exists():
            continue
        rec = read_record(d / RUN_RECORD)
        if rec and rec.get("stage") != stage:
            continue
        found.append((m.stat().st_mtime_ns, d.name, d))
    return max(found)[2] if found else None

"""Training run folders: which recipe a work directory trains with, where its run goes, and what a rerun does.

``resolve_pretrain`` / ``resolve_finetune`` turn the options of ``mov3d train pretrain`` / ``finetune`` into a
run to make (the recipe, its inputs, the run folder ``WORK/runs/pretrain-<recipe>`` or
``WORK/runs/finetune-<encoder kind>``, whether it resumes); the command then calls the trainer.

``RUN/params.json`` (mov3d.store.record) records the stage (``pretrain`` / ``finetune``), the recipe and the
parameters a run was started with (its recipe sections, flattened, and its inputs). ``prepare_run`` decides:

* no checkpoint yet: a fresh run;
* a checkpoint and the same parameters: continue it (a finished run is a no-op) — rerunning the command
  as typed never needs ``--resume``;
* a checkpoint and other parameters: refused, naming the keys, unless ``rebuild`` (the run folder is
  removed and the run starts again); ``ckpt_every`` is not such a parameter (``RESULT_NEUTRAL``): a run resumes
  with another checkpoint interval, which is recorded;
* a checkpoint and no record (a run made before records existed): ``--resume`` continues it, as before.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from mov3d.errors import Mov3dError
from mov3d.store.record import RUN_RECORD, check_and_record, flatten, read_record, work_recipe, write_record
from mov3d.train.checkpoint import CHECKPOINT, OLD_CHECKPOINT

_NEW_RUN = " (from step 0), or --out for a new run"
SECTIONS = {"pretrain": ("model", "loss", "pretrain"), "finetune": ("policy", "finetune")}

log = logging.getLogger(__name__)


def stage_recipe(work, key: str, default: str) -> str:
    """The recipe a training stage uses in ``work`` without ``--config``: ``build.<key>`` of the recipe the
    work directory was built with (the demo's: pretrain_tiny, finetune_tiny), else ``default``."""
    from mov3d.config import load_recipe

    name = work_recipe(work)
    if name:
        try:
            return str(load_recipe(name)["build"][key])
        except Mov3dError:  # a recipe file that moved away since: fall back
            pass
    return default


def run_params(stage: str, recipe: dict, inputs: dict) -> dict:
    """The dotted parameters of a run: its recipe sections plus ``inputs.<name>`` (shards, demos, encoder)."""
    params = flatten(recipe, SECTIONS[stage])
    params.update({f"inputs.{k}": str(v) for k, v in inputs.items()})
    return params


#: what a run may change when it resumes: how often it saves a checkpoint does not change what it computes (a resumed
#: run is bit-identical to an uninterrupted one: tests/test_pretrain.py, tests/test_policy_experiment.py)
RESULT_NEUTRAL = frozenset({"pretrain.ckpt_every", "finetune.ckpt_every"})

#: where a run (of either stage) keeps its last checkpoint: safetensors, or mov3d's older .pt (refused on resume)
CHECKPOINTS = (CHECKPOINT, OLD_CHECKPOINT)


def prepare_run(run: Path, stage: str, recipe: dict, inputs: dict, resume: bool = False,
                rebuild: bool = False) -> bool:
    """Check and record ``run``'s parameters (see the module docstring); returns whether to resume."""
    run = Path(run)
    rec_path = run / RUN_RECORD
    params = run_params(stage, recipe, inputs)
    had_ckpt = any((run / c).exists() for c in CHECKPOINTS)
    if had_ckpt and not read_record(rec_path) and not (resume or rebuild):
        raise Mov3dError(f"{run} already holds a run: pass --resume to continue it, --rebuild to start it again, "
                         f"or --out for a new one")
    # under torchrun every rank checks (and refuses alike); rank 0 alone removes and records
    main = os.environ.get("RANK", "0") == "0"
    if had_ckpt and rebuild and main:
        shutil.rmtree(run)
    if main and had_ckpt and not rebuild:  # a rebuild removed the run and its record above
        adopt_moved_inputs(rec_path, stage, params)
    if main:
        check_and_record(rec_path, stage, params, has_outputs=had_ckpt, rebuild=rebuild, what=f"the run in {run}",
                         recipe=recipe.get("recipe", {}).get("name"), extra={"stage": stage}, more=_NEW_RUN,
                         neutral=RESULT_NEUTRAL)
    else:
        check_and_record(rec_path, stage, params, has_outputs=had_ckpt, rebuild=rebuild, what=f"the run in {run}",
                         dry=True, more=_NEW_RUN, neutral=RESULT_NEUTRAL)
    return had_ckpt and not rebuild


def adopt_moved_inputs(rec_path: Path, stage: str, params: dict) -> None:
    """A run recorded in another checkout (a clone elsewhere, a worktree) resumes here: an ``inputs.*`` path whose
    record is ``OTHER/<p>`` where this one is ``HERE/<p>`` — the same path below both checkouts, ``p`` this one's
    path relative to the working directory — is the same input moved, unless both exist as files with other
    bytes; it is rewritten to this checkout's path in ``rec_path`` (logged), so the parameter check compares what
    the run computes, not where its clone lies."""
    doc = read_record(rec_path)
    old = doc.get("stages", {}).get(stage)
    if not old:
        return
    moved = {}
    for key, new in params.items():
        was = old.get(key)
        if not key.startswith("inputs.") or not isinstance(was, str) or was == new or not os.path.isabs(was):
            continue
        try:
            rel = Path(new).resolve().relative_to(Path.cwd().resolve())
        except ValueError:
            continue
        if not was.endswith(os.sep + str(rel)):
            continue
        if Path(was).is_file() and Path(new).is_file() and not _same_bytes(Path(was), Path(new)):
            continue
        moved[key] = new
        log.info("%s: %s was recorded as %s, the same path in another checkout: continuing with %s",
                 rec_path.parent, key, was, new)
    if moved:
        doc["stages"][stage] = {**old, **moved}
        write_record(rec_path, doc)


def _same_bytes(a: Path, b: Path) -> bool:
    from mov3d.store.hashing import sha256_file

    return a.stat().st_size == b.stat().st_size and sha256_file(a) == sha256_file(b)


@dataclass(frozen=True)
class PretrainRun:
    """What ``mov3d train pretrain`` runs: ``run_pretrain(shards, run, recipe, resume=resume, ...)``."""

    recipe: dict
    shards: str  # a folder written by ``mov3d render`` or a shard URL pattern
    run: Path
    resume: bool


@dataclass(frozen=True)
class FinetuneRun:
    """What ``mov3d train finetune`` runs: ``run_finetune(demos, run, recipe, encoder, resume=resume, ...)``;
    ``complete``: the run already wrote its policy after ``total_steps`` steps (nothing to do)."""

    recipe: dict
    demos: Path
    run: Path
    resume: bool
    total_steps: int
    complete: bool

    def complete_lines(self) -> list[str]:
        """What ``mov3d train finetune`` prints for a run that is already complete."""
        return [f"finetune: the run is complete ({self.total_steps} steps); nothing to do",
                f"policy: {self.run / 'policy.safetensors'} (+ policy.json)"]


def pretrain_run_dir(work, recipe_name: str) -> Path:
    """``WORK/runs/pretrain-<recipe>``: a recipe name or .toml path without its ``pretrain_`` prefix."""
    return Path(work.root) / "runs" / f"pretrain-{Path(recipe_name).stem.removeprefix('pretrain_')}"


def encoder_tag(encoder: str) -> str:
    """The kind of a finetune's ``--encoder`` (``EncoderSpec.tag``): ``none``, ``scratch`` (also the scratch of an encoder)
    or ``pretrained``."""
    from mov3d.policy.encoder_spec import EncoderSpec

    return EncoderSpec.parse(encoder).tag


def finetune_run_dir(work, encoder: str) -> Path:
    """``WORK/runs/finetune-<encoder kind>`` (``encoder_tag``)."""
    return Path(work.root) / "runs" / f"finetune-{encoder_tag(encoder)}"


def resolve_pretrain(work, config: str | None, shards: str | None, out: Path | None, sets: list[str] | None,
                     resume: bool = False, rebuild: bool = False) -> PretrainRun:
    """The run of ``mov3d train pretrain``: the recipe (``config``, else the work directory's
    ``build.pretrain_recipe``, else pretrain_geolink; ``--set`` overrides), the shards (``shards``, else
    WORK/shards, which must exist), the run folder (``out``, else ``pretrain_run_dir``), and whether it
    resumes (``prepare_run``: the run's parameters are checked and recorded here)."""
    from mov3d.config import load_recipe

    name = config or stage_recipe(work, "pretrain_recipe", "pretrain_geolink")
    recipe = load_recipe(name, list(sets or []))
    shard_spec = shards or str(work.shards)
    if not shards and not work.shards.exists():
        raise Mov3dError(f"no shards at {work.shards}: run `mov3d render` first, or pass --shards")
    run = Path(out) if out else pretrain_run_dir(work, name)
    inputs = {"shards": Path(shard_spec).resolve() if Path(shard_spec).is_dir() else shard_spec}
    resume = prepare_run(run, "pretrain", recipe, inputs, resume=resume, rebuild=rebuild)
    return PretrainRun(recipe, shard_spec, run, resume)


def resolve_finetune(work, config: str | None, demos: Path | None, encoder: str, out: Path | None,
                     sets: list[str] | None, resume: bool = False, rebuild: bool = False,
                     max_steps: int | None = None) -> FinetuneRun:
    """The run of ``mov3d train finetune``: the recipe (``config``, else the work directory's
    ``build.finetune_recipe``, else finetune_metaworld; ``--set`` overrides), the demonstrations (``demos``, else
    WORK/demos, which must exist), the run folder (``out``, else ``finetune_run_dir``), whether it resumes
    (``prepare_run``) and whether it is already complete at ``min(finetune.steps, max_steps)`` steps."""
    from mov3d.config import load_recipe

    if demos is None:
        demos = Path(work.root) / "demos"
        if not demos.is_dir():
            raise Mov3dError(f"no demonstrations at {demos}: run `mov3d demos generate` (it writes there), "
                             f"or pass --demos DIR")
    recipe = load_recipe(config or stage_recipe(work, "finetune_recipe", default_finetune_recipe(demos)),
                         list(sets or []))
    tag = encoder_tag(encoder)
    run = Path(out) if out else finetune_run_dir(work, encoder)
    inputs = {"demos": Path(demos).resolve(), "encoder": Path(encoder).resolve() if tag == "pretrained" else encoder}
    resume = prepare_run(run, "finetune", recipe, inputs, resume=resume, rebuild=rebuild)
    total = min(int(recipe["finetune"]["steps"]), int(max_steps or recipe["finetune"]["steps"]))
    return FinetuneRun(recipe, Path(demos), run, resume, total, resume and finetune_complete(run, total))


#: the finetuning recipe of each simulator's demonstrations, when neither --config nor the work dir names one
SIM_FINETUNE_RECIPES = {"robosuite": "finetune_robosuite", "metaworld": "finetune_metaworld"}


def default_finetune_recipe(demos: Path) -> str:
    """The recipe ``train finetune`` takes for ``demos`` without ``--config``: their simulator's
    (``SIM_FINETUNE_RECIPES``, from the episodes' ``meta.json``), else finetune_metaworld."""
    from mov3d.demos.format import demos_sim

    sim = demos_sim(Path(demos)) if Path(demos).is_dir() else None
    name = SIM_FINETUNE_RECIPES.get(sim or "metaworld", "finetune_metaworld")
    if sim and sim != "metaworld":
        log.info("demonstrations generated in %s: the recipe %s (--config to choose another)", sim, name)
    return name


def finetune_complete(run: Path, total_steps: int) -> bool:
    """Whether a finetune run already wrote its policy after ``total_steps`` steps."""
    from mov3d.policy.io import META

    try:
        steps = json.loads((Path(run) / "metrics.json").read_text()).get("steps", 0)
    except (FileNotFoundError, json.JSONDecodeError):
        return False
    return (Path(run) / META).exists() and int(steps) >= int(total_steps)

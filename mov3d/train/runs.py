"""Training run folders: which recipe a work directory trains with, and what a rerun does with its run.

``RUN/params.json`` (mov3d.store.record) records the stage (``pretrain`` / ``finetune``), the recipe and the
parameters a run was started with (its recipe sections, flattened, and its inputs). ``prepare_run`` decides:

* no checkpoint yet: a fresh run;
* a checkpoint and the same parameters: continue it (a finished run is a no-op) — rerunning the command
  as typed never needs ``--resume``;
* a checkpoint and other parameters: refused, naming the keys, unless ``rebuild`` (the run folder is
  removed and the run starts again);
* a checkpoint and no record (a run made before records existed): ``--resume`` continues it, as before.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from mov3d.errors import Mov3dError
from mov3d.store.record import RUN_RECORD, check_and_record, flatten, latest_run, read_record, work_recipe

_NEW_RUN = " (from step 0), or --out for a new run"
SECTIONS = {"pretrain": ("model", "loss", "pretrain"), "finetune": ("policy", "finetune")}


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


def _checkpoints(stage: str) -> tuple[Path, ...]:
    """Where a run of ``stage`` keeps its last checkpoint (a finetune run: safetensors, or the older .pt)."""
    if stage == "finetune":
        from mov3d.policy.io import CHECKPOINT, OLD_CHECKPOINT

        return (Path(CHECKPOINT), Path(OLD_CHECKPOINT))
    return (Path("checkpoints") / "last.pt",)


def prepare_run(run: Path, stage: str, recipe: dict, inputs: dict, resume: bool = False,
                rebuild: bool = False) -> bool:
    """Check and record ``run``'s parameters (see the module docstring); returns whether to resume."""
    run = Path(run)
    rec_path = run / RUN_RECORD
    params = run_params(stage, recipe, inputs)
    had_ckpt = any((run / c).exists() for c in _checkpoints(stage))
    if had_ckpt and not read_record(rec_path) and not (resume or rebuild):
        raise Mov3dError(f"{run} already holds a run: pass --resume to continue it, --rebuild to start it again, "
                         f"or --out for a new one")
    # under torchrun every rank checks (and refuses alike); rank 0 alone removes and records
    main = os.environ.get("RANK", "0") == "0"
    if had_ckpt and rebuild and main:
        shutil.rmtree(run)
    if main:
        check_and_record(rec_path, stage, params, has_outputs=had_ckpt, rebuild=rebuild, what=f"the run in {run}",
                         recipe=recipe.get("recipe", {}).get("name"), extra={"stage": stage}, more=_NEW_RUN)
    else:
        check_and_record(rec_path, stage, params, has_outputs=had_ckpt, rebuild=rebuild, what=f"the run in {run}",
                         dry=True, more=_NEW_RUN)
    return had_ckpt and not rebuild


def finetune_complete(run: Path, total_steps: int) -> bool:
    """Whether a finetune run already wrote its policy after ``total_steps`` steps."""
    from mov3d.policy.io import META

    try:
        steps = json.loads((Path(run) / "metrics.json").read_text()).get("steps", 0)
    except (FileNotFoundError, json.JSONDecodeError):
        return False
    return (Path(run) / META).exists() and int(steps) >= int(total_steps)


def latest_finetune_run(work) -> Path | None:
    """The newest finetune run (by its policy.json) under ``WORK/runs``."""
    from mov3d.policy.io import META

    return latest_run(Path(work.root) / "runs", "finetune", META)


def run_tasks(run: Path) -> list[str]:
    """The tasks a finetune run (its folder or its policy.pt) was trained on (its metrics.json), or ``[]``."""
    run = Path(run)
    run = run.parent if run.suffix == ".pt" else run
    try:
        return list(json.loads((run / "metrics.json").read_text()).get("tasks", []))
    except (FileNotFoundError, NotADirectoryError, json.JSONDecodeError):
        return []

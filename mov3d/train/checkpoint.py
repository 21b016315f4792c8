"""Training checkpoints, one format for every trainer: safetensors for tensors, JSON for everything else.

Nothing here unpickles: a checkpoint cannot run code when it is loaded.

    RUN/checkpoints/last.safetensors    model weights ("model/<name>") and optimiser tensors
                                        ("optim/<param index>/<key>"); the file's metadata "mov3d" is JSON:
                                        kind (which trainer), step, the optimiser's param groups and scalar
                                        state ("optim_scalars": {param index: {key: value}}), and the
                                        trainer's own extras (pretraining: world size, recipe)

One file, written atomically (a kill leaves the previous checkpoint). ``write_checkpoint`` and
``read_checkpoint`` are the pair every trainer uses; a run that still holds mov3d's old checkpoint
(``checkpoints/last.pt``, a torch pickle) is refused on resume with one message saying how to start again.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from mov3d.errors import Mov3dError
from mov3d.store.atomic import atomic_write_bytes

CHECKPOINT = Path("checkpoints") / "last.safetensors"
OLD_CHECKPOINT = Path("checkpoints") / "last.pt"
META_KEY = "mov3d"


def write_checkpoint(run: Path, model: torch.nn.Module, opt: torch.optim.Optimizer, step: int, kind: str,
                     extra: dict | None = None) -> Path:
    """``run/checkpoints/last.safetensors``: model + optimiser tensors, with kind, step, param groups, the
    optimiser's scalar state and ``extra`` as JSON metadata. Returns its path."""
    from safetensors.torch import save as st_save

    tensors = {f"model/{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    osd = opt.state_dict()
    scalars: dict = {}
    for idx, st in osd["state"].items():
        for key, val in st.items():
            if torch.is_tensor(val):
                tensors[f"optim/{idx}/{key}"] = val.detach().cpu().contiguous()
            else:
                scalars.setdefault(str(idx), {})[key] = val
    doc = {"kind": kind, "step": int(step), "param_groups": osd["param_groups"], "optim_scalars": scalars,
           **(extra or {})}
    path = Path(run) / CHECKPOINT
    atomic_write_bytes(path, st_save(tensors, metadata={META_KEY: json.dumps(doc, default=str)}))
    return path


def read_state(run: Path) -> tuple[dict, dict, dict]:
    """(model state dict, optimiser state dict, JSON metadata) of ``run``'s checkpoint, tensors on the CPU;
    refuses a missing checkpoint and the old format."""
    from safetensors import safe_open

    run = Path(run)
    path = run / CHECKPOINT
    if not path.exists():
        if (run / OLD_CHECKPOINT).exists():
            raise Mov3dError(f"--resume: {run / OLD_CHECKPOINT} is a checkpoint in mov3d's old format (a pickle, "
                             f"which mov3d no longer loads): start the run again with --rebuild, or a new one "
                             f"with another --out")
        raise Mov3dError(f"--resume: no checkpoint at {path}")
    with safe_open(str(path), framework="pt") as f:
        doc = json.loads(f.metadata()[META_KEY])
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    model_state = {k[len("model/"):]: v for k, v in tensors.items() if k.startswith("model/")}
    state: dict = {int(i): dict(s) for i, s in doc["optim_scalars"].items()}
    for k, v in tensors.items():
        if k.startswith("optim/"):
            _, idx, key = k.split("/", 2)
            state.setdefault(int(idx), {})[key] = v
    return model_state, {"state": state, "param_groups": doc["param_groups"]}, doc


def read_checkpoint(run: Path, model: torch.nn.Module, opt: torch.optim.Optimizer, kind: str) -> dict:
    """Restore ``model`` and ``opt`` from ``run``'s checkpoint (written by the trainer ``kind``); returns its JSON
    metadata (``step``, the trainer's extras)."""
    model_state, opt_state, doc = read_state(run)
    if doc.get("kind") != kind:
        raise Mov3dError(f"--resume: {Path(run) / CHECKPOINT} is a {doc.get('kind')!r} checkpoint, not a {kind!r} "
                         f"one: --out names another trainer's run")
    model.load_state_dict(model_state, strict=True)
    opt.load_state_dict(opt_state)
    return doc

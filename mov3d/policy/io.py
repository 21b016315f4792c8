"""A trained policy and its training checkpoints on disk: safetensors for tensors, JSON for everything else.

Nothing here unpickles: a policy or checkpoint file cannot run code when it is loaded.

    RUN/policy.safetensors              every weight of the policy (its GeoLink encoder included)
    RUN/policy.json                     kind, schema version, PolicyConfig, the encoder's config and provenance,
                                        the resolved recipe, the demonstrations (folder, [seed, episode seed]
                                        of every episode: the layouts the policy has seen)
    RUN/checkpoints/last.safetensors    model weights ("model/<name>") and optimiser tensors
                                        ("optim/<param index>/<key>"), with the step, the optimiser's
                                        param groups and scalar state as JSON in the file's metadata
                                        (one file, written atomically: a kill leaves the previous checkpoint)

``load_policy`` refuses the old format (``policy.pt``, a pickle) with a message saying how to get a new one.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from mov3d import SCHEMA_VERSION
from mov3d.errors import Mov3dError
from mov3d.policy.rvt import MultiviewPolicy, PolicyConfig
from mov3d.store.atomic import atomic_write_bytes

POLICY_KIND = "mov3d-policy"
CHECKPOINT_KIND = "mov3d-policy-checkpoint"
WEIGHTS, META = "policy.safetensors", "policy.json"
CHECKPOINT = Path("checkpoints") / "last.safetensors"
OLD_POLICY, OLD_CHECKPOINT = "policy.pt", Path("checkpoints") / "last.pt"


def _tensors(state: dict) -> dict:
    return {k: v.detach().cpu().contiguous() for k, v in state.items()}


def save_policy(run: Path, model: MultiviewPolicy, enc_info: dict, recipe: dict, demos: dict | None = None) -> Path:
    """Write ``run/policy.safetensors`` and ``run/policy.json``; returns the weights' path."""
    from safetensors.torch import save as st_save

    run = Path(run)
    doc = {"kind": POLICY_KIND, "schema_version": SCHEMA_VERSION, "config": model.cfg.to_dict(), "encoder": enc_info,
           "encoder_config": model.encoder.cfg.to_dict() if model.encoder is not None else None,
           "recipe": recipe, "demos": demos or {}}
    atomic_write_bytes(run / META, (json.dumps(doc, indent=2, sort_keys=True, default=str) + "\n").encode())
    atomic_write_bytes(run / WEIGHTS, st_save(_tensors(model.state_dict()), metadata={"format": POLICY_KIND}))
    return run / WEIGHTS


def policy_paths(path: Path) -> tuple[Path, Path]:
    """(weights, json) of a run folder or its ``policy.safetensors``; the old format is refused."""
    path = Path(path)
    run = path if path.is_dir() else path.parent
    if path.suffix == ".pt" or (path.is_dir() and (run / OLD_POLICY).exists() and not (run / WEIGHTS).exists()):
        raise Mov3dError(f"{run} holds a policy in mov3d's old format ({OLD_POLICY}, a pickle; mov3d no longer loads "
                         f"pickles, which can run code): retrain it with `mov3d train finetune --out {run}-new`, "
                         f"which writes {WEIGHTS} + {META}")
    weights = run / WEIGHTS
    if not weights.exists() or not (run / META).exists():
        raise Mov3dError(f"no policy at {run} (expected {WEIGHTS} and {META}): run `mov3d train finetune` first")
    return weights, run / META


def load_policy(path: Path) -> MultiviewPolicy:
    """A trained policy (the run folder or its ``policy.safetensors``), in eval mode; ``.meta`` = policy.json."""
    from safetensors.torch import load_file

    weights, meta_path = policy_paths(path)
    meta = json.loads(meta_path.read_text())
    if meta.get("kind") != POLICY_KIND:
        raise Mov3dError(f"{meta_path}: not a mov3d policy (kind {meta.get('kind')!r})")
    enc = None
    if meta["encoder_config"] is not None:
        from mov3d.models.geolink import GeoLinkConfig
        from mov3d.models.io import Encoder

        enc = Encoder(GeoLinkConfig.from_dict(meta["encoder_config"]))
    model = MultiviewPolicy(PolicyConfig.from_dict(meta["config"]), enc)
    model.load_state_dict(load_file(str(weights)), strict=True)
    model.meta = meta
    return model.eval()


def write_checkpoint(run: Path, model: torch.nn.Module, opt: torch.optim.Optimizer, step: int, extra: dict | None = None) -> Path:
    """Model + optimiser + step as one safetensors file (tensors) with JSON metadata (everything else)."""
    from safetensors.torch import save as st_save

    tensors = {f"model/{k}": v for k, v in _tensors(model.state_dict()).items()}
    osd = opt.state_dict()
    scalars: dict = {}
    for idx, st in osd["state"].items():
        for key, val in st.items():
            if torch.is_tensor(val):
                tensors[f"optim/{idx}/{key}"] = val.detach().cpu().contiguous()
            else:
                scalars.setdefault(str(idx), {})[key] = val
    doc = {"kind": CHECKPOINT_KIND, "step": int(step), "param_groups": osd["param_groups"], "optim_scalars": scalars,
           **(extra or {})}
    path = Path(run) / CHECKPOINT
    atomic_write_bytes(path, st_save(tensors, metadata={"mov3d": json.dumps(doc, default=str)}))
    return path


def read_checkpoint(run: Path, model: torch.nn.Module, opt: torch.optim.Optimizer) -> dict:
    """Restore ``model`` and ``opt`` from ``run``'s checkpoint; returns its JSON metadata (``step`` ...)."""
    from safetensors import safe_open

    run = Path(run)
    path = run / CHECKPOINT
    if not path.exists():
        if (run / OLD_CHECKPOINT).exists():
            raise Mov3dError(f"--resume: {run / OLD_CHECKPOINT} is a checkpoint in mov3d's old format (a pickle, which "
                             f"mov3d no longer loads); start a new run (another --out) instead of resuming")
        raise Mov3dError(f"--resume: no checkpoint at {path}")
    with safe_open(str(path), framework="pt") as f:
        doc = json.loads(f.metadata()["mov3d"])
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    model.load_state_dict({k[len("model/"):]: v for k, v in tensors.items() if k.startswith("model/")}, strict=True)
    state: dict = {int(i): dict(s) for i, s in doc["optim_scalars"].items()}
    for k, v in tensors.items():
        if k.startswith("optim/"):
            _, idx, key = k.split("/", 2)
            state.setdefault(int(idx), {})[key] = v
    opt.load_state_dict({"state": state, "param_groups": doc["param_groups"]})
    return doc

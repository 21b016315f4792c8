"""A trained policy on disk: safetensors for tensors, JSON for everything else.

Nothing here unpickles: a policy file cannot run code when it is loaded.

    RUN/policy.safetensors              every weight of the policy (its GeoLink encoder included)
    RUN/policy.json                     kind, schema version, the policy kind (``policy_kind``, mov3d.policy.kinds;
                                        absent: rvt) and its config, the encoder's config and provenance, the
                                        resolved recipe, the demonstrations (folder, [seed, episode seed] of every
                                        episode: the layouts the policy has seen)

Training checkpoints (``RUN/checkpoints/last.safetensors``) are the trainer's: ``mov3d.train.checkpoint``.
``load_policy`` refuses the old format (``policy.pt``, a pickle) with a message saying how to get a new one.
"""

from __future__ import annotations

import json
from pathlib import Path

from mov3d import SCHEMA_VERSION
from mov3d.errors import Mov3dError
from mov3d.store.atomic import atomic_write_bytes

POLICY_KIND = "mov3d-policy"
WEIGHTS, META = "policy.safetensors", "policy.json"
OLD_POLICY = "policy.pt"


def _tensors(state: dict) -> dict:
    return {k: v.detach().cpu().contiguous() for k, v in state.items()}


def save_policy(run: Path, model, enc_info: dict, recipe: dict, demos: dict | None = None) -> Path:
    """Write ``run/policy.safetensors`` and ``run/policy.json``; returns the weights' path."""
    from safetensors.torch import save as st_save

    run = Path(run)
    doc = {"kind": POLICY_KIND, "policy_kind": model.kind, "schema_version": SCHEMA_VERSION, "config": model.cfg.to_dict(), "encoder": enc_info,
           "encoder_config": model.encoder.cfg.to_dict() if model.encoder is not None else None,
           "recipe": recipe, "demos": demos or {}}
    atomic_write_bytes(run / META, (json.dumps(doc, indent=2, sort_keys=True, default=str) + "\n").encode())
    atomic_write_bytes(run / WEIGHTS, st_save(_tensors(model.state_dict()), metadata={"format": POLICY_KIND}))
    return run / WEIGHTS


def policy_paths(path: Path) -> tuple[Path, Path]:
    """(weights, json) of a run folder or its ``policy.safetensors``; the old format is refused."""
    path = Path(path)
    if not path.exists():
        raise Mov3dError(f"no policy at {path}: no such folder or file (a finetune run folder, or its {WEIGHTS})")
    run = path if path.is_dir() else path.parent
    if path.suffix == ".pt" or (path.is_dir() and (run / OLD_POLICY).exists() and not (run / WEIGHTS).exists()):
        raise Mov3dError(f"{run} holds a policy in mov3d's old format ({OLD_POLICY}, a pickle; mov3d no longer loads "
                         f"pickles, which can run code): retrain it with `mov3d train finetune --out {run}-new`, "
                         f"which writes {WEIGHTS} + {META}")
    weights = run / WEIGHTS
    if not weights.exists() or not (run / META).exists():
        raise Mov3dError(f"no policy at {run} (expected {WEIGHTS} and {META}): run `mov3d train finetune` first")
    return weights, run / META


def load_policy(path: Path):
    """A trained policy's model (the run folder or its ``policy.safetensors``) of the kind its policy.json names, in
    eval mode; ``.meta`` = policy.json."""
    from safetensors.torch import load_file

    from mov3d.policy.kinds import model_from_dict

    weights, meta_path = policy_paths(path)
    meta = json.loads(meta_path.read_text())
    if meta.get("kind") != POLICY_KIND:
        raise Mov3dError(f"{meta_path}: not a mov3d policy (kind {meta.get('kind')!r})")
    enc = None
    if meta["encoder_config"] is not None:
        from mov3d.models.geolink import GeoLinkConfig
        from mov3d.models.io import Encoder

        enc = Encoder(GeoLinkConfig.from_dict(meta["encoder_config"]))
    model = model_from_dict(meta.get("policy_kind"), meta["config"], enc)
    model.load_state_dict(load_file(str(weights)), strict=True)
    model.meta = meta
    return model.eval()

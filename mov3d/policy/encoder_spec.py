"""What ``--encoder`` names, parsed once (``EncoderSpec.parse``) — for ``train finetune``, ``probe`` and the run
folders' names (``mov3d.train.runs``):

- ``none``: no encoder (RVT alone);
- ``scratch``: random initialisation of the architecture of the recipe's ``finetune.scratch_encoder_recipe``;
- ``scratch:RUN/encoder.safetensors``: random initialisation of that encoder's architecture ("GeoLink from scratch"
  beside the pretrained one), drawn under torch seed ``finetune.seed + 17``;
- ``RUN/encoder.safetensors`` (a pretraining run folder holding one, or a snapshot ``RUN/encoders/step-N.safetensors``):
  the pretrained encoder;
- a finetune run folder or its ``policy.safetensors`` (``probe`` only): the encoder inside that policy.

The probe names each encoder ``NAME=SPEC``; a name ``X@STEP`` places it at pretraining step STEP on the probe's
curve (``EncoderArg``).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

from mov3d.errors import Mov3dError

SCRATCH = "scratch"
HELP = "RUN/encoder.safetensors, a policy run folder, scratch, scratch:RUN/encoder.safetensors or none"


@dataclass(frozen=True)
class EncoderSpec:
    text: str  # as given
    kind: str  # none | scratch | scratch-of | pretrained | policy
    path: Path | None = None  # the encoder file (scratch-of, pretrained) or the policy (policy)

    @classmethod
    def parse(cls, text: str | None, policies: bool = False) -> EncoderSpec:
        """``text`` -> its spec; ``policies``: a finetune run folder is accepted (the probe). One line for what does
        not exist or is not an encoder."""
        text = (text or "none").strip()
        if text in ("none", ""):
            return cls("none", "none")
        if text == SCRATCH:
            return cls(text, SCRATCH)
        if text.startswith(SCRATCH + ":"):
            p = Path(text.split(":", 1)[1])
            if not p.with_suffix(".json").exists():
                raise Mov3dError(f"--encoder {text}: no {p.with_suffix('.json')} (give scratch:RUN/encoder.safetensors)")
            return cls(text, "scratch-of", p)
        from mov3d.policy.io import META, WEIGHTS

        p = Path(text)
        if not p.exists():
            raise Mov3dError(f"--encoder {text}: no such file or folder (give {HELP})")
        if (p.is_dir() and (p / META).exists()) or p.name == WEIGHTS:
            if not policies:
                raise Mov3dError(f"--encoder {text}: a policy, not an encoder (give RUN/encoder.safetensors, scratch "
                                 f"or none)")
            return cls(text, "policy", p)
        if p.is_dir():
            p = p / "encoder.safetensors"
            if not p.exists():
                raise Mov3dError(f"--encoder {text}: the folder holds neither {WEIGHTS} nor encoder.safetensors")
        if not p.with_suffix(".json").exists():
            raise Mov3dError(f"--encoder {text}: no {p.with_suffix('.json').name} beside it (an encoder is "
                             f"encoder.safetensors + encoder.json, as `mov3d train pretrain` writes them)")
        return cls(text, "pretrained", p)

    @property
    def tag(self) -> str:
        """The run folder's encoder tag: ``none``, ``scratch`` (both scratch kinds) or ``pretrained``."""
        return {"none": "none", SCRATCH: SCRATCH, "scratch-of": SCRATCH}.get(self.kind, "pretrained")

    @property
    def is_random(self) -> bool:
        return self.kind in (SCRATCH, "scratch-of")

    def default_name(self) -> str:
        """The probe's name of an encoder given without ``NAME=``: its folder's (``random(...)`` for scratch)."""
        p = self.path if self.path is not None else Path(self.text)
        name = (p if p.is_dir() else p.parent).name or p.stem
        return f"random({name})" if self.is_random else name

    def build(self, recipe: dict):
        """The encoder a finetune starts from -> (encoder or None, its record for policy.json / metrics.json)."""
        import torch

        if self.kind == "none":
            return None, {"kind": "none"}
        from mov3d.models.geolink import GeoLinkConfig
        from mov3d.models.io import Encoder

        if self.kind == "scratch-of":
            meta = json.loads(self.path.with_suffix(".json").read_text())
            cfg = GeoLinkConfig.from_dict(meta["config"])
            cfg.views = tuple(meta.get("view_names", cfg.views))
            torch.manual_seed(int(recipe["finetune"]["seed"]) + 17)
            return Encoder(cfg), {"kind": SCRATCH, "architecture_of": str(self.path)}
        if self.kind == SCRATCH:
            from mov3d.config import load_recipe

            cfg = GeoLinkConfig.from_recipe(load_recipe(recipe["finetune"]["scratch_encoder_recipe"]))
            torch.manual_seed(int(recipe["finetune"]["seed"]) + 17)
            return Encoder(cfg), {"kind": SCRATCH, "recipe": recipe["finetune"]["scratch_encoder_recipe"]}
        if self.kind == "policy":
            raise Mov3dError(f"--encoder {self.text}: a policy's encoder is probed, not finetuned from")
        from mov3d.models.io import load_encoder

        enc = load_encoder(self.path)
        return enc, {"kind": "pretrained", "path": self.text, "meta": enc.meta.get("config")}

    def load_frozen(self, recipe: dict | None = None):
        """The encoder in eval mode (the probe): a pretrained one, a policy's, or a random draw as ``build`` draws it
        (``recipe``: None, base.toml's ``finetune.seed``: the scratch policy's encoder before training)."""
        if self.kind == "none":
            raise Mov3dError("--encoder none: nothing to probe")
        if self.kind == "policy":
            from mov3d.policy.io import load_policy

            policy = load_policy(self.path)
            if getattr(policy, "encoder", None) is None:
                raise Mov3dError(f"--encoder {self.text}: this policy has no encoder (RVT alone): nothing to probe")
            return policy.encoder.eval()
        if recipe is None:
            from mov3d.config import load_recipe

            recipe = load_recipe("base")
        return self.build(recipe)[0].eval()


@dataclass(frozen=True)
class EncoderArg:
    """One probe ``--encoder NAME=SPEC``: its name, the pretraining step a name ``X@STEP`` gives (None: not on the
    curve) and the spec."""

    name: str
    spec: EncoderSpec
    step: int | None = None

    @classmethod
    def parse(cls, item: str) -> EncoderArg:
        name, sep, text = item.partition("=")
        if not sep:
            text, name = item, ""
        spec = EncoderSpec.parse(text.strip(), policies=True) if text.strip() else None
        name = name.strip() or (spec.default_name() if spec is not None else "")
        if not name or spec is None:
            raise Mov3dError(f"--encoder {item!r}: give NAME=SPEC (SPEC: {HELP})")
        m = re.search(r"@(\d+)$", name)
        return cls(name, spec, int(m.group(1)) if m else None)


def parse_encoder_args(items: list[str]) -> list[EncoderArg]:
    """``["NAME=SPEC", ...]`` -> their ``EncoderArg``s in the given order; a name given twice is one line."""
    out: list[EncoderArg] = []
    for item in items:
        a = EncoderArg.parse(item)
        if a.name in [b.name for b in out]:
            raise Mov3dError(f"--encoder: the name {a.name!r} is given twice")
        out.append(a)
    if not out:
        raise Mov3dError("give at least one --encoder NAME=SPEC")
    return out

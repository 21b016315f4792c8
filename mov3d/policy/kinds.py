"""Policy kinds: what a policy is to the rest of mov3d, in the manner of LeRobot's ``configuration_*`` +
``modeling_*`` + ``make_policy`` — the trainer, ``eval``, ``serve``, ``predict`` and the heatmap control use this
interface only, never a kind's internals.

A kind (``PolicyKind``) is a config class (``from_recipe(recipe, tasks)`` builds it from the recipe's [policy],
``from_dict`` reads it back from policy.json) and a model class ``model(cfg, encoder)``, an ``nn.Module`` with

- ``forward(batch)`` -> its loss terms ({name: scalar tensor}; the trainer sums them and logs each);
- ``make_batch(samples, idx, rng, augmentation, blank=False)``: the training input of ``inputs.Sample``s (frames ->
  the policy's input: ``mov3d.policy.inputs``); ``cfg.predicts_rotation``: whether samples carry orientations;
- ``decide(batch)`` -> one ``Action`` per sample (the finetune's held-out metrics);
- ``act_on_cloud(xyz, rgb, task_index, settings, blank, views_out)`` -> the next keyframe's ``Action`` (what
  ``mov3d.policy.deploy.Policy`` acts through: ``act`` on a robot's cameras, the simulator's runners);
- ``info()``: what a client is told of it (``mov3d serve``'s hello);
- ``kind``: its name, recorded in policy.json as ``policy_kind`` (``mov3d.policy.io``: save and load).

``rvt`` (``mov3d.policy.rvt``: RVT's multiview policy, GeoLink fused) is the kind mov3d trains. A policy LeRobot
trained is the ``lerobot`` kind (``mov3d.policy.lerobot``): LeRobot's trainer trains it and it acts every control
step through its own worker, so it has no model here — ``eval --policy lerobot:RUN`` loads it. ``register`` adds a
kind (tests/test_policy_kinds.py proves the interface with a tiny one: it trains two steps, evaluates and serves).
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass

from mov3d.errors import Mov3dError


@dataclass(frozen=True)
class PolicyKind:
    name: str
    config: type  # from_recipe(recipe, tasks), from_dict(d), to_dict()
    model: type  # model(cfg, encoder) -> nn.Module with the interface above


@dataclass
class ActTiming:
    """The wall time a loaded policy spends deciding: ``calls`` and ``seconds`` of its ``act_on_cloud`` (a keyframe
    policy: the views rendered and the network, once per keyframe) or ``act_dense`` (a dense policy: the observation,
    the worker's ``select_action``, once per control step). ``mov3d eval`` records their mean per call (results.json
    ``act_ms_per_call``, ``act_calls_per_episode``): the cost of acting, beside the wall seconds of a whole episode."""
    calls: int = 0
    seconds: float = 0.0

    @contextmanager
    def timed(self):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds += time.perf_counter() - t0
            self.calls += 1


KINDS: dict[str, PolicyKind] = {}
DEFAULT_KIND = "rvt"  # a policy.json without policy_kind was written by the rvt kind


def register(kind: PolicyKind) -> PolicyKind:
    KINDS[kind.name] = kind
    return kind


def get_kind(name: str | None) -> PolicyKind:
    _builtin()
    kind = KINDS.get(name or DEFAULT_KIND)
    if kind is None:
        raise Mov3dError(f"unknown policy kind {name!r} (known: {', '.join(sorted(KINDS))}; a LeRobot policy: "
                         f"--policy lerobot:RUN)")
    return kind


def make_policy(recipe: dict, tasks, encoder=None, kind: str | None = None):
    """A new model of ``kind`` (None: ``rvt``) for a resolved recipe and the task names ``tasks``."""
    k = get_kind(kind)
    return k.model(k.config.from_recipe(recipe, tasks), encoder)


def model_from_dict(kind: str | None, config: dict, encoder=None):
    """A model of ``kind`` with the config a policy.json recorded (its weights are loaded by the caller)."""
    k = get_kind(kind)
    return k.model(k.config.from_dict(config), encoder)


def _builtin() -> None:
    if "rvt" not in KINDS:
        from mov3d.policy.rvt import KIND, MultiviewPolicy, PolicyConfig

        register(PolicyKind(KIND, PolicyConfig, MultiviewPolicy))

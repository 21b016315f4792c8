"""What ``mov3d eval --policy`` names, parsed once (``parse_policy``) into a ``PolicySpec``, and the episode each one
runs (``PolicySpec.runner``):

- ``expert``: the simulator's scripted expert, closed loop;
- ``keyframe-expert[:RULE]``: the expert's keyframes of this episode (its declared waypoints, else found on its
  trajectory by the keyframe rule RULE, as ``demos generate`` finds them) replayed once from the same reset through
  ``execute_keyframe``, the controller a learned policy's predictions go through. Where this fails, the task's motion
  lies between keyframes and the controller, not the policy, decides the outcome;
- ``keyframe-expert:heatmap=N``: the same replay with every target position as a policy with N-pixel translation
  heatmaps decodes it when its heatmaps are the training targets themselves (``heatmap_decoded``): the ceiling the
  heatmaps' resolution puts on a perfectly trained policy (``policy.heatmap_size``; the simulator's workspace and the
  paper's five views, as the policy renders them);
- ``noop``: a zero action for the whole episode;
- ``open-loop:DEMOS``: the task's average demonstration in DEMOS, executed blind (``mean_keyframe_plan``);
- ``lerobot:RUN``: a policy LeRobot trained (``lerobot-train``'s output folder), acting at every control step on
  the observation it was trained on (``run_dense``; ``mov3d.policy.lerobot``);
- a run folder: a learned policy, acting keyframe by keyframe through ``mov3d.policy.load(RUN)``: observe the
  cameras -> the simulator's cloud (``sim.base.policy_cloud``) -> ``Policy.act_on_cloud`` -> ``execute_keyframe``; or,
  with a camera named (``mov3d eval --camera``), through ``Policy.act`` on that camera's frame as a camera driver
  gives it (``deployed_decision``).

``fixed_rotation``: every keyframe's orientation — the replay's or the policy's — replaced by the episode's start
orientation (the control that says whether the orientation matters).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mov3d.errors import Mov3dError
from mov3d.sim.episodes import (EVAL_SEED_OFFSET, Target, execute_plan, fix_rotation, rollout_expert,
                                rollout_keyframes, rollout_plan, run_decisions)

FIXED_POLICIES = ("expert", "keyframe-expert", "noop")  # controls that learn nothing (and `open-loop:DEMOS`)


@dataclass(frozen=True)
class PolicySpec:
    """One ``--policy`` entry: ``kind`` is ``expert``, ``keyframe-expert``, ``noop``, ``open-loop`` or ``run``."""

    text: str  # as given
    kind: str
    rule: str | None = None  # keyframe-expert's keyframe rule
    heatmap: int | None = None  # keyframe-expert's targets decoded through N-pixel heatmaps (None: as recorded)
    demos: Path | None = None  # open-loop's demonstrations
    run: Path | None = None  # a learned policy's run folder (mov3d's, or lerobot-train's for ``lerobot``)
    overrides: tuple = ()  # ``lerobot``: ((config field, value), ...) set on the policy's config before it loads

    @property
    def control(self) -> bool:
        """A fixed control (no policy folder)."""
        return self.kind not in ("run", "lerobot")

    @property
    def keyframed(self) -> bool:
        """It acts through keyframe targets, whose orientation ``--fixed-rotation`` replaces (the keyframe replay,
        the open-loop plan, a keyframe policy); the closed-loop expert, the no-op and a dense policy are not."""
        return self.kind in ("keyframe-expert", "open-loop", "run")

    @property
    def name(self) -> str:
        """The control's name in tables (``keyframe-expert:via`` keeps its rule: it is another control); a run's
        text."""
        if self.kind == "keyframe-expert" and (self.rule or self.heatmap):
            return self.text
        return self.kind if self.control else self.text

    def runner(self, sim, task: str, policy=None, plan: list | None = None, camera: str | None = None,
               blank: bool = False, fixed_rotation: bool = False, frames_out: list | None = None,
               max_decisions: int | None = None):
        """``run(episode) -> success`` on ``sim`` (a task of a ``mov3d.sim`` simulator): ``policy`` the loaded
        ``mov3d.policy.Policy`` (or an object with its ``act``: a client of a policy server) of a run; ``plan``
        open-loop's targets; ``camera``: act through ``policy.act`` on the simulator's first camera; ``blank``,
        ``frames_out`` (the policy's views per decision), ``max_decisions`` (None: ``eval.max_decisions``)."""
        if self.kind == "expert":
            return lambda e: run_expert(sim, e)
        if self.kind == "keyframe-expert":
            return lambda e: run_keyframe_expert(sim, e, self.rule, fixed_rotation, self.heatmap)
        if self.kind == "noop":
            return lambda e: run_noop(sim, e)
        if self.kind == "open-loop":
            return lambda e: run_open_loop(sim, e, plan, fixed_rotation)
        if self.kind == "lerobot":
            return lambda e: run_dense(sim, e, policy, task)
        if max_decisions is None:
            from mov3d.config import base_default

            max_decisions = base_default("eval.max_decisions")
        if camera is not None:
            decide = deployed_decision(sim, policy, task)
        else:
            decide = cloud_decision(sim, policy, policy.task_index(task), blank, frames_out)

        def run(e: int) -> bool:
            sim.reset(EVAL_SEED_OFFSET + e)
            return run_decisions(sim, decide, max_decisions, sim.ee_quat if fixed_rotation else None)

        return run


def parse_policy(text: str) -> PolicySpec:
    """``expert``, ``keyframe-expert[:RULE]``, ``keyframe-expert:heatmap=N``, ``noop``, ``open-loop:DEMOS`` or a run
    folder -> ``PolicySpec``. An unknown keyframe rule, a heatmap size that is not a positive integer or an empty
    DEMOS is one clear error."""
    text = str(text).strip()
    if text in ("expert", "noop"):
        return PolicySpec(text, text)
    if text == "keyframe-expert" or text.startswith("keyframe-expert:"):
        rule = text.partition(":")[2] or None
        if rule is not None and rule.startswith("heatmap="):
            size = rule.removeprefix("heatmap=")
            if not size.isdigit() or int(size) < 1:
                raise Mov3dError(f"--policy {text}: keyframe-expert:heatmap=N takes a heatmap size in pixels (56, 224)")
            return PolicySpec(text, "keyframe-expert", heatmap=int(size))
        if rule is not None:
            from mov3d.demos.keyframes import rule_options

            rule_options(rule)  # an unknown rule: one line naming the rules
        return PolicySpec(text, "keyframe-expert", rule=rule)
    if text.startswith("lerobot:"):
        run, overrides = lerobot_overrides(text.split(":", 1)[1], text)
        if not run:
            raise Mov3dError("--policy lerobot:RUN: name the lerobot-train output folder (or a checkpoint of it)")
        return PolicySpec(text, "lerobot", run=Path(run), overrides=overrides)
    if text.startswith("open-loop:"):
        demos = text.split(":", 1)[1]
        if not demos:
            raise Mov3dError("--policy open-loop:DEMOS: name the demonstrations folder")
        return PolicySpec(text, "open-loop", demos=Path(demos))
    return PolicySpec(text, "run", run=Path(text))


def lerobot_overrides(rest: str, text: str) -> tuple[str, tuple]:
    """``RUN`` or ``RUN:FIELD=VALUE+FIELD=VALUE`` (``lerobot:RUN:num_inference_steps=10+noise_scheduler_type=DDIM``:
    fields of the LeRobot policy's config changed before it loads, how it samples at inference, recorded in
    results.json) -> (RUN, ((field, value), ...)); a VALUE is read as JSON where it parses (10, 0.5, true), else as
    text."""
    import json

    run, sep, tail = rest.rpartition(":")
    if not sep or "=" not in tail:
        return rest, ()
    out = []
    for item in tail.split("+"):
        key, eq, value = item.partition("=")
        if not eq or not key.strip().isidentifier():
            raise Mov3dError(f"--policy {text}: lerobot:RUN:FIELD=VALUE[+FIELD=VALUE] takes config fields, not {item!r}")
        try:
            parsed = json.loads(value)
        except ValueError:
            parsed = value
        out.append((key.strip(), parsed))
    return run, tuple(out)


def is_control(text: str) -> bool:
    """A fixed control (no policy folder): the expert, the keyframe expert, the no-op or ``open-loop:DEMOS``."""
    return parse_policy(text).control


# ------------------------------------------------------------------------------------------ the episodes


def run_expert(sim, episode: int) -> bool:
    sim.reset(EVAL_SEED_OFFSET + episode)
    expert = sim.expert()
    for _ in range(sim.max_steps):
        if sim.step(expert.action()):
            return True
    return False


def run_keyframe_expert(sim, episode: int, rule: str | None = None, fixed_rotation: bool = False,
                        heatmap: int | None = None) -> bool:
    """The demonstrated keyframes of this episode, executed once (module docstring); ``heatmap``: their positions
    as N-pixel heatmaps decode them (``heatmap_decoded``). Not a bound: a learned policy re-decides after each
    keyframe and may retry."""
    r = rollout_expert(sim, EVAL_SEED_OFFSET + episode)
    if r.success is None:
        return False
    plan = rollout_plan(r, rollout_keyframes(r, rule))
    if heatmap is not None:
        plan = heatmap_decoded(plan, sim.default_bounds(), heatmap)
    sim.reset(EVAL_SEED_OFFSET + episode)
    return execute_plan(sim, fix_rotation(plan, sim.ee_quat) if fixed_rotation else plan)


def heatmap_decoded(plan: list[Target], bounds, size: int) -> list[Target]:
    """Every target's position as a policy with ``size``-pixel heatmaps over ``bounds`` decodes it when it predicts
    the training target exactly (the policy kind's ``heatmap_ceiling``: the point the heatmaps' pixel grid can
    express); orientation and gripper kept."""
    from mov3d.policy.rvt import heatmap_ceiling

    return heatmap_ceiling(plan, bounds, size)


def run_dense(sim, episode: int, policy, task: str) -> bool:
    """A policy that acts at every control step (``policy.control == "dense"``: a LeRobot policy): from the reset,
    each step its observation (the simulator's cameras and ``robot_state``) -> ``policy.act_dense`` -> ``sim.step``,
    for at most ``sim.max_steps`` steps — the step budget of the keyframe runner; True at the first success."""
    from mov3d.sim.base import robot_state

    sim.reset(EVAL_SEED_OFFSET + episode)
    policy.reset()
    for _ in range(sim.max_steps):
        if sim.step(policy.act_dense(sim.observe(), robot_state(sim), task)):
            return True
    return False


def run_noop(sim, episode: int) -> bool:
    """A zero action for the whole episode."""
    sim.reset(EVAL_SEED_OFFSET + episode)
    zero = np.zeros_like(sim.hold_action(True))
    for _ in range(sim.max_steps):
        if sim.step(zero):
            return True
    return False


def mean_keyframe_plan(demos: Path, task: str) -> list[Target]:
    """The task's average demonstration: per keyframe index, the mean gripper position over the episodes with
    the most common keyframe count and the majority gripper state (the first episode's orientation)."""
    from collections import Counter

    from mov3d.demos.format import iter_episodes

    eps = list(iter_episodes(demos, [task]))
    if not eps:
        raise Mov3dError(f"open-loop: no {task} episodes under {demos}")
    k = Counter(len(ep.keyframes) for ep in eps).most_common(1)[0][0]
    eps = [ep for ep in eps if len(ep.keyframes) == k]
    plan = []
    for i in range(k):
        frames = [ep.frames[ep.keyframes[i]] for ep in eps]
        pos = np.mean([np.asarray(f.gripper_pose[:3], np.float64) for f in frames], axis=0)
        opened = np.mean([float(f.gripper_open) for f in frames]) > 0.5
        plan.append(Target(pos, np.asarray(frames[0].gripper_pose[3:7], np.float64), bool(opened)))
    return plan


def run_open_loop(sim, episode: int, plan: list[Target], fixed_rotation: bool = False) -> bool:
    """A blind baseline: the task's average demonstration keyframes, executed without looking. Whatever it
    achieves is achievable with no observation at all (e.g. a button whose placement varies little)."""
    sim.reset(EVAL_SEED_OFFSET + episode)
    return execute_plan(sim, fix_rotation(plan, sim.ee_quat) if fixed_rotation else plan)


def action_target(a) -> Target:
    """A policy's ``Action`` as the keyframe it asks for."""
    return Target(np.asarray(a.position, np.float64), np.asarray(a.quaternion, np.float64), bool(a.gripper_open))


def cloud_decision(sim, policy, task_index: int, blank: bool = False, views_out: list | None = None):
    """``decide()`` of a learned policy on the simulator's own path: every camera -> the cloud cropped to the
    policy's bounds (``policy_cloud``) -> ``Policy.act_on_cloud`` (``blank``: the blank-image control;
    ``views_out``: the rendered views of each decision)."""
    from mov3d.sim.base import policy_cloud

    def decide() -> Target:
        xyz, rgb = policy_cloud(sim, policy.bounds)
        return action_target(policy.act_on_cloud(xyz, rgb, task_index, blank=blank, views_out=views_out))

    return decide


def deployed_decision(sim, policy, task: str):
    """``decide()`` through the deployment path a robot uses: ``policy.act(rgb, depth, intrinsics, camera_to_base,
    task)`` on the simulator's first camera, given as a camera driver gives it (ROS intrinsics, the optical frame's
    pose in the base frame = the simulator's world, depth in metres with 0 where there is no reading)."""
    from mov3d.geometry import camera_to_ros

    def decide() -> Target:
        f = sim.observe()[0]
        K, camera_to_base = camera_to_ros(f.intrinsics, f.extrinsics)
        depth = np.where((f.depth > sim.near) & (f.depth < sim.far), f.depth, 0.0).astype(np.float32)
        return action_target(policy.act(f.rgb, depth, K, camera_to_base, task=task))

    return decide

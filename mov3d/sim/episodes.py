"""Episodes on any simulator (``mov3d.sim.base.Simulator``): the scripted expert's rollout, and keyframes executed as
RLBench executes them.

A keyframe (``Target``) is a 6-DoF end-effector pose and a gripper state. ``execute_keyframe`` drives it through the
simulator's controller: when the gripper is to close on something below, first to ``approach_height`` above the
target; then to the target with the gripper as it was (``drive``: one ``move_action`` per step until within
``reach_tol`` m — and ``turn_tol`` degrees where the simulator ``rotates`` — or ``max_moves`` steps); then the gripper
opens or closes in place (``actuate``: ``grip_steps`` steps of ``hold_action``). Everything stops at the episode's
step budget and at the first success. Meta-World ignores the orientation (its Sawyer keeps one).

``fixed_rotation`` (``mov3d eval --fixed-rotation``): every target's orientation replaced by the episode's start
orientation (``sim.ee_quat`` after reset) — the control that says whether the orientation matters.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mov3d.sim.base import EVAL_SEEDS, rotation_error_deg

EVAL_SEED_OFFSET = EVAL_SEEDS[0]  # evaluation episode e resets with seed 1,000,000 + e; demos use [0, 1,000,000)
SETTLE_STEPS = 20  # expert steps recorded past the first success (the last keyframe)


@dataclass(frozen=True)
class Target:
    """One keyframe: where the end effector goes and what the gripper does there."""

    position: np.ndarray  # [3] m, world (= base) frame
    quaternion: np.ndarray | None  # [4] x y z w; None: keep the current orientation
    gripper_open: bool


@dataclass
class Rollout:
    """The scripted expert's trajectory from one reset: after each step t, its action, the end effector's pose and
    the gripper command; ``success`` the first successful step (None: it never succeeded); ``keyframes`` the
    steps the expert declared as its waypoints (None: to be found by the keyframe rule)."""

    actions: list  # [T] the simulator's actions
    ee: np.ndarray  # [T, 3] m
    quat: np.ndarray  # [T, 4] x y z w
    grip: np.ndarray  # [T] 1 open / 0 closed, commanded at step t
    success: int | None
    keyframes: list | None = None


def rollout_expert(sim, episode_seed: int, settle: int = SETTLE_STEPS) -> Rollout:
    """The expert from ``sim.reset(episode_seed)`` until ``settle`` steps past its first success (within the step
    budget): Meta-World declares success at a threshold (reach: 5 cm from the goal), so the first success pose
    lies on the boundary of the success region, and a keyframe there is a target a controller misses by a hair;
    the settled pose is inside."""
    sim.reset(episode_seed)
    expert = sim.expert()
    actions, ee, quat, grip, success = [], [], [], [], None
    for t in range(sim.max_steps):
        a = expert.action()
        ok = sim.step(a)
        actions.append(a)
        ee.append(sim.ee_pos)
        quat.append(sim.ee_quat)
        grip.append(1.0 if sim.gripper_open_of(a) else 0.0)
        if ok and success is None:
            success = t
        if success is not None and t >= success + settle:
            break
    keys = None if expert.keyframes is None else [k for k in expert.keyframes if k < len(actions)]
    return Rollout(actions, np.array(ee).reshape(-1, 3), np.array(quat).reshape(-1, 4), np.array(grip), success, keys)


def rollout_keyframes(r: Rollout, rule: str | None = None) -> list[int]:
    """The keyframe steps of a rollout: the expert's own waypoints where it declares them, else the keyframe rule
    ``rule`` (``mov3d.demos.keyframes.KEYFRAME_RULES``; None: ``pause``) on its trajectory."""
    if r.keyframes is not None:
        return list(r.keyframes)
    from mov3d.demos.keyframes import keyframe_indices, rule_options

    return keyframe_indices(r.ee, r.grip, **rule_options(rule))


def rollout_plan(r: Rollout, keys: list[int]) -> list[Target]:
    """The rollout's keyframes as targets: the pose after step k and the gripper commanded there."""
    return [Target(r.ee[k], r.quat[k], bool(r.grip[k] > 0.5)) for k in keys]


def fix_rotation(plan: list[Target], quat: np.ndarray) -> list[Target]:
    """Every target's orientation replaced by ``quat`` (the episode's start orientation): ``--fixed-rotation``."""
    return [replace(t, quaternion=np.asarray(quat, np.float64).copy()) for t in plan]


def drive(sim, target: np.ndarray, quat: np.ndarray | None, gripper_open: bool, budget: int,
          max_moves: int | None = None) -> tuple[int, bool]:
    """``move_action`` steps towards the pose (``target``, ``quat``) with the gripper held; stops within
    ``control.reach_tol`` m (and ``turn_tol`` degrees where the simulator rotates and ``quat`` is given), after
    ``max_moves`` steps (None: ``control.max_moves``) or at ``budget``. Returns (steps taken, success seen)."""
    c = sim.control
    turn = quat is not None and sim.rotates
    limit = min(c.max_moves if max_moves is None else max_moves, budget)
    n = 0
    while n < limit:
        if np.linalg.norm(target - sim.ee_pos) < c.reach_tol and (
                not turn or rotation_error_deg(sim.ee_quat, quat) < c.turn_tol):
            break
        ok = sim.step(sim.move_action(target, quat if turn else None, gripper_open))
        n += 1
        if ok:
            return n, True
    return n, False


def actuate(sim, gripper_open: bool, steps: int, budget: int) -> tuple[int, bool]:
    """Hold the end effector still for ``steps`` steps while the gripper opens or closes."""
    n = 0
    while n < min(steps, budget):
        ok = sim.step(sim.hold_action(gripper_open))
        n += 1
        if ok:
            return n, True
    return n, False


def execute_keyframe(sim, target: Target, was_open: bool, budget: int) -> tuple[int, bool]:
    """One keyframe as RLBench executes it (module docstring). ``was_open``: the gripper's state before it.
    Returns (steps taken, success seen)."""
    c = sim.control
    pos = np.asarray(target.position, np.float64)
    waypoints = [pos]
    if was_open and not target.gripper_open and pos[2] < sim.ee_pos[2] - c.approach_height:  # a grasp below
        waypoints.insert(0, pos + np.array([0.0, 0.0, c.approach_height]))
    steps = 0
    for w in waypoints:
        n, ok = drive(sim, w, target.quaternion, was_open, budget - steps)
        steps += n
        if ok:
            return steps, True
    if target.gripper_open != was_open:
        n, ok = actuate(sim, target.gripper_open, c.grip_steps, budget - steps)
        steps += n
        if ok:
            return steps, True
    return steps, False


def execute_plan(sim, plan: list[Target]) -> bool:
    """Execute keyframes in order from the current state (the gripper starts open), each through
    ``execute_keyframe`` within the episode's step budget; True at the first success."""
    steps, was_open = 0, True
    for target in plan:
        n, ok = execute_keyframe(sim, target, was_open, sim.max_steps - steps)
        steps, was_open = steps + n, target.gripper_open
        if ok:
            return True
    return False


def run_decisions(sim, decide, max_decisions: int, fixed_quat: np.ndarray | None = None) -> bool:
    """The loop every learned policy runs from the current (just reset) state: at most ``max_decisions`` times
    ``decide()`` -> a ``Target`` -> ``execute_keyframe``, within the step budget; True at the first success.
    ``fixed_quat``: every target's orientation replaced by it (``--fixed-rotation``)."""
    steps, was_open = 0, True  # episodes start with the gripper open
    for _ in range(max_decisions):
        if steps >= sim.max_steps:
            break
        target = decide()
        if fixed_quat is not None:
            target = replace(target, quaternion=fixed_quat)
        n, ok = execute_keyframe(sim, target, was_open, sim.max_steps - steps)
        steps, was_open = steps + n, target.gripper_open
        if ok:
            return True
    return False

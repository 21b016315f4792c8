"""Keyframes of a trajectory, after PerAct/RVT: where the gripper changes, or the end effector pauses."""

from __future__ import annotations

import numpy as np


def keyframe_indices(ee_pos: np.ndarray, gripper_open: np.ndarray, pause_speed: float = 1e-3,
                     dip_ratio: float = 0.5, window: int = 3, min_gap: int = 8,
                     extra: tuple[int, ...] = (), turn_deg: float | None = None, turn_window: int = 6,
                     turn_min_move: float = 0.02, grasp_gap: int | None = None) -> list[int]:
    """Indices of keyframes of a trajectory of T steps.

    ee_pos (T, 3) end-effector positions, gripper_open (T,) 1 = open / 0 = closed. A step is a keyframe when

    - the gripper state differs from the previous step's;
    - the end effector pauses: its speed drops below ``pause_speed`` per step after moving (PerAct), or
      (scripted experts slow down at waypoints without stopping) the speed, smoothed over ``window`` steps, has
      a local minimum below ``dip_ratio`` times the trajectory's peak speed;
    - it is the last step, or listed in ``extra`` (e.g. the first success);
    - (only with ``turn_deg``, off by default) a via-point: the path bends by more than ``turn_deg`` degrees
      without pausing — the angle between the displacements over the ``turn_window`` steps before and after the
      step, both at least ``turn_min_move`` m long, is a local maximum above ``turn_deg`` (``via_points``).
      An expert that lifts a peg and then carries it sideways into a hole, or goes over a wall, bends its path
      there; a controller driving straight between the pauses cuts the corner through the obstacle.

    ``grasp_gap`` (default ``min_gap``): a pause this many steps or fewer after a gripper change, the gripper
    unchanged in between, replaces it — the gripper acts where the arm comes to rest. Peg-insert-side's expert
    starts closing 15 steps and 11 cm above the peg while still descending; a keyframe there closes in the air.

    Keyframes closer than ``min_gap`` steps to the previous one are merged into it: a gripper change, an
    ``extra`` step or the last step replaces a pause before it, and a pause replaces a gripper change before
    it (an expert that closes while still descending grasps where it comes to rest, not where it starts
    closing: Meta-World's pick-place closes ~7 steps and 2 cm above its grasp).
    """
    ee_pos = np.asarray(ee_pos, np.float64)
    grip = np.asarray(gripper_open) > 0.5
    t = len(ee_pos)
    if t == 0:
        return []
    speed = np.r_[0.0, np.linalg.norm(np.diff(ee_pos, axis=0), axis=1)]
    change = np.r_[False, grip[1:] != grip[:-1]]
    moving_before = np.r_[False, speed[:-1] >= pause_speed]
    pauses = set(np.flatnonzero((speed < pause_speed) & moving_before).tolist())
    if t > 2 * window + 1:
        smooth = np.convolve(speed, np.ones(window) / window, mode="same")
        peak = smooth.max()
        for i in range(window, t - window):
            seg = smooth[i - window:i + window + 1]
            if smooth[i] == seg.min() and smooth[i] < dip_ratio * peak and smooth[i] < 0.8 * seg.max():
                pauses.add(i)
    turns = set(via_points(ee_pos, turn_deg, turn_window, turn_min_move)) - pauses if turn_deg else set()
    strong = set(np.flatnonzero(change).tolist()) | {t - 1} | {int(e) for e in extra if 0 <= e < t}
    grasp_gap = min_gap if grasp_gap is None else grasp_gap
    keys: list[int] = []
    for i in sorted(strong | pauses | turns):
        if keys and i - keys[-1] < min_gap:
            if i in strong or change[keys[-1]]:
                keys[-1] = i
            continue
        if keys and change[keys[-1]] and i in pauses and i not in strong and i - keys[-1] <= grasp_gap:
            keys[-1] = i  # the gripper acts where the arm comes to rest
            continue
        keys.append(i)
    return keys


def via_points(ee_pos: np.ndarray, turn_deg: float, window: int = 6, min_move: float = 0.02) -> list[int]:
    """Steps where a trajectory (T, 3) bends by more than ``turn_deg`` degrees: at step i the turn is the angle
    between a = p[i] - p[i - window] and b = p[i + window] - p[i], arccos(a . b / |a| |b|), counted where
    |a|, |b| >= ``min_move``; a via-point is a turn above ``turn_deg`` that is the largest within ``window``
    steps either side."""
    p = np.asarray(ee_pos, np.float64)
    t = len(p)
    angle = np.zeros(t)
    for i in range(window, t - window):
        a, b = p[i] - p[i - window], p[i + window] - p[i]
        na, nb = np.linalg.norm(a), np.linalg.norm(b)
        if na >= min_move and nb >= min_move:
            angle[i] = np.degrees(np.arccos(np.clip(a @ b / (na * nb), -1.0, 1.0)))
    return [i for i in range(window, t - window)
            if angle[i] > turn_deg and angle[i] == angle[max(0, i - window):i + window + 1].max()]


#: Named keyframe rules (``demonstrations.keyframes``, ``mov3d demos generate/import --keyframes``). ``pause``: the
#: rule the committed experiments use. ``via``: also via-points where the path bends by more than 45 degrees, and
#: the gripper acting where the arm next rests within 20 steps (peg-insert-side, pick-place-wall: docs/policy.md).
KEYFRAME_RULES = {"pause": {}, "via": {"turn_deg": 45.0, "turn_window": 4, "grasp_gap": 20}}


def rule_options(rule: str | None) -> dict:
    """The ``keyframe_indices`` options of a named rule (None: ``pause``)."""
    if rule in (None, ""):
        return {}
    if rule not in KEYFRAME_RULES:
        from mov3d.errors import Mov3dError

        raise Mov3dError(f"keyframe rule {rule!r}: one of {', '.join(KEYFRAME_RULES)}")
    return dict(KEYFRAME_RULES[rule])

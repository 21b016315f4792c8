"""Keyframes of a trajectory, after PerAct/RVT: where the gripper changes, or the end effector pauses.

Two stages:

1. candidates (``pause_keyframes``): gripper changes, pauses, speed dips, via-points and the last step, merged
   when closer than ``min_gap`` steps — the rule scripted experts' trajectories were keyed by (Meta-World's experts
   slow down at waypoints; they do not rest);
2. one keyframe per rest (``one_per_rest``): a recorded arm *rests* — kinesthetic and teleoperated demonstrations
   hold still for a moment at each waypoint, and the end-effector pose jitters while it does, as encoders do. Under
   jitter the speed of stage 1 wanders around its thresholds, so a rest gave a keyframe every ``min_gap`` steps
   (a 3 s rest about 8), and the start pose one. A rest (``rests``) is a run of at least ``rest_steps`` steps
   within ``rest_radius`` of its median position; its keyframes collapse to one.

On the Meta-World experts' trajectories the committed experiments trained on, stage 2 changes nothing (every
trajectory of those demonstrations and keyframe replays, pause and via rules: tests/test_keyframes.py holds a
frozen sample, ``benchmarks/keyframe_rests.py --metaworld`` checks them all).
"""

from __future__ import annotations

import numpy as np

REST_RADIUS = 0.003  # m: a rest stays within 3 mm of its median (jitter of 0.5 mm per axis stays well inside)
REST_STEPS = 6  # a rest lasts at least 6 steps (0.2 s at 30 Hz)
REST_NEAR = 3.0  # keyframes within this many radii of a rest, in the steps just before it, are its arrival


def keyframe_indices(ee_pos: np.ndarray, gripper_open: np.ndarray, pause_speed: float = 1e-3,
                     dip_ratio: float = 0.5, window: int = 3, min_gap: int = 8,
                     extra: tuple[int, ...] = (), turn_deg: float | None = None, turn_window: int = 6,
                     turn_min_move: float = 0.02, grasp_gap: int | None = None,
                     rest_radius: float | None = REST_RADIUS, rest_steps: int = REST_STEPS) -> list[int]:
    """Indices of keyframes of a trajectory of T steps: ``pause_keyframes`` (the candidates, every option but the
    last two), then ``one_per_rest`` with ``rest_radius`` and ``rest_steps`` (``rest_radius=None``: stage 1 alone).

    ee_pos (T, 3) end-effector positions (m), gripper_open (T,) 1 = open / 0 = closed -> sorted step indices."""
    keys = pause_keyframes(ee_pos, gripper_open, pause_speed, dip_ratio, window, min_gap, extra, turn_deg,
                           turn_window, turn_min_move, grasp_gap)
    if rest_radius is None:
        return keys
    return one_per_rest(keys, ee_pos, gripper_open, rest_radius, rest_steps, extra, margin=window, near_gap=min_gap)


def pause_keyframes(ee_pos: np.ndarray, gripper_open: np.ndarray, pause_speed: float = 1e-3,
                    dip_ratio: float = 0.5, window: int = 3, min_gap: int = 8,
                    extra: tuple[int, ...] = (), turn_deg: float | None = None, turn_window: int = 6,
                    turn_min_move: float = 0.02, grasp_gap: int | None = None) -> list[int]:
    """Stage 1: candidate keyframes of a trajectory of T steps.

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


def rests(ee_pos: np.ndarray, radius: float = REST_RADIUS, min_steps: int = REST_STEPS) -> list[tuple[int, int]]:
    """The rests of a trajectory (T, 3): maximal runs [s, e] (inclusive) of at least ``min_steps`` steps whose
    positions all lie within ``radius`` of the run's per-axis median c (``|p_i - c| <= radius``).

    Found left to right: a run starts where ``min_steps`` consecutive positions fit around their median; it grows
    forwards (and backwards, not into the previous rest) while the next position lies within ``radius`` of c, c
    re-taken as the median of the grown run until it settles. A rest that touches the previous one with a median
    within ``radius`` of it is the same rest (an arm that settles slowly)."""
    p = np.asarray(ee_pos, np.float64)
    t = len(p)
    found: list[tuple[int, int, np.ndarray]] = []  # (s, e, median [3])
    i, prev = 0, -1
    while i + min_steps <= t:
        c = np.median(p[i:i + min_steps], axis=0)  # [3]
        if np.linalg.norm(p[i:i + min_steps] - c, axis=1).max() > radius:
            i += 1
            continue
        s, e = i, i + min_steps - 1
        for _ in range(3):  # the median of the grown run, re-grown around it
            while e + 1 < t and np.linalg.norm(p[e + 1] - c) <= radius:
                e += 1
            while s - 1 > prev and np.linalg.norm(p[s - 1] - c) <= radius:
                s -= 1
            c_new = np.median(p[s:e + 1], axis=0)
            if np.allclose(c_new, c, rtol=0.0, atol=1e-12):
                break
            c = c_new
        if found and s <= found[-1][1] + 1 and np.linalg.norm(found[-1][2] - c) <= radius:
            s = found.pop()[0]
            c = np.median(p[s:e + 1], axis=0)
        found.append((s, e, c))
        prev, i = e, e + 1
    return [(s, e) for s, e, _ in found]


def one_per_rest(keys: list[int], ee_pos: np.ndarray, gripper_open: np.ndarray, radius: float = REST_RADIUS,
                 min_steps: int = REST_STEPS, extra: tuple[int, ...] = (), margin: int = 3,
                 near_gap: int = 8) -> list[int]:
    """Stage 2: at most one keyframe per rest (``rests``), none at the start pose.

    A keyframe belongs to the rest [s, e] that contains it, else to one it is near: from ``margin`` steps before s
    to ``near_gap`` steps after e (the speed dips of arrival and departure), or in the ``near_gap`` steps before s
    and within ``REST_NEAR`` radii of its median position (a jittered deceleration). Of a rest's keyframes

    - those that change the gripper (from the previous keyframe's state; the first from step 0's), the last step
      and ``extra`` steps always stay (the last step is the trajectory's end: a recording that ends at rest keeps
      its arrival and its last step);
    - if one of them changes the gripper within ``margin`` steps of [s, e], it is the rest's keyframe: the others
      go (the gripper acts where the arm rests);
    - else the first inside [s, e] stays (the arrival; the first near one if none is inside) and the others go;
    - a rest at step 0 (the start pose) keeps none of them.

    keys: stage 1's sorted steps; ee_pos (T, 3); gripper_open (T,) -> the kept steps, sorted."""
    p = np.asarray(ee_pos, np.float64)
    t = len(p)
    spans = rests(p, radius, min_steps)
    if not spans or not keys:
        return list(keys)
    grip = np.asarray(gripper_open) > 0.5
    changes = {k for k, before in zip(keys, [grip[0]] + [grip[k] for k in keys[:-1]]) if grip[k] != before}
    ends = {t - 1} | {int(x) for x in extra if 0 <= x < t}
    centre = [np.median(p[s:e + 1], axis=0) for s, e in spans]
    owner = {k: r for r, (s, e) in enumerate(spans) for k in keys if s <= k <= e}
    for r, (s, e) in enumerate(spans):
        for k in keys:
            if k not in owner and (s - margin <= k <= e + near_gap or (
                    s - near_gap <= k < s and np.linalg.norm(p[k] - centre[r]) <= REST_NEAR * radius)):
                owner[k] = r
    drop: set[int] = set()
    for r, (s, e) in enumerate(spans):
        mine = [k for k in keys if owner.get(k) == r]
        loose = [k for k in mine if k not in changes and k not in ends]
        if s == 0 or any(k in changes and s - margin <= k <= e + margin for k in mine):  # the gripper acts in it
            drop.update(loose)
            continue
        inside = [k for k in loose if s <= k <= e]
        keep = (inside or loose)[:1]  # the arrival
        drop.update(k for k in loose if k not in keep)
    return [k for k in keys if k not in drop]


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

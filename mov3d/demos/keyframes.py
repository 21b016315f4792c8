"""Keyframes of a trajectory, after PerAct/RVT: where the gripper changes, or the end effector pauses."""

from __future__ import annotations

import numpy as np


def keyframe_indices(ee_pos: np.ndarray, gripper_open: np.ndarray, pause_speed: float = 1e-3,
                     dip_ratio: float = 0.5, window: int = 3, min_gap: int = 8,
                     extra: tuple[int, ...] = ()) -> list[int]:
    """Indices of keyframes of a trajectory of T steps.

    ee_pos (T, 3) end-effector positions, gripper_open (T,) 1 = open / 0 = closed. A step is a keyframe when

    - the gripper state differs from the previous step's;
    - the end effector pauses: its speed drops below ``pause_speed`` per step after moving (PerAct), or
      (scripted experts slow down at waypoints without stopping) the speed, smoothed over ``window`` steps, has
      a local minimum below ``dip_ratio`` times the trajectory's peak speed;
    - it is the last step, or listed in ``extra`` (e.g. the first success).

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
    strong = set(np.flatnonzero(change).tolist()) | {t - 1} | {int(e) for e in extra if 0 <= e < t}
    keys: list[int] = []
    for i in sorted(strong | pauses):
        if keys and i - keys[-1] < min_gap:
            if i in strong or change[keys[-1]]:
                keys[-1] = i
            continue
        keys.append(i)
    return keys

"""Open or closed, from a gripper's readings: a threshold with hysteresis, and an idle gripper read as one state.

A joint (``sensor_msgs/JointState``) or a Float topic gives a value per reading; a Franka's ``panda_finger_joint1``
grows as the gripper opens (0.04 m open), a Robotiq 2F-85's ``finger_joint`` as it closes (0.8 rad closed:
``closes_increasing``). Encoders are noisy, and a single threshold at the midpoint of the recording's range reads
noise around it as the gripper opening and closing (an idle gripper whose noise spans its whole range flipped
152 times in 300 readings). So, over the recording's readings v (lo = min v, hi = max v):

- **idle**: the range is noise, hi - lo <= ``IDLE_NOISE`` sigma, sigma the readings' noise estimated robustly from
  successive differences (1.4826 median |v[i+1] - v[i]| / sqrt 2, which the few large steps of a real open or
  close do not move). The whole recording is one state: open, or, with a given threshold, the median reading's side
  of it (a warning says so either way);
- **moving**: threshold t (given, else the midpoint (lo + hi) / 2) with a hysteresis band of ``band`` (a fraction
  of the range) around it — a Schmitt trigger: the state flips to open only above t + band (hi - lo) / 2 and to
  closed only below t - band (hi - lo) / 2; between the two it keeps the previous reading's state (the first
  reading's is the side of t it lies on). Noise smaller than the band never flips it, and a real open or close,
  which crosses the whole range, flips it once, where the value leaves the band.

A ``std_msgs/Bool`` topic is a command: True = closed, False = open; none of this applies.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

GRIPPER_BAND = 0.2  # the hysteresis band: a fifth of the value's range, centred on the threshold
IDLE_NOISE = 12.0  # a range within 12 noise sigmas is an idle gripper's noise (Gaussian noise spans ~6-8 sigma)


@dataclass
class GripperStates:
    """Readings read as open/closed: ``open`` [N] 1.0 / 0.0, and how."""

    open: np.ndarray  # [N] 1.0 open, 0.0 closed
    threshold: float | None  # None: a Bool topic, or an idle gripper without a given threshold
    band: tuple | None  # (below, above): the values that close / open it; None: no hysteresis (Bool, idle)
    idle: bool = False  # the readings' range is noise: one state for the whole recording

    @property
    def flips(self) -> int:
        return int(np.count_nonzero(np.diff(self.open)))


def noise_sigma(values: np.ndarray) -> float:
    """The readings' noise (a standard deviation) from successive differences: 1.4826 median |dv| / sqrt 2."""
    v = np.asarray(values, np.float64)
    return float(1.4826 * np.median(np.abs(np.diff(v))) / np.sqrt(2.0)) if v.size > 1 else 0.0


def gripper_states(values, threshold: float | None = None, closes_increasing: bool = False,
                   is_bool: bool = False, band: float = GRIPPER_BAND) -> GripperStates:
    """Gripper readings [N] (in time order) -> ``GripperStates`` by the rules of the module docstring."""
    v = np.asarray(values, np.float64)
    if is_bool:
        return GripperStates(np.where(v > 0.5, 0.0, 1.0), None, None)  # True = closed
    if v.size == 0:
        return GripperStates(np.ones(0), threshold, None)
    lo, hi = float(v.min()), float(v.max())
    sigma = noise_sigma(v)
    if hi - lo <= max(1e-9, IDLE_NOISE * sigma):
        if threshold is None:
            log.warning("the gripper does not move over the recording (%g..%g, noise %.2g): read as open (pass "
                        "--gripper-threshold to decide)", lo, hi, sigma)
            return GripperStates(np.ones(v.size), None, None, idle=True)
        med = float(np.median(v))
        is_open = med < threshold if closes_increasing else med > threshold
        log.warning("the gripper does not move over the recording (%g..%g): read as %s by --gripper-threshold %g",
                    lo, hi, "open" if is_open else "closed", threshold)
        return GripperStates(np.full(v.size, float(is_open)), float(threshold), None, idle=True)
    t = 0.5 * (lo + hi) if threshold is None else float(threshold)
    half = 0.5 * band * (hi - lo)
    s = -v if closes_increasing else v  # s grows as the gripper opens
    ts = -t if closes_increasing else t
    out = np.empty(v.size)
    state = s[0] > ts
    for i, x in enumerate(s):  # a Schmitt trigger
        if x > ts + half:
            state = True
        elif x < ts - half:
            state = False
        out[i] = float(state)
    below, above = (t - half, t + half)
    return GripperStates(out, t, (below, above))

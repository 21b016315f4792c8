"""The gripper's state from noisy readings (mov3d.demos.ros.gripper): no flicker around the threshold, and a real
open or close flips it once, where it happens."""

import numpy as np

from mov3d.demos.ros.gripper import GRIPPER_BAND, gripper_states, noise_sigma


def _midpoint_flips(v) -> int:
    """The rule before hysteresis: open above the midpoint of the recording's range."""
    t = 0.5 * (v.min() + v.max())
    return int(np.count_nonzero(np.diff(v > t)))


def test_an_idle_gripper_with_encoder_noise_does_not_flip():
    """300 readings of a Franka finger at rest (0.02 m, 10 um of noise): the midpoint sits in the noise."""
    v = 0.02 + np.random.default_rng(0).normal(0.0, 1e-5, 300)
    assert _midpoint_flips(v) > 100  # the flicker the issue saw (152 there)
    g = gripper_states(v)
    assert g.flips == 0 and g.idle and (g.open == 1.0).all() and g.threshold is None
    closed = gripper_states(v, threshold=0.03)  # a given threshold decides an idle gripper's one state
    assert closed.flips == 0 and (closed.open == 0.0).all()


def _open_close_open(noise, seed=1):
    """0.04 m open for 100 readings, closes over 15 onto a 12 mm object, holds 85, opens over 15, 85 open."""
    v = np.r_[np.full(100, 0.04), np.linspace(0.04, 0.012, 15), np.full(85, 0.012), np.linspace(0.012, 0.04, 15),
              np.full(85, 0.04)]
    return v + np.random.default_rng(seed).normal(0.0, noise, v.size), v


def test_a_real_close_and_open_flip_once_each_where_the_value_leaves_the_band():
    noisy, clean = _open_close_open(3e-4)
    g = gripper_states(noisy)
    lo, hi = noisy.min(), noisy.max()
    assert g.band == (0.5 * (lo + hi) - 0.1 * (hi - lo), 0.5 * (lo + hi) + 0.1 * (hi - lo))  # a fifth of the range
    flips = (np.flatnonzero(np.diff(g.open)) + 1).tolist()
    below, above = g.band
    expect_close = int(np.argmax(noisy < below))  # the first reading under the band
    expect_open = 200 + int(np.argmax(noisy[200:] > above))
    assert flips == [expect_close, expect_open] and 100 < expect_close < 115 and 200 < expect_open < 215
    assert (g.open[:expect_close] == 1).all() and (g.open[expect_close:expect_open] == 0).all()
    assert not g.idle and g.flips == 2


def test_noise_around_the_threshold_while_holding_does_not_flip():
    """Closed, then opened a little to the midpoint and held there with noise: one flip (the close), not dozens."""
    v = np.r_[np.full(100, 0.04), np.linspace(0.04, 0.0, 10), np.full(50, 0.0), np.linspace(0.0, 0.02, 5),
              np.full(135, 0.02)] + np.random.default_rng(2).normal(0.0, 3e-4, 300)
    assert _midpoint_flips(v) > 20
    assert gripper_states(v).flips == 1


def test_robotiq_closes_as_its_value_grows():
    v = np.r_[np.zeros(50), np.full(50, 0.8), np.zeros(50)] + np.random.default_rng(3).normal(0, 0.01, 150)
    g = gripper_states(v, closes_increasing=True)
    assert (np.flatnonzero(np.diff(g.open)) + 1).tolist() == [50, 100] and g.open[0] == 1.0


def test_bool_topics_and_the_noise_estimate():
    g = gripper_states(np.array([0.0, 0.0, 1.0, 1.0, 0.0]), is_bool=True)  # True = closed
    assert g.open.tolist() == [1, 1, 0, 0, 1] and g.band is None
    v = np.random.default_rng(4).normal(0, 1e-3, 20000)
    assert abs(noise_sigma(v) / 1e-3 - 1) < 0.05
    assert noise_sigma(np.r_[np.zeros(100), np.ones(100)]) == 0.0  # one step does not move it
    assert GRIPPER_BAND == 0.2

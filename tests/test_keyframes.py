"""The keyframe rule's ``via`` option: via-points where the path bends without pausing, and the gripper acting
where the arm comes to rest (peg-insert-side and pick-place-wall are not replayable without them)."""

import numpy as np
import pytest

from mov3d.demos.keyframes import KEYFRAME_RULES, keyframe_indices, rule_options, via_points
from mov3d.errors import Mov3dError


def _corner_path():
    """Up 30 steps at 1 cm/step, then sideways 30 steps: a 90-degree bend at step 30 and no pause."""
    pos = np.zeros((61, 3))
    pos[:31, 2] = np.linspace(0.0, 0.3, 31)
    pos[31:, 2] = 0.3
    pos[31:, 0] = np.linspace(0.01, 0.3, 30)
    return pos


def test_via_points_find_the_bend_and_only_it():
    pos = _corner_path()
    assert via_points(pos, 45.0, window=4) == [30]
    assert via_points(pos, 95.0, window=4) == []  # the bend is 90 degrees
    # a float64 reference of the angle at the bend: between (0, 0, 0.04) and (0.04, 0, 0) minus the step
    a, b = pos[30] - pos[26], pos[34] - pos[30]
    assert np.degrees(np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b))) == pytest.approx(90.0)


def test_the_pause_rule_misses_the_bend_and_via_keeps_it():
    pos, grip = _corner_path(), np.ones(61)
    assert keyframe_indices(pos, grip) == [60]  # constant speed: no pause, no dip; only the last step
    assert keyframe_indices(pos, grip, **rule_options("via")) == [30, 60]


def test_grasp_gap_moves_an_early_close_to_where_the_arm_rests():
    # descend 30 steps, start closing at step 12 (18 cm up) while still descending, rest from 31 (19 steps on), lift
    pos = np.zeros((50, 3))
    pos[:31, 2] = np.linspace(0.3, 0.0, 31)
    pos[31:35, 2] = 0.0
    pos[35:, 2] = np.linspace(0.0, 0.15, 15)
    grip = np.r_[np.ones(12), np.zeros(38)]
    assert 12 in keyframe_indices(pos, grip)  # the pause rule closes 18 cm above the object
    keys = keyframe_indices(pos, grip, **rule_options("via"))
    assert 12 not in keys and any(30 <= k <= 31 for k in keys) and keys[-1] == 49
    k = next(k for k in keys if 30 <= k <= 31)
    assert grip[k] == 0  # the moved keyframe closes the gripper


def test_rules_are_named_and_the_default_is_unchanged():
    assert rule_options(None) == {} and rule_options("pause") == {}
    assert set(KEYFRAME_RULES) == {"pause", "via"}
    with pytest.raises(Mov3dError, match="one of pause, via"):
        rule_options("bends")


def test_the_via_rule_makes_peg_insert_side_replayable():
    """The expert's own keyframes replayed through the eval controller: 0 of 3 with the pause rule (it closes in
    the air and cuts the corner into the box), 3 of 3 with via (episodes 0-2, where the expert succeeds)."""
    from mov3d.sim.policies import run_keyframe_expert
    from mov3d.sim.metaworld import MetaWorldTask

    sim = MetaWorldTask("peg-insert-side-v3", seed=0)
    via, pause, grasped = [], [], []
    for e in range(3):
        via.append(run_keyframe_expert(sim, e, "via"))
        grasped.append(sim.grasped)  # the grasp stage: the peg held and lifted
        pause.append(run_keyframe_expert(sim, e))
    sim.reset(1_000_000)
    for _ in range(20):
        sim.step(np.zeros(4))
    assert not sim.grasped  # nothing held: no grasp stage
    sim.close()
    assert via == [True, True, True] and pause == [False, False, False] and grasped == [True, True, True]

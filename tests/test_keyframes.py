"""The keyframe rule (mov3d.demos.keyframes): the ``via`` option — via-points where the path bends without pausing,
and the gripper acting where the arm comes to rest (peg-insert-side and pick-place-wall are not replayable without
them) —, one keyframe per rest under pose jitter, and the Meta-World experts' keyframes kept as they were."""

import numpy as np
import pytest
from recordings import START, WAYPOINTS, recorded_rests

from mov3d.demos.keyframes import KEYFRAME_RULES, keyframe_indices, rests, rule_options, via_points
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


# -- rests: one keyframe each, under jitter ----------------------------------------------------------------------------

REST_LENGTHS = {"0.3-0.6 s": (0.3, 0.6), "1 s": (1.0, 1.0), "3 s": (3.0, 3.0)}


@pytest.mark.parametrize("jitter", [("normal", 1e-7), ("normal", 2e-4), ("uniform", 5e-4)])
@pytest.mark.parametrize("rest", list(REST_LENGTHS))
def test_one_keyframe_per_jittered_rest_and_none_at_the_start(rest, jitter):
    """N rests -> N keyframes + the last step (the recording ends at rest), none at the start pose, each waypoint
    within 5 mm of its keyframe; the candidates alone (rest_radius=None, the rule before rests were handled) give
    more, and one near the start pose."""
    n = len(WAYPOINTS)
    for seed in range(3):
        pos, grip, _ = recorded_rests(REST_LENGTHS[rest], jitter, seed)
        steps, g = pos[1:], grip[1:]  # as the importer: frame 0 is the initial observation
        keys = keyframe_indices(steps, g)
        assert len(keys) in (n, n + 1), (seed, keys)
        assert all(np.linalg.norm(steps[k] - START) > 0.005 for k in keys)
        nearest = [np.linalg.norm(steps[keys] - w, axis=1).min() for w in WAYPOINTS]
        assert max(nearest) < 0.005, nearest
        assert sorted(int(np.argmin(np.linalg.norm(WAYPOINTS - steps[k], axis=1))) for k in keys[:n]) == list(range(n))
        before = keyframe_indices(steps, g, rest_radius=None)
        assert len(before) > n + 1


@pytest.mark.parametrize("rule", ["pause", "via"])
def test_a_gripper_change_in_a_rest_is_its_keyframe(rule):
    """The gripper closes in the middle of rest 1 and opens in the middle of rest 4: still one keyframe per rest,
    the two at those rests carrying the change (closed, then open)."""
    pos, grip, spans = recorded_rests((0.5, 1.0), ("normal", 2e-4), seed=4, close=(1, 4))
    steps, g = pos[1:], grip[1:]
    keys = keyframe_indices(steps, g, **rule_options(rule))
    assert len(keys) in (6, 7)
    states = [g[0]] + [g[k] for k in keys]
    assert [i for i in range(1, len(states)) if states[i] != states[i - 1]] == [2, 5]  # keyframes 2 and 5 change it
    for k, rest in ((keys[1], 1), (keys[4], 4)):
        s, e = spans[rest]
        assert s - 1 <= k <= e - 1  # inside that rest (steps are frames - 1)


def test_rests_are_runs_within_the_radius():
    p = np.zeros((40, 3))
    p[10:20, 0] = np.linspace(0.01, 0.1, 10)  # moving 1 cm per step
    p[20:, 0] = 0.1
    p[20:, 1] = 0.001 * np.sin(np.arange(20))  # 1 mm of jitter
    assert rests(p) == [(0, 9), (19, 39)]  # step 19 already lies at the second rest's position
    assert rests(p, radius=0.0005) == [(0, 9)]  # the jittered rest does not fit within 0.5 mm
    assert rests(p[:24]) == [(0, 9)]  # steps 19-23: five steps, fewer than REST_STEPS
    assert rests(np.zeros((5, 3))) == []  # shorter than REST_STEPS


# -- Meta-World's experts keep their keyframes -------------------------------------------------------------------------

#: (task, episode seed, keyframes by the pause rule, by the via rule): computed with the rule before rests were
#: handled (commit 3adb563), on expert trajectories whose final settle (a rest) holds two keyframes (the arrival and
#: the last step) or none; pick-place closes and opens its gripper.
FROZEN = [
    ("button-press-v3", 12000, [20, 60, 71, 80], [20, 60, 71, 80]),
    ("drawer-close-v3", 1000001, [86, 98], [21, 51, 86, 98]),
    ("peg-insert-side-v3", 29000, [24, 38, 84, 107, 151, 160], [13, 38, 61, 84, 107, 123, 151, 160]),
    ("window-open-v3", 10000, [23, 79, 88, 96], [22, 53, 79, 88, 96]),
    ("pick-place-v3", 0, [30, 81], [30, 81]),
]


def test_metaworld_expert_keyframes_are_unchanged():
    """The rest rule leaves the scripted experts' keyframes as they were (benchmarks/keyframe_rests.py --metaworld
    checks every trajectory of the committed experiments: 1,114, both rules)."""
    from mov3d.sim import make_task
    from mov3d.sim.episodes import rollout_expert

    exercised = 0
    for task, seed, pause, via in FROZEN:
        sim = make_task("metaworld", task, 0, ("corner",), 32)
        r = rollout_expert(sim, seed)
        sim.close()
        ee, grip = r.ee, r.grip
        assert r.success is not None
        assert keyframe_indices(ee, grip) == pause, task
        assert keyframe_indices(ee, grip, **rule_options("via")) == via, task
        exercised += any(sum(s - 3 <= k <= e for k in pause) > 1 for s, e in rests(ee))
    assert exercised == 4  # four of them end in a rest holding two keyframes: its arrival and the last step

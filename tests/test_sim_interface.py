"""The simulator interface (mov3d.sim.base.Simulator) and its registry: every simulator conforms; Meta-World behind it
drives episodes exactly as it did before the interface (outcomes and end poses frozen from 3adb563's code)."""

import numpy as np
import pytest
import torch

from mov3d.errors import Mov3dError
from mov3d.sim import SIMULATORS, default_cameras, make_task, require_sim
from mov3d.sim.base import CameraFrame, Simulator, policy_cloud
from mov3d.sim.episodes import EVAL_SEED_OFFSET, rollout_expert
from mov3d.sim.policies import parse_policy

#: A tiny policy (finetune_tiny, torch seed 2, tasks reach-v3 + button-press-v3) and the controls, episodes 0-1 of
#: sim seed 0, as run by mov3d at 3adb563 (before the interface: sim.evaluate.run_policy, run_keyframe_expert,
#: run_noop): the outcome and the end effector's position (m) after each episode. (Torch seed 0's policy predicts
#: points beyond the workspace, which predict_point now keeps inside it: its poses differ by design.)
BEFORE = {
    "reach-v3": [{"policy": 0, "ee": [-0.067437, 0.5655, 0.16303], "keyframe": 1, "kee": [0.017452, 0.849962, 0.104295],
                  "noop": 0, "nee": [-3.8e-05, 0.600301, 0.151188]},
                 {"policy": 0, "ee": [-0.067437, 0.5655, 0.16303], "keyframe": 1, "kee": [-0.062626, 0.857462, 0.049313],
                  "noop": 0, "nee": [-3.8e-05, 0.600301, 0.151188]}],
    "button-press-v3": [{"policy": 0, "ee": [0.167391, 0.405064, 0.003804], "keyframe": 1,
                         "kee": [0.028189, 0.689784, 0.006521], "noop": 0, "nee": [-8e-06, 0.40015, 0.15125]},
                        {"policy": 0, "ee": [0.167391, 0.405064, 0.003804], "keyframe": 1,
                         "kee": [0.057871, 0.706162, 0.00726], "noop": 0, "nee": [-8e-06, 0.40015, 0.15125]}],
}


def _tiny_policy(tmp_path, tasks):
    from mov3d.config import load_recipe
    from mov3d.policy import load
    from mov3d.policy.io import save_policy
    from mov3d.policy.rvt import MultiviewPolicy, PolicyConfig

    recipe = load_recipe("finetune_tiny")
    torch.manual_seed(2)
    model = MultiviewPolicy(PolicyConfig.from_recipe(recipe, tasks))
    save_policy(tmp_path / "run", model, {"kind": "none"}, recipe)
    return load(tmp_path / "run")


def test_metaworld_behind_the_interface_drives_episodes_as_before(tmp_path):
    torch.set_num_threads(1)
    pol = _tiny_policy(tmp_path, ("reach-v3", "button-press-v3"))
    got = {}
    for task in BEFORE:
        sim = make_task("metaworld", task, 0)
        rows = []
        for e in range(2):
            row = {"policy": int(parse_policy(str(tmp_path / "run")).runner(sim, task, pol, max_decisions=4)(e)),
                   "ee": sim.ee_pos.round(6).tolist()}
            row["keyframe"], row["kee"] = int(parse_policy("keyframe-expert").runner(sim, task)(e)), sim.ee_pos.round(6).tolist()
            row["noop"], row["nee"] = int(parse_policy("noop").runner(sim, task)(e)), sim.ee_pos.round(6).tolist()
            rows.append(row)
        sim.close()
        got[task] = rows
    for task, rows in BEFORE.items():
        for want, have in zip(rows, got[task]):
            assert {k: want[k] for k in ("policy", "keyframe", "noop")} == {k: have[k] for k in ("policy", "keyframe", "noop")}
            for k in ("ee", "kee", "nee"):
                np.testing.assert_allclose(have[k], want[k], atol=2e-6)  # the frozen values' rounding


@pytest.mark.parametrize("name", sorted(SIMULATORS))
def test_every_simulator_conforms_to_the_interface(name):
    from mov3d.sim.evaluate import goal_offset
    """Seeded episodes (the same seed, the same scene; another seed, another), calibrated frames in mov3d's camera
    convention, the pose, a controller step that moves the end effector towards a target, the expert, the grasp
    stage."""
    from mov3d.sim import default_tasks

    task = default_tasks(name)[0]
    sim = make_task(name, task, 0, size=64)
    try:
        assert isinstance(sim, Simulator) and sim.sim_name == name and sim.cameras == default_cameras(name)
        sim.reset(EVAL_SEED_OFFSET)
        frames = sim.observe()
        assert [f.name for f in frames] == list(sim.cameras)
        for f in frames:
            assert isinstance(f, CameraFrame) and f.rgb.shape == (64, 64, 3) and f.rgb.dtype == np.uint8
            assert f.depth.shape == (64, 64) and f.depth.dtype == np.float32
            assert np.allclose(f.intrinsics[:2, 2], 32) and np.allclose(f.extrinsics[3], [0, 0, 0, 1])
            R = f.extrinsics[:3, :3]
            assert np.allclose(R @ R.T, np.eye(3), atol=1e-6)
        q = sim.ee_quat
        assert q.shape == (4,) and abs(np.linalg.norm(q) - 1) < 1e-6 and sim.ee_pos.shape == (3,)
        xyz, rgb = policy_cloud(sim)
        b = np.asarray(sim.default_bounds(), np.float32).reshape(2, 3)
        assert len(xyz) > 100 and ((xyz >= b[0]) & (xyz <= b[1])).all() and rgb.dtype == np.uint8
        first = sim.observe()[0].rgb
        sim.reset(EVAL_SEED_OFFSET)
        assert np.array_equal(sim.observe()[0].rgb, first)  # the same seed: the same scene
        sim.reset(EVAL_SEED_OFFSET + 1)
        assert not np.array_equal(sim.observe()[0].rgb, first)  # another seed: another layout
        start = sim.ee_pos
        goal = start + np.array([0.05, 0.0, 0.0])
        for _ in range(10):
            sim.step(sim.move_action(goal, q, True))
        assert np.linalg.norm(sim.ee_pos - goal) < np.linalg.norm(start - goal) - 0.02  # the controller moves there
        assert sim.gripper_open_of(sim.hold_action(True)) and not sim.gripper_open_of(sim.hold_action(False))
        assert not sim.grasped
        r = rollout_expert(sim, EVAL_SEED_OFFSET)
        assert r.success is not None and len(r.actions) == len(r.ee) == len(r.quat) == len(r.grip) <= sim.max_steps
        off = goal_offset(sim)  # where the episode ended: the object minus the goal, recorded per episode by eval
        assert len(off) == 3 and np.allclose(off, sim.obj_pos - sim.goal_pos, atol=5e-5)
        if name == "robosuite":  # the expert's nut sits on the peg: within robosuite's 3 cm of its axis
            assert np.hypot(off[0], off[1]) < 0.03
    finally:
        sim.close()


def test_the_registry_refuses_what_it_does_not_have():
    with pytest.raises(Mov3dError, match="--sim gazebo: choose one of metaworld"):
        require_sim("gazebo")
    with pytest.raises(Mov3dError, match="unknown Meta-World task"):
        make_task("metaworld", "fly-v3")


def test_a_policy_spec_is_parsed_once():
    assert parse_policy("expert").control and parse_policy("noop").kind == "noop"
    kf = parse_policy("keyframe-expert:via")
    assert kf.kind == "keyframe-expert" and kf.rule == "via" and kf.name == "keyframe-expert:via"
    assert parse_policy("keyframe-expert").name == "keyframe-expert"
    ol = parse_policy("open-loop:/d")
    assert ol.kind == "open-loop" and str(ol.demos) == "/d" and ol.control
    run = parse_policy("runs/ft-s0")
    assert run.kind == "run" and not run.control and str(run.run) == "runs/ft-s0"
    with pytest.raises(Mov3dError, match="one of pause, via"):
        parse_policy("keyframe-expert:bends")
    with pytest.raises(Mov3dError, match="name the demonstrations folder"):
        parse_policy("open-loop:")
    hm = parse_policy("keyframe-expert:heatmap=56")
    assert hm.kind == "keyframe-expert" and hm.heatmap == 56 and hm.rule is None and hm.control
    assert hm.name == "keyframe-expert:heatmap=56"  # a control of its own in the tables
    with pytest.raises(Mov3dError, match="heatmap size in pixels"):
        parse_policy("keyframe-expert:heatmap=fine")


def test_the_heatmap_decoded_replay_moves_each_target_to_what_the_heatmaps_express():
    """keyframe-expert:heatmap=N: a target decoded from its own training heatmaps lands within half a heatmap pixel
    of it per axis (56 px over robosuite's 0.70 m cube: 0.63 cm) and, at 224 px, four times closer; generic points
    do move (the quantisation the control measures), orientation and gripper are kept."""
    from mov3d.sim.episodes import Target
    from mov3d.sim.policies import heatmap_decoded
    from mov3d.sim.robosuite_tasks import WORKSPACE_BOUNDS

    b = np.asarray(WORKSPACE_BOUNDS).reshape(2, 3)
    rng = np.random.default_rng(0)
    q = np.array([0.0, 1.0, 0.0, 0.0])
    plan = [Target(b[0] + (b[1] - b[0]) * (0.1 + 0.8 * rng.random(3)), q, bool(i % 2)) for i in range(12)]
    pixel = (b[1] - b[0]).max() / 56  # the views' cube (the bounds' largest side) over 56 px
    err = {n: np.array([d.position - t.position for d, t in zip(heatmap_decoded(plan, WORKSPACE_BOUNDS, n), plan)])
           for n in (56, 224)}
    assert np.abs(err[56]).max() <= 0.5 * pixel + 1e-3
    assert np.abs(err[56]).mean() > 0.1 * pixel  # not a pass-through: the pixel grid moves generic targets
    assert np.abs(err[224]).max() <= 0.5 * pixel / 4 + 1e-3 and np.abs(err[224]).mean() < np.abs(err[56]).mean() / 2
    decoded = heatmap_decoded(plan, WORKSPACE_BOUNDS, 56)
    assert all(np.array_equal(d.quaternion, q) and d.gripper_open == t.gripper_open for d, t in zip(decoded, plan))


def test_a_simulator_left_open_exits_without_a_traceback():
    """A script that never closes its simulator (an error mid-evaluation does the same) ends without MuJoCo's EGL
    context printing "Exception ignored in: ... GLContext.__del__" at interpreter exit."""
    import subprocess
    import sys

    code = ("from mov3d.sim import make_task\n"
            "s = make_task('metaworld', 'reach-v3', 0, size=32); s.reset(1_000_000); s.observe()\n"
            "t = make_task('metaworld', 'reach-v3', 0, size=32); t.observe(); t.close()\n"
            "print('done')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "done", out.stderr[-2000:]
    assert "Exception ignored" not in out.stderr and "Traceback" not in out.stderr, out.stderr[-2000:]

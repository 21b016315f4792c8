"""Demonstrations, the RLBench reader, Meta-World cameras, the policy, LAMB, and generate -> finetune -> eval."""

import io
import pickle
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from mov3d.demos.format import episode_folders, pack_depth, read_episode, unpack_depth
from mov3d.demos.keyframes import keyframe_indices
from mov3d.demos.rlbench import SafeUnpickler, load_pickle, observations_of
from mov3d.policy.lamb import Lamb
from mov3d.policy.rvt import MultiviewPolicy, PolicyConfig, heatmap_targets, predict_point
from mov3d.policy.views import augment, render_policy_views
from mov3d.render import render_views

BOUNDS = (-0.55, 0.25, -0.05, 0.55, 1.05, 0.55)


def test_keyframes_on_a_synthetic_trajectory():
    # move 10 steps, stop for 5 (pause), close the gripper at step 20, move on to step 35
    pos = np.zeros((36, 3))
    pos[:11, 0] = np.linspace(0, 0.5, 11)
    pos[11:16, 0] = 0.5
    pos[16:, 0] = 0.5 + np.linspace(0, 0.3, 20)
    grip = np.r_[np.ones(20), np.zeros(16)]
    keys = keyframe_indices(pos, grip, min_gap=5)
    assert 11 in keys and 20 in keys and keys[-1] == 35
    assert keyframe_indices(pos, np.ones(36), min_gap=5) == [11, 35]


def test_a_pause_right_after_a_gripper_change_is_the_grasp_keyframe():
    # descend 20 steps, start closing at step 14 while still descending, come to rest at step 20, lift
    pos = np.zeros((40, 3))
    pos[:21, 2] = np.linspace(0.2, 0.0, 21)
    pos[21:, 2] = np.linspace(0.0, 0.2, 19)
    pos[20] = pos[21] = 0.0
    grip = np.r_[np.ones(14), np.zeros(26)]
    keys = keyframe_indices(pos, grip, min_gap=8)
    assert 14 not in keys and any(19 <= k <= 21 for k in keys) and keys[-1] == 39


def _fake_rlbench_pickle(obs_count=3) -> bytes:
    """An RLBench-like Demo pickled with stand-in classes that exist only while pickling."""
    demo_mod, obs_mod = types.ModuleType("rlbench.demo"), types.ModuleType("rlbench.backend.observation")

    class Demo:
        def __init__(self, obs):
            self._observations, self.random_seed = obs, 7

    class Observation:
        def __init__(self, **kw):
            self.__dict__.update(kw)

    Demo.__module__, Demo.__qualname__ = "rlbench.demo", "Demo"
    Observation.__module__, Observation.__qualname__ = "rlbench.backend.observation", "Observation"
    demo_mod.Demo, obs_mod.Observation = Demo, Observation
    saved = {k: sys.modules.get(k) for k in ("rlbench", "rlbench.demo", "rlbench.backend", "rlbench.backend.observation")}
    sys.modules.update({"rlbench": types.ModuleType("rlbench"), "rlbench.demo": demo_mod,
                        "rlbench.backend": types.ModuleType("rlbench.backend"), "rlbench.backend.observation": obs_mod})
    try:
        misc = {"front_camera_intrinsics": np.eye(3), "front_camera_extrinsics": np.eye(4),
                "front_camera_near": 0.1, "front_camera_far": 3.0}
        obs = [Observation(gripper_pose=np.r_[0.1 * i, 0, 0, 0, 0, 0, 1.0], gripper_open=float(i < 2),
                           joint_velocities=np.zeros(7), misc=misc) for i in range(obs_count)]
        return pickle.dumps(Demo(obs), protocol=4)
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


def test_restricted_unpickler_loads_rlbench_demo_and_refuses_code():
    assert "rlbench" not in sys.modules
    obj = SafeUnpickler(io.BytesIO(_fake_rlbench_pickle())).load()
    obs = observations_of(obj)
    assert len(obs) == 3 and np.allclose(obs[2]["gripper_pose"][:3], [0.2, 0, 0]) and obs[0]["misc"]["front_camera_far"] == 3.0

    class Evil:
        def __reduce__(self):
            return (__import__("os").system, ("echo pwned > /tmp/mov3d-pwned",))

    with pytest.raises(pickle.UnpicklingError, match="refused"):
        SafeUnpickler(io.BytesIO(pickle.dumps(Evil()))).load()
    assert not Path("/tmp/mov3d-pwned").exists()
    for payload in (pickle.dumps(print), b"cbuiltins\neval\n(S'1+1'\ntR."):
        with pytest.raises(pickle.UnpicklingError):
            SafeUnpickler(io.BytesIO(payload)).load()


def test_rlbench_episode_folders_both_layouts_and_numeric_frame_order(tmp_path):
    n = 12  # frames 0..11: "10.png" must come after "9.png"
    for layout in ("taskA/all_variations/episodes/episode0", "taskB/variation0/episodes/episode3"):
        ep = tmp_path / layout
        ep.mkdir(parents=True)
        (ep / "low_dim_obs.pkl").write_bytes(_fake_rlbench_pickle(n))
        (ep / "variation_descriptions.pkl").write_bytes(pickle.dumps(["do the thing"]))
        for cam in ("front_rgb", "front_depth"):
            (ep / cam).mkdir()
        for i in range(n):
            Image.fromarray(np.full((8, 8, 3), i, np.uint8)).save(ep / "front_rgb" / f"{i}.png")
            d = np.full((8, 8), 0.5 + 0.1 * i)
            Image.fromarray(pack_depth(d, 0.1, 3.0)).save(ep / "front_depth" / f"{i}.png")
    folders = list(episode_folders(tmp_path))
    assert [f.parents[2].name for f in folders] == ["taskA", "taskB"]
    ep = read_episode(folders[0])
    assert ep.task == "taskA" and ep.description == "do the thing" and len(ep.frames) == n
    assert [int(f.cameras["front"]["rgb"][0, 0, 0]) for f in ep.frames] == list(range(n))
    np.testing.assert_allclose(ep.frames[11].cameras["front"]["depth"], 0.5 + 1.1, atol=1e-6)
    assert 2 in ep.keyframes  # the gripper closes at frame 2


def test_depth_packing_round_trip():
    d = np.random.default_rng(0).uniform(0.2, 2.9, (16, 16))
    np.testing.assert_allclose(unpack_depth(pack_depth(d, 0.1, 3.0), 0.1, 3.0), d, atol=3.0 / 2**24 * 2)


@pytest.mark.parametrize("v", [3, 5, 7])
def test_policy_forward_backward_any_number_of_views(v):
    """Any number of views. Shapes; finite, non-flat values; each token's head output lands on its own 4 x 4 block
    of the heatmap (pixel shuffle); a sample's outputs do not depend on the rest of its batch; the joint attention
    sees the views as a set told apart by their names (images and names permuted together permute the heatmaps and
    keep the gripper; names alone permuted change them); the task id matters; and the gradient reaches every
    trainable parameter — in the view-embedding table, exactly the rows of the views used."""
    views = ("top", "front", "back", "left", "right", "top_front_left", "top_back_right")[:v]
    torch.manual_seed(0)
    m = MultiviewPolicy(PolicyConfig(views=views, dim=32, heads=2, tasks=("a", "b")))
    g = torch.Generator().manual_seed(v)
    rgb = torch.randint(0, 255, (2, v, 3, 224, 224), dtype=torch.uint8, generator=g)
    dep = torch.randint(0, 65535, (2, v, 224, 224), dtype=torch.int32, generator=g)
    task = torch.tensor([0, 1])
    head = []
    hook = m.heat.register_forward_hook(lambda mod, inp, out: head.append(out.detach()))
    o = m.predict(rgb, dep, task, views)
    hook.remove()
    heat, grip = o["heatmap"], o["gripper"]
    assert heat.shape == (2, v, 56, 56) and grip.shape == (2, 2) and "rotation" not in o
    assert torch.isfinite(heat).all() and torch.isfinite(grip).all()
    assert heat.flatten(-2).std(-1).min() > 1e-3  # no view's heatmap is flat
    # pixel shuffle: token (i, j) of the 14 x 14 grid predicts cells [4i:4i+4, 4j:4j+4], row-major within the block
    h = head[0].reshape(2, v, 14, 14, 4, 4)  # [B, V, i, j, a, c]
    assert torch.equal(heat.detach().reshape(2, v, 14, 4, 14, 4).permute(0, 1, 2, 4, 3, 5), h)

    with torch.no_grad():
        alone = m.predict(rgb[1:], dep[1:], task[1:], views)  # sample 1 without sample 0
        perm = list(range(v))[::-1]
        permuted = m.predict(rgb[:, perm], dep[:, perm], task, tuple(views[i] for i in perm))
        renamed = m.predict(rgb, dep, task, tuple(views[i] for i in perm))
        other_task = m.predict(rgb, dep, task.flip(0), views)
    close = dict(atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(alone["heatmap"][0], heat[1].detach(), **close)
    torch.testing.assert_close(alone["gripper"][0], grip[1].detach(), **close)
    torch.testing.assert_close(permuted["heatmap"], heat[:, perm].detach(), **close)
    torch.testing.assert_close(permuted["gripper"], grip.detach(), **close)
    assert (renamed["heatmap"] - heat).abs().max() > 1e-2  # the view embeddings tell the views apart
    assert (other_task["gripper"] - grip).abs().max() > 1e-3 and (other_task["heatmap"] - heat).abs().max() > 1e-3

    (heat.mean() + grip.mean()).backward()
    for name, prm in m.named_parameters():
        assert prm.grad is not None and torch.isfinite(prm.grad).all(), name
        if name != "view_embed.weight":
            assert prm.grad.abs().sum() > 0, name
    used = torch.zeros(len(m.view_names), dtype=torch.bool)
    used[m.view_index(views)] = True
    row_grad = m.view_embed.weight.grad.abs().sum(-1)  # [known views]
    assert (row_grad[used] > 0).all() and (row_grad[~used] == 0).all() and (~used).any()


def test_policy_config_defaults_are_base_toml_and_from_recipe_builds_the_same_fields():
    """One source of defaults: PolicyConfig's recipe-backed fields are exactly base.toml's [policy] keys,
    ``PolicyConfig()`` equals the base recipe's config, and a policy.json written before the defaults moved
    (this config dict, as mov3d wrote it) loads to the same config."""
    import json
    from dataclasses import fields

    from mov3d.config import load_recipe

    base = load_recipe("base")
    backed = {f.name: f.metadata["recipe"] for f in fields(PolicyConfig) if "recipe" in f.metadata}
    assert backed == {k: f"policy.{k}" for k in base["policy"]}
    assert {f.name for f in fields(PolicyConfig)} - set(backed) == {"patch_size", "tasks", "extra"}
    assert PolicyConfig() == PolicyConfig.from_recipe(base, ())
    assert PolicyConfig().bounds == tuple(base["policy"]["bounds"]) == BOUNDS
    rl = load_recipe("finetune_rlbench", ["policy.dim=48"])
    cfg = PolicyConfig.from_recipe(rl, ["t1", "t2"])
    assert (cfg.dim, cfg.tasks, cfg.bounds, cfg.views) == (48, ("t1", "t2"), tuple(rl["policy"]["bounds"]),
                                                           tuple(rl["policy"]["views"]))
    assert PolicyConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    written = {"bounds": [-0.55, 0.25, -0.05, 0.55, 1.05, 0.55], "dim": 32, "encoder_mode": "finetune", "extra": {},
               "heads": 2, "heatmap_size": 56, "img_size": 112, "joint_depth": 1, "patch_size": 16,
               "per_view_depth": 1, "rot_bins": 0, "tasks": ["reach-v3"], "use_depth": True,
               "views": ["top", "front", "back", "left", "right"]}
    old = PolicyConfig.from_dict(written)  # no rot_features: its rotation head (none here) would read the pooled tokens
    assert old == PolicyConfig(img_size=112, dim=32, heads=2, joint_depth=1, tasks=("reach-v3",), rot_features="pooled")
    assert old.to_dict() == {**written, "rot_features": "pooled"}
    assert isinstance(old.views, tuple) and isinstance(old.bounds, tuple)


def test_policy_with_geolink_encoder_fuses_and_freezes():
    from mov3d.models.io import Encoder
    from mov3d.models.geolink import GeoLinkConfig

    for mode in ("frozen", "finetune"):
        enc = Encoder(GeoLinkConfig(img_size=112, embed_dim=32, depth=1, num_heads=2))
        m = MultiviewPolicy(PolicyConfig(dim=32, heads=2, tasks=("a",), encoder_mode=mode), enc)
        o = m.predict(torch.randint(0, 255, (1, 5, 3, 224, 224), dtype=torch.uint8), torch.zeros(1, 5, 224, 224, dtype=torch.int32),
              torch.tensor([0]), ("top", "front", "back", "left", "right"))
        o["heatmap"].sum().backward()
        assert m.fuse.weight.grad.abs().sum() > 0
        if mode == "frozen":
            assert all(p.grad is None for p in enc.parameters())
        else:  # joint finetuning (the default): the policy's loss reaches the encoder
            assert PolicyConfig().encoder_mode == "finetune"
            assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in enc.parameters())


def test_translation_head_argmax_round_trips_a_known_point():
    cams = render_views(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), bounds=BOUNDS).cameras
    for p in ([0.1, 0.7, 0.2], [-0.3, 0.4, 0.05], [0.4, 0.95, 0.45]):
        pt = torch.tensor([p])
        logits = torch.log(heatmap_targets(pt, cams, 56)[0] + 1e-12)
        assert torch.linalg.norm(predict_point(logits, cams, BOUNDS) - pt[0]) < 0.015  # < one heatmap cell (2 cm)


def test_predict_point_stays_inside_the_bounds():
    """A heatmap peaked at a boundary or beyond it (up to 1.3 coarse steps, as `act` was seen to return): the point
    is the nearest in-bounds one to the peak, never outside; random heatmaps stay inside too."""
    cams = render_views(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), bounds=BOUNDS).cameras
    lo, hi = np.array(BOUNDS[:3]), np.array(BOUNDS[3:])
    step = (hi - lo) / 23  # the coarse grid's step
    for p in ([0.1, lo[1], 0.2], [0.1, lo[1] - 1.3 * step[1], 0.2], [hi[0] + 0.5 * step[0], 0.6, hi[2] + step[2]]):
        pt = torch.tensor([p], dtype=torch.float32)
        logits = torch.log(heatmap_targets(pt, cams, 56)[0] + 1e-12)
        got = predict_point(logits, cams, BOUNDS).numpy()
        assert (got >= lo).all() and (got <= hi).all(), (p, got)
        assert np.linalg.norm(got - np.clip(p, lo, hi)) < 0.015, (p, got)  # the nearest in-bounds point, < a cell
    g = torch.Generator().manual_seed(0)
    for _ in range(10):
        got = predict_point(torch.randn(5, 56, 56, generator=g) * 5, cams, BOUNDS).numpy()
        assert (got >= lo).all() and (got <= hi).all()


def test_augmentation_moves_points_and_target_together():
    rng = np.random.default_rng(0)
    xyz = rng.uniform([-0.4, 0.4, 0.0], [0.4, 0.9, 0.3], (500, 3)).astype(np.float32)
    target = xyz[17].astype(np.float64)
    a, t = augment(xyz, target, BOUNDS, np.random.default_rng(1))
    np.testing.assert_allclose(a[17], t, atol=1e-5)
    assert np.abs(a - xyz).max() > 0.01
    rgb, dep, _ = render_policy_views(xyz, np.zeros((500, 3), np.uint8), BOUNDS, blank=True)
    assert (dep == 0).all() and rgb.shape == (5, 224, 224, 3)


def test_lamb_matches_a_reference_update():
    torch.manual_seed(0)
    p = torch.nn.Parameter(torch.randn(5, 3))
    ref = p.detach().clone().double()
    opt = Lamb([p], lr=0.1, betas=(0.9, 0.99), eps=1e-6, weight_decay=0.01)
    m = torch.zeros_like(ref)
    v = torch.zeros_like(ref)
    for t in range(1, 4):
        g = torch.randn(5, 3)
        p.grad = g.clone()
        opt.step()
        g = g.double()
        m = 0.9 * m + 0.1 * g
        v = 0.99 * v + 0.01 * g * g
        u = (m / (1 - 0.9**t)) / ((v / (1 - 0.99**t)).sqrt() + 1e-6) + 0.01 * ref
        ref = ref - 0.1 * (ref.norm() / u.norm()) * u
        assert torch.allclose(p.detach().double(), ref, atol=1e-5)


def test_metaworld_backprojection_lands_on_the_goal():
    from mov3d.sim import make_task
    from mov3d.sim.base import policy_cloud

    sim = make_task("metaworld", "reach-v3", seed=0)
    sim.reset(3)
    xyz, rgb = policy_cloud(sim)
    magenta = (rgb[:, 0] > 200) & (rgb[:, 1] < 80) & (rgb[:, 2] > 200)
    assert magenta.sum() > 20
    assert np.linalg.norm(xyz[magenta].mean(0) - sim.goal_pos) < 0.02  # the goal sphere's visible surface
    sim.close()


def test_expert_keyframes_replayed_by_the_eval_controller_succeed():
    """The controller of `mov3d eval` (move, then actuate; grasps from above) reaches what the demos label: the
    expert's keyframes of pick-place, replayed as targets, pick and place the puck."""
    from mov3d.sim import make_task
    from mov3d.sim.episodes import EVAL_SEED_OFFSET, Target, rollout_expert
    from mov3d.sim.policies import run_open_loop

    sim = make_task("metaworld", "pick-place-v3", seed=0)
    wins = 0
    for e in range(2):
        r = rollout_expert(sim, EVAL_SEED_OFFSET + e)
        assert r.success is not None and len(r.ee) == r.success + 21  # settled 20 steps past the first success
        plan = [Target(r.ee[k], None, bool(r.grip[k] == 1)) for k in keyframe_indices(r.ee, r.grip)]
        wins += run_open_loop(sim, e, plan)  # the same reset, the eval controller, this episode's own keyframes
    sim.close()
    assert wins == 2


@pytest.mark.slow
def test_demo_generation_resumes_to_the_same_episodes(tmp_path):
    import json

    from mov3d.sim.generate import generate_demos

    generate_demos(["reach-v3"], 1, tmp_path / "a", seed=0)
    generate_demos(["reach-v3"], 2, tmp_path / "a", seed=0)  # resumed: episode 0 kept, episode 1 added
    generate_demos(["reach-v3"], 2, tmp_path / "b", seed=0)
    for n in range(2):
        rel = f"reach-v3/all_variations/episodes/episode{n}/meta.json"
        a, b = (json.loads((tmp_path / x / rel).read_text()) for x in "ab")
        assert a == b and a["episode_seed"] == 1000 * n + 0


def test_metaworld_scenes_are_deterministic_coloured_toscene_npz(tmp_path):
    from mov3d.ingest.toscene import read_toscene_npz
    from mov3d.sim.scenes import scene_path, write_scenes

    s = write_scenes(tmp_path / "a", ["reach-v3"], per_task=2, seed=0)
    assert s.written == 2 and not s.failures
    again = write_scenes(tmp_path / "a", ["reach-v3"], per_task=2, seed=0)
    assert again.written == 0 and again.skipped == 2  # resumable
    write_scenes(tmp_path / "b", ["reach-v3"], per_task=1, seed=0)
    a0, b0 = scene_path(tmp_path / "a", "reach-v3", 0), scene_path(tmp_path / "b", "reach-v3", 0)
    assert a0.read_bytes() == b0.read_bytes()  # same arguments, same bytes
    assert a0.read_bytes() != scene_path(tmp_path / "a", "reach-v3", 1).read_bytes()
    with np.load(a0) as z:
        assert sorted(z.files) == ["color", "xyz"] and z["xyz"].dtype == np.float32 and z["color"].dtype == np.uint8
    xyz, rgb, labels, _ = read_toscene_npz(a0)  # what `mov3d ingest toscene` reads
    assert len(xyz) > 10_000 and not labels
    lo, hi = np.array(BOUNDS[:3]), np.array(BOUNDS[3:])
    assert ((xyz >= lo - 1e-6) & (xyz <= hi + 1e-6)).all()  # cropped to the policy's workspace
    assert len(np.unique(rgb, axis=0)) > 50  # MuJoCo material colours, not one flat colour
    magenta = (rgb[:, 0] > 200) & (rgb[:, 1] < 80) & (rgb[:, 2] > 200)
    assert magenta.sum() > 10  # the goal marker is in the corpus too


@pytest.mark.slow
@pytest.mark.timeout(500)
def test_generate_finetune_eval_end_to_end(tmp_path):
    from typer.testing import CliRunner

    from mov3d.cli import cli

    r = CliRunner()
    demos = tmp_path / "demos"
    res = r.invoke(cli, ["demos", "generate", "--sim", "metaworld", "--tasks", "reach-v3,button-press-v3",
                         "--episodes", "2", "--out", str(demos), "--seed", "0"])
    assert res.exit_code == 0, res.output
    assert len(list(episode_folders(demos))) == 4
    res = r.invoke(cli, ["demos", "info", str(demos)])
    assert res.exit_code == 0 and "reach-v3: 2 episodes" in res.output
    run = tmp_path / "ft"
    res = r.invoke(cli, ["train", "finetune", "--demos", str(demos), "--encoder", "scratch", "--config", "finetune_tiny",
                         "--out", str(run), "--max-steps", "4"])
    assert res.exit_code == 0, res.output
    assert (run / "policy.safetensors").exists() and (run / "policy.json").exists() and "translation error" in res.output
    res = r.invoke(cli, ["train", "finetune", "--demos", str(demos), "--encoder", "scratch", "--config", "finetune_tiny",
                         "--out", str(run), "--max-steps", "6", "--resume"])
    assert res.exit_code == 0, res.output
    ev = tmp_path / "eval"
    res = r.invoke(cli, ["eval", "--sim", "metaworld", "--policy", f"{run},open-loop:{demos}", "--tasks", "reach-v3",
                         "--episodes", "2", "--seed", "0", "--out", str(ev)])
    assert res.exit_code == 0, res.output
    table = (ev / "results.md").read_text()
    assert "| expert | none | 100%" in table and "| noop | none |" in table and "| ft | none |" in table
    assert "| open-loop | none |" in table
    rows = (ev / "results.csv").read_text().splitlines()
    assert rows[0] == "policy,perturbation,task,successes,episodes,rate,ci95_low,ci95_high" and len(rows) == 1 + 4 * 2
    res = r.invoke(cli, ["results", str(ev), "--out", str(tmp_path / "tables")])  # the tables over eval outputs
    assert res.exit_code == 0, res.output
    assert "| ft | 0 | " in (tmp_path / "tables" / "results.md").read_text()  # condition ft, training seed 0

    from mov3d.sim.policies import mean_keyframe_plan

    plan = mean_keyframe_plan(demos, "reach-v3")  # the blind baseline: the average demonstration's keyframes
    eps = [read_episode(f) for f in episode_folders(demos) if "reach-v3" in str(f)]
    assert len(plan) == len(eps[0].keyframes) == len(eps[1].keyframes)
    want = np.mean([ep.frames[ep.keyframes[-1]].gripper_pose[:3] for ep in eps], axis=0)
    assert np.allclose(plan[-1].position, want) and plan[-1].gripper_open  # reach keeps the gripper open

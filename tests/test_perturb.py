"""COLOSSEUM's perturbation factors in Meta-World (mov3d.sim.perturb) and `mov3d eval --perturb`."""

import hashlib
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from mov3d.errors import Mov3dError
from mov3d.sim.perturb import FACTORS, PALETTE, Perturbation, load_user_textures, parse_conditions, procedural_texture

EP = 1_000_003  # an evaluation episode seed
VISUAL = ("mo_color", "mo_texture", "ro_color", "ro_texture", "table_color", "table_texture", "light_color",
          "background_texture", "camera_pose")


def _images(sim, depth=False):
    return [f.rgb.copy() for f in sim.observe()] + ([f.depth.copy() for f in sim.observe()] if depth else [])


def _digest(images) -> str:
    h = hashlib.sha256()
    for im in images:
        h.update(im.tobytes())
    return h.hexdigest()


def test_conditions_parse_and_unknown_factor_is_an_error():
    assert parse_conditions("none") == ["none"]
    assert parse_conditions("mo_color, all,mo_color") == ["mo_color", "all"]
    assert parse_conditions("") == ["none"]
    with pytest.raises(Mov3dError, match="mo_colour"):
        parse_conditions("mo_colour")
    with pytest.raises(Mov3dError):
        Perturbation("none")  # the clean setting is no perturbation: MetaWorldTask without one


def test_procedural_and_user_textures(tmp_path):
    a = procedural_texture(np.random.default_rng(7))
    assert a.shape == (128, 128, 3) and a.dtype == np.uint8
    assert np.array_equal(a, procedural_texture(np.random.default_rng(7)))  # deterministic
    kinds = {procedural_texture(np.random.default_rng(s)).tobytes() for s in range(8)}
    assert len(kinds) == 8 and len(np.unique(a.reshape(-1, 3), axis=0)) >= 2
    Image.fromarray(np.full((10, 20, 3), 200, np.uint8)).save(tmp_path / "b.png")
    Image.fromarray(np.zeros((64, 64, 3), np.uint8)).save(tmp_path / "a.jpg")
    (tmp_path / "broken.png").write_bytes(b"not a png")
    (tmp_path / "notes.txt").write_text("ignored")
    tex = load_user_textures(tmp_path)
    assert len(tex) == 2 and tex[0].shape == (128, 128, 3) and tex[0].max() == 0 and tex[1].min() == 200
    with pytest.raises(Mov3dError):
        load_user_textures(tmp_path / "missing")


@pytest.mark.timeout(300)
def test_each_factor_changes_the_camera_pixels_and_clean_episodes_are_unchanged(tmp_path):
    """Every factor changes what the cameras see; the extended model with nothing applied (and after a
    perturbed episode, restored) renders byte-identically to Meta-World's own model; draws are per episode."""
    from mov3d.sim.metaworld import MetaWorldTask

    clean = MetaWorldTask("drawer-open-v3", seed=0)  # has every factor; its reset moves model.body_pos itself
    clean.reset(EP)
    ref = _images(clean)
    ref_depth = _digest(_images(clean, depth=True))
    sim = MetaWorldTask("drawer-open-v3", seed=0, perturbation=Perturbation("all"))
    p = sim.perturbation
    sim.reset(EP)
    p.clear()
    assert _digest(_images(sim, depth=True)) == ref_depth  # the extra assets and parked distractors are invisible
    for f in FACTORS:
        assert p.applies(f), f
        sim.reset(EP)
        p.apply(EP, factors=(f,))
        got = _images(sim)
        changed = max(float(np.mean(np.any(a != b, -1))) for a, b in zip(got, ref))
        assert changed > 2e-4, f"{f} left the camera images unchanged"
        p.apply(EP + 1, factors=(f,))  # the same scene, the next episode's draw (textures reach the GPU)
        assert _digest(_images(sim)) != _digest(got), f"{f}: the same images for two draws"
    colours, tables = set(), set()
    for e in range(EP, EP + 6):
        p.apply(e, factors=("mo_color", "table_color"))
        colours.add(p.last_draw["mo_color"])
        tables.add(tuple(p.last_draw["table_color"]))
    assert len(tables) == 6 and len(colours) >= 3 and colours <= set(PALETTE)  # a new draw every episode
    sim.reset(EP)  # "all", after perturbed episodes of other factors
    p.clear()
    assert _digest(_images(sim, depth=True)) == ref_depth  # restored: textures and meshes re-uploaded too
    clean.reset(EP)
    assert _digest(_images(clean, depth=True)) == ref_depth  # a clean task beside a perturbed one: untouched
    clean.close()
    sim.close()


@pytest.mark.timeout(300)
def test_perturbed_images_are_byte_identical_in_a_new_process():
    code = ("import hashlib; from mov3d.sim.metaworld import MetaWorldTask; from mov3d.sim.perturb import Perturbation\n"
            "s = MetaWorldTask('drawer-open-v3', 0, perturbation=Perturbation('all')); s.reset(%d)\n"
            "h = hashlib.sha256()\n"
            "[h.update(f.rgb.tobytes()) for f in s.observe()]\n"
            "print(h.hexdigest())\n" % EP)
    from mov3d.sim.metaworld import MetaWorldTask

    sim = MetaWorldTask("drawer-open-v3", 0, perturbation=Perturbation("all"))
    sim.reset(EP)
    here = _digest(_images(sim))
    sim.close()
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == here


def test_camera_pose_moves_the_cameras_and_backprojection_stays_right():
    from mov3d.sim.metaworld import MetaWorldTask, merge_cloud

    clean = MetaWorldTask("reach-v3", seed=0)
    clean.reset(3)
    E0 = [f.extrinsics for f in clean.observe()]
    clean.close()
    sim = MetaWorldTask("reach-v3", seed=0, perturbation=Perturbation("camera_pose"))
    for e in (3, 4):
        sim.reset(e)
        frames = sim.observe()
        xyz, rgb = merge_cloud(frames)
        magenta = (rgb[:, 0] > 200) & (rgb[:, 1] < 80) & (rgb[:, 2] > 200)
        assert magenta.sum() > 20
        assert np.linalg.norm(xyz[magenta].mean(0) - sim.goal_pos) < 0.02  # the goal's surface, within 2 cm
        moved = [np.linalg.norm(f.extrinsics[:3, 3] - E[:3, 3]) for f, E in zip(frames, E0)]
        assert min(moved) > 0.005 and max(moved) < 0.06  # each camera moved by a few cm
    sim.close()


@pytest.mark.timeout(600)
def test_expert_succeeds_under_the_physical_factors_and_visual_ones_leave_physics_alone():
    """mo_size and distractor change the physics: the scripted expert keeps >= 90 % on the experiment's tasks
    (5 episodes per task and factor, pooled per factor). The visual factors change nothing the simulator
    integrates: the expert's trajectory is bit-identical to the clean one."""
    from mov3d.sim.evaluate import EVAL_SEED_OFFSET, run_expert
    from mov3d.sim.metaworld import MetaWorldTask

    tasks = ("reach-v3", "button-press-v3", "drawer-open-v3", "pick-place-v3",  # the first pilot's tasks
             "button-press-wall-v3", "handle-press-side-v3", "reach-wall-v3")  # the experiment's (with button-press)
    wins = {f: [0, 0] for f in ("mo_size", "distractor", "all")}
    for task in tasks:
        sim = MetaWorldTask(task, seed=0, perturbation=Perturbation("all"))
        p = sim.perturbation
        for f in wins:
            p.factors = FACTORS if f == "all" else (f,)
            if not p.applicable:
                continue
            for e in range(5):
                wins[f][0] += run_expert(sim, e)
                wins[f][1] += 1
        sim.close()
    for f, (k, n) in wins.items():
        assert n >= 15 and k >= 0.9 * n, (f, k, n)

    def trajectory(sim, e):
        obs = sim.reset(EVAL_SEED_OFFSET + e)
        pol = sim.expert()
        for _ in range(60):
            obs, _ = sim.step(np.clip(pol.get_action(obs), -1, 1))
        return sim.env.unwrapped.data.qpos.copy()

    for task in ("drawer-open-v3", "pick-place-v3"):
        clean = MetaWorldTask(task, seed=0)
        want = trajectory(clean, 2)
        clean.close()
        sim = MetaWorldTask(task, seed=0, perturbation=Perturbation("all"))
        for f in VISUAL:
            sim.perturbation.factors = (f,)
            trajectory(sim, 1)  # a perturbed episode before: its changes must not leak into the next
            assert np.array_equal(trajectory(sim, 2), want), (task, f)
        sim.close()


def test_eval_cli_perturbation_column_na_and_figure(tmp_path):
    from typer.testing import CliRunner

    from mov3d.cli import cli

    r = CliRunner()
    res = r.invoke(cli, ["eval", "--sim", "metaworld", "--policy", "expert", "--no-baselines", "--tasks", "reach-v3",
                         "--perturb", "bogus", "--out", str(tmp_path / "bad")])
    assert res.exit_code == 2 and "unknown factor" in res.output
    out = tmp_path / "ev"
    res = r.invoke(cli, ["eval", "--sim", "metaworld", "--policy", "expert", "--no-baselines", "--tasks", "reach-v3",
                         "--episodes", "1", "--perturb", "none,mo_color,ro_color", "--out", str(out)])
    assert res.exit_code == 0, res.output
    rows = (out / "results.csv").read_text().splitlines()
    assert rows[0] == "policy,perturbation,task,successes,episodes,rate,ci95_low,ci95_high"
    assert "expert,mo_color,reach-v3,,0,n/a,," in rows  # reach moves no object: mo_* are n/a, never a no-op
    assert "expert,ro_color,reach-v3,1,1,1.0,0.2065,1.0" in rows
    md = (out / "results.md").read_text()
    assert "| expert | mo_color | n/a | n/a |" in md and "| policy | none | mo_color | ro_color |" in md
    with Image.open(out / "perturbations.png") as im:
        assert im.size == (150 + 5 * 112, 20 + 3 * 112)  # clean + 2 rows, one task x 5 policy views
        a = np.asarray(im.convert("RGB"))
    row = lambda i: a[20 + i * 112: 20 + (i + 1) * 112, 150:]  # noqa: E731
    assert (row(1) == 200).all(axis=-1).mean() > 0.9  # n/a: the grey block
    assert np.any(row(2) != row(0))  # the goal's colour changed in the policy's views


def test_pooled_table_pools_training_seeds_and_reports_paired_drops(tmp_path):
    from mov3d.sim.evaluate import TaskResult, write_tables
    from mov3d.sim.perturb_report import pooled_perturbation_table

    def res(task, cond, k, n, ok=True):
        return TaskResult(task, "x", successes=k, episodes=n, perturbation=cond, applicable=ok)

    write_tables({"ft-a-s0": [res("reach-v3", "none", 8, 10), res("reach-v3", "all", 4, 10),
                              res("reach-v3", "mo_color", 0, 0, ok=False)]}, tmp_path / "s0")
    write_tables({"ft-a-s1": [res("reach-v3", "none", 6, 10), res("reach-v3", "all", 5, 10),
                              res("reach-v3", "mo_color", 0, 0, ok=False)]}, tmp_path / "s1")
    table = pooled_perturbation_table([tmp_path / "s0" / "results.csv", tmp_path / "s1" / "results.csv"])
    row = next(line for line in table.splitlines() if line.startswith("| ft-a |"))
    # pooled: none 14/20, all 9/20 (-25 points); per seed: 4/10 - 8/10 = -40, 5/10 - 6/10 = -10
    assert row == "| ft-a | 2 | 70% [48, 85] | 45% [26, 66] -25 (-40…-10) |"
    assert "mo_color" not in table  # n/a everywhere: no column
    for name, secs in (("s0", 1.25), ("s1", 1.75)):  # eval's results.json records seconds per episode
        (tmp_path / name / "results.json").write_text(json.dumps(
            {"policies": [{"perturbation": c, "wall_s_per_episode": secs} for c in ("none", "all", "mo_color")]}))
    assert "perturbation set: 3 factors 1.50 s." in pooled_perturbation_table(
        [tmp_path / "s0" / "results.csv", tmp_path / "s1" / "results.csv"])
    # a second condition, paired with ft-a by training seed: its drops -20 (s0) and 0 (s1) against ft-a's
    # -40 and -10 give d = +20, +10: mean +15, SD 7.07, t-interval 15 ± 12.706 * 7.07 / sqrt(2) = [-49, +79]
    write_tables({"ft-b-s0": [res("reach-v3", "none", 5, 10), res("reach-v3", "all", 3, 10)]}, tmp_path / "b0")
    write_tables({"ft-b-s1": [res("reach-v3", "none", 9, 10), res("reach-v3", "all", 9, 10)]}, tmp_path / "b1")
    table = pooled_perturbation_table([tmp_path / d / "results.csv" for d in ("s0", "s1", "b0", "b1")])
    from mov3d.sim.results import mdd

    sd = math.sqrt(50.0)
    assert f"| ft-b − ft-a | +15 [-49, +79] (MDD {mdd(sd, 2):.0f}) |" in table, table
    assert "| conditions | all |" in table
    assert "−" not in pooled_perturbation_table([tmp_path / "s0" / "results.csv", tmp_path / "s1" / "results.csv"])

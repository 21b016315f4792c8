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
from mov3d.sim.perturb import FACTORS, PALETTE, Perturbation, load_user_textures, parse_settings, procedural_texture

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


def test_settings_parse_and_unknown_factor_is_an_error():
    assert parse_settings("none") == ["none"]
    assert parse_settings("mo_color, all,mo_color") == ["mo_color", "all"]
    assert parse_settings("") == ["none"]
    with pytest.raises(Mov3dError, match="mo_colour"):
        parse_settings("mo_colour")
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


@pytest.mark.slow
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
    from mov3d.sim.base import policy_cloud
    from mov3d.sim.metaworld import MetaWorldTask

    clean = MetaWorldTask("reach-v3", seed=0)
    clean.reset(3)
    E0 = [f.extrinsics for f in clean.observe()]
    clean.close()
    sim = MetaWorldTask("reach-v3", seed=0, perturbation=Perturbation("camera_pose"))
    for e in (3, 4):
        sim.reset(e)
        frames = sim.observe()
        xyz, rgb = policy_cloud(sim, frames=frames)
        magenta = (rgb[:, 0] > 200) & (rgb[:, 1] < 80) & (rgb[:, 2] > 200)
        assert magenta.sum() > 20
        assert np.linalg.norm(xyz[magenta].mean(0) - sim.goal_pos) < 0.02  # the goal's surface, within 2 cm
        moved = [np.linalg.norm(f.extrinsics[:3, 3] - E[:3, 3]) for f, E in zip(frames, E0)]
        assert min(moved) > 0.005 and max(moved) < 0.06  # each camera moved by a few cm
    sim.close()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_expert_succeeds_under_the_physical_factors_and_visual_ones_leave_physics_alone():
    """mo_size and distractor change the physics: the scripted expert keeps >= 90 % on the experiment's tasks
    (5 episodes per task and factor, pooled per factor). The visual factors change nothing the simulator
    integrates: the expert's trajectory is bit-identical to the clean one."""
    from mov3d.sim.episodes import EVAL_SEED_OFFSET
    from mov3d.sim.metaworld import MetaWorldTask
    from mov3d.sim.policies import run_expert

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
        sim.reset(EVAL_SEED_OFFSET + e)
        pol = sim.expert()
        for _ in range(60):
            sim.step(pol.action())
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


@pytest.mark.slow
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


def _eval_out(folder, label, outcomes: dict, first_episode=0, seed=0, sha=None, wall=None):
    """A synthetic `mov3d eval` output: results.json (and results.csv) of policy ``label`` with the per-episode
    ``outcomes`` {setting: {task: [1/0 per episode from first_episode]}}."""
    from mov3d.sim.evaluate import TaskResult
    from mov3d.analysis.outcomes import condition_of, train_seed_of, write_results_json
    from mov3d.analysis.eval_tables import write_tables

    res = [TaskResult(t, label, sum(o), len(o), list(o), perturbation=c) for c, per in outcomes.items()
           for t, o in per.items()]
    ident = {"label": label, "condition": condition_of(label), "train_seed": int(train_seed_of(label)),
             "spec": f"runs/{label}", "blank": False, "weights_sha256": sha or f"sha-{label}", "wall_s_per_episode": wall}
    n = max(len(o) for per in outcomes.values() for o in per.values())
    tasks = list(dict.fromkeys(t for per in outcomes.values() for t in per))
    write_tables({label: res}, folder)
    write_results_json(folder, [ident], [res], seed, first_episode, n, tasks)
    return folder


def _row(table, setting):
    return next(line for line in table.splitlines() if line.startswith(f"| {setting}"))


# clean episodes 0..24: episodes 0..9 differ from the rest, so pairing a 10-episode factor with all 25 clean
# episodes (or with the wrong 10) gives another drop than pairing it with its own episodes
CLEAN_S0 = [1, 1, 1, 1, 1, 0, 0, 0, 0, 0] + [1] * 15  # 0..9: 50 %, all 25: 80 %
CLEAN_S1 = [1, 1, 1, 1, 1, 1, 1, 1, 0, 0] + [0] * 15  # 0..9: 80 %, all 25: 32 %


def _two_seeds(tmp_path, pert_s0, pert_s1, factor="table_color", first_episode=0, cond="ft-a"):
    dirs = []
    for s, clean, pert in ((0, CLEAN_S0, pert_s0), (1, CLEAN_S1, pert_s1)):
        dirs.append(_eval_out(tmp_path / f"{cond}-s{s}", f"{cond}-s{s}", {"none": {"reach-v3": clean}}))
        dirs.append(_eval_out(tmp_path / f"{cond}-s{s}-f", f"{cond}-s{s}", {factor: {"reach-v3": pert}},
                              first_episode=first_episode))
    return dirs


def test_eval_table_pairs_each_perturbation_episode_with_the_same_clean_episode(tmp_path):
    """The drop of a 10-episode factor is taken against the clean outcomes of those 10 episodes, never against
    the clean run's 25 (which would give -30 and +28 per seed here, not 0 and -20)."""
    from mov3d.analysis.significance import paired
    from mov3d.analysis.perturbation_tables import eval_table

    pert_s0 = CLEAN_S0[:10]  # the same outcomes as clean, episode by episode: drop 0 (against all 25: -30)
    pert_s1 = [1, 1, 1, 1, 1, 1, 0, 0, 0, 0]  # 60 % vs 80 % on the same episodes: -20 (against all 25: +28)
    table = eval_table(_two_seeds(tmp_path, pert_s0, pert_s1))
    r = paired(np.array([50.0, 60.0]), np.array([50.0, 80.0]))  # per-seed rates, perturbed vs the same episodes
    assert (r["mean"], round(r["ci_low"]), round(r["ci_high"])) == (-10.0, -137, 117)
    want = f"| table_color | 1 × 10 | 55% [34, 74] vs 65%: -10 [-137, +117] p {r['p']:.3f} |"
    assert _row(table, "table_color") == want, table
    assert _row(table, "none") == "| none | 1 × 25 | 56% [42, 69] |"  # 28 / 50: the clean run, all its episodes
    # results.csv paths name the same outputs (their results.json is read)
    assert eval_table([d / "results.csv" for d in _two_seeds(tmp_path / "csv", pert_s0, pert_s1)]) == table


def test_eval_table_pairs_by_episode_index_not_by_position(tmp_path):
    """A factor evaluated on episodes 5..14 pairs with clean episodes 5..14 (not 0..9)."""
    from mov3d.analysis.perturbation_tables import eval_table

    pert_s0 = CLEAN_S0[5:15]  # identical to clean on 5..14: drop 0 (paired by position, with 0..9: 50 % vs 50 %)
    pert_s1 = CLEAN_S1[5:15]  # drop 0 (by position: 30 % vs 80 %, -50)
    table = eval_table(_two_seeds(tmp_path, pert_s0, pert_s1, first_episode=5))
    assert " (no visible effect)" in _row(table, "table_color")
    assert _row(table, "table_color").endswith("vs 40%: +0 [+0, +0] p 1.000 |"), table  # 8 / 20 on 5..14


def test_eval_table_refuses_episodes_without_a_clean_counterpart(tmp_path):
    from mov3d.analysis.perturbation_tables import eval_table

    cases = {  # what differs from the clean evaluation -> the error
        "outside": (dict(first_episode=20), "have no clean counterpart"),  # 20..29 against clean 0..24
        "seed": (dict(seed=1), "other episodes"),
        "weights": (dict(sha="sha-other"), "other weights"),
    }
    for name, (kw, msg) in cases.items():
        clean = _eval_out(tmp_path / name / "c", "ft-a-s0", {"none": {"reach-v3": CLEAN_S0}})
        pert = _eval_out(tmp_path / name / "p", "ft-a-s0", {"mo_size": {"reach-v3": [1] * 10}}, **kw)
        with pytest.raises(Mov3dError, match=msg):
            eval_table([clean, pert])
    other = _eval_out(tmp_path / "task" / "c", "ft-a-s0", {"none": {"button-press-v3": CLEAN_S0}})
    pert = _eval_out(tmp_path / "task" / "p", "ft-a-s0", {"mo_size": {"reach-v3": [1] * 10}})
    with pytest.raises(Mov3dError, match="has no clean evaluation"):  # another task (or policy) is no counterpart
        eval_table([other, pert])
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "results.csv").write_text((clean / "results.csv").read_text())
    with pytest.raises(Mov3dError, match="no results.json"):  # results.csv alone records no episodes
        eval_table([clean, tmp_path / "old"])


def test_eval_table_marks_a_setting_without_visible_effect_from_its_pixels(tmp_path):
    from mov3d.analysis.outcomes import read_outcomes
    from mov3d.analysis.perturbation_tables import pooled_perturbation_table, results_json_paths
    from mov3d.analysis.visibility import ViewChange

    dirs = [_eval_out(tmp_path / f"s{s}", f"ft-a-s{s}", {"none": {"reach-v3": c}}) for s, c in enumerate((CLEAN_S0, CLEAN_S1))]
    dirs += [_eval_out(tmp_path / f"p{s}", f"ft-a-s{s}", {"background_texture": {"reach-v3": c[:10]},
                                                          "light_color": {"reach-v3": c[:10]},
                                                          "mo_color": {"reach-v3": [0] * 10}})
             for s, c in enumerate((CLEAN_S0, CLEAN_S1))]
    records = read_outcomes(results_json_paths(dirs))
    table = pooled_perturbation_table(records)
    assert "| background_texture (no visible effect) |" in table and "| mo_color | 1 × 10 |" in table
    assert "**background_texture: no visible effect.** Its outcomes equal clean on every paired episode of every " \
           "policy (20 pairs) (why: `mov3d eval-table ... --pixels`)." in table
    changes = {"background_texture": ViewChange("background_texture", ["reach-v3"], [0, 1, 2], 0, 1000, 50, 400, 0, 3),
               "light_color": ViewChange("light_color", ["reach-v3"], [0, 1, 2], 100, 1000, 80, 400, 3, 3),
               "mo_color": ViewChange("mo_color", ["reach-v3"], [0, 1, 2], 10, 1000, 8, 400, 3, 3)}
    table = pooled_perturbation_table(records, changes)
    assert _row(table, "background_texture").startswith("| background_texture (no visible effect) | 1 × 10 | 0.0 % | 12.5 % |")
    assert ("0.0 % of the policy's pixels change, while 12.5 % of the cameras' pixels do: every change lies outside "
            "the policy's cropped workspace (the cropped cloud is identical).") in table
    # the same outcomes as clean but pixels the policy sees change: not "no visible effect"
    assert _row(table, "light_color").startswith("| light_color (outcomes as clean) | 1 × 10 | 10.0 % |")
    assert "**light_color: outcomes as clean.**" in table and "light_color: no visible effect" not in table


def test_eval_table_second_table_pairs_same_episode_drops_over_seeds(tmp_path):
    from mov3d.analysis.significance import mdd, paired
    from mov3d.analysis.perturbation_tables import eval_table

    a = _two_seeds(tmp_path, CLEAN_S0[:10], [1, 1, 1, 1, 1, 1, 0, 0, 0, 0], cond="ft-a")  # drops 0, -20
    b = _two_seeds(tmp_path, [1, 1, 0, 0, 0, 0, 0, 0, 0, 0], [1, 1, 1, 1, 1, 1, 1, 1, 0, 0], cond="ft-b")  # -30, 0
    table = eval_table(a + b)
    r = paired(np.array([-30.0, 0.0]), np.array([0.0, -20.0]))  # D_s = d_s(b) - d_s(a) = -30, +20
    assert r["mean"] == -5.0
    cell = f"-5 [{round(r['ci_low']):+d}, {round(r['ci_high']):+d}] p {r['p']:.3f} (MDD {mdd(r['sd'], 2):.0f})"
    assert f"| ft-b − ft-a | {cell} |" in table, table
    assert "| conditions | table_color |" in table
    for d in a:  # eval's results.json records seconds per episode
        doc = json.loads((d / "results.json").read_text())
        doc["policies"][0]["wall_s_per_episode"] = 1.5
        (d / "results.json").write_text(json.dumps(doc))
    assert "perturbation set: none 1.50 s; table_color 1.50 s." in eval_table(a)


def test_background_texture_changes_none_of_the_policys_pixels_and_table_color_does():
    """The floor and the sky lie outside the policy's cropped workspace: the cameras see background_texture, the
    policy's views (the experiment's bounds, views and image size) do not."""
    from pathlib import Path

    from mov3d.analysis.visibility import changed_pixel_fraction, invisible_reason, view_change

    from mov3d.policy.inputs import ViewSettings
    from mov3d.policy.rvt import PolicyConfig

    doc = json.loads((Path(__file__).parents[1] / "experiments/policy/runs/rvt-s0/policy.json").read_text())
    cfg = (ViewSettings.of_config(PolicyConfig.from_dict(doc["config"]), doc["recipe"].get("render")),)
    vc = view_change("button-press-v3", "background_texture", [0], 0, *cfg)
    assert vc.renders == 1 and vc.policy_changed == 0 and vc.camera_changed > 0 and vc.cloud_changed == 0
    assert "outside the policy's cropped workspace" in invisible_reason(vc)
    assert changed_pixel_fraction("button-press-v3", "table_color", [0], 0, *cfg) > 0.01


def test_factors_joined_by_plus_apply_together_with_each_ones_own_draws():
    """The paper's real-robot "all three" (light change, MO texture, distractor) is one setting: each factor draws
    what it draws alone (its own seeded stream), so the combination is exactly the three single settings at once."""
    from mov3d.sim.metaworld import MetaWorldTask
    from mov3d.sim.perturb import setting_factors

    combo = "light_color+mo_texture+distractor"
    assert parse_settings(f"none,{combo}") == ["none", combo]
    assert setting_factors(combo) == ("light_color", "mo_texture", "distractor")
    with pytest.raises(Mov3dError, match="joined by"):
        parse_settings("light_color+sunshine")
    both = MetaWorldTask("pick-place-v3", seed=0, perturbation=Perturbation(combo))
    both.reset(4)
    draws = dict(both.perturbation.last_draw)
    both.close()
    assert {"light_color", "mo_texture", "distractor"} <= set(draws)
    for f in ("light_color", "distractor"):
        one = MetaWorldTask("pick-place-v3", seed=0, perturbation=Perturbation(f))
        one.reset(4)
        assert repr(one.perturbation.last_draw[f]) == repr(draws[f])
        one.close()


def test_the_papers_form_gives_successes_and_the_relative_drop_on_the_same_episodes(tmp_path):
    """HyperMVP's real-robot table: k/n clean and per setting, the relative drop 100 (k_clean - k) / k_clean taken
    on the same episodes (here 11 of 20 perturbed vs 13 of the same 20 clean: 15.4 %, not vs 28 of 50)."""
    from mov3d.analysis.perturbation_tables import eval_table

    table = eval_table(_two_seeds(tmp_path, CLEAN_S0[:10], [1] * 6 + [0] * 4), relative=True)
    assert "| ft-a (2 seeds) | reach-v3 | 28/50 | 11/20 (15.4 %) |" in table, table
    assert "| ft-a (2 seeds) | all | 28/50 | 11/20 (15.4 %) |" in table
    assert table.index("| policy | task | clean | table_color |") < table.index("| setting | tasks × episodes")
    assert "(15.4 %)" not in eval_table(_two_seeds(tmp_path / "b", CLEAN_S0[:10], [1] * 6 + [0] * 4))


def test_an_insertion_tasks_grasp_stage_gets_its_own_table(tmp_path):
    """The paper reports its insertion task's stages: grasped (held and lifted), then inserted. The grasp stage's
    table pairs by episode like the outcomes' (clean 4 of 4 grasped, under the factor 2 of the same 4: 50 %)."""
    from mov3d.sim.evaluate import TaskResult
    from mov3d.analysis.outcomes import write_results_json
    from mov3d.analysis.perturbation_tables import eval_table

    ident = {"label": "ft-a-s0", "condition": "ft-a", "train_seed": 0, "spec": "runs/ft-a-s0", "blank": False}
    res = [TaskResult("peg-insert-side-v3", "ft-a-s0", 2, 4, [0, 0, 1, 1], grasped=[1, 1, 1, 1]),
           TaskResult("peg-insert-side-v3", "ft-a-s0", 1, 4, [0, 0, 0, 1], perturbation="distractor", grasped=[1, 0, 1, 0])]
    write_results_json(tmp_path, [ident], [res], 0, 0, 4, ["peg-insert-side-v3"])
    table = eval_table([tmp_path], relative=True, grasp_tasks=["peg-insert-side-v3"])
    assert "| ft-a (1 seed) | peg-insert-side-v3 | 2/4 | 1/4 (50.0 %) |" in table
    stage = table.split("Grasp stage", 1)[1]
    assert "| ft-a (1 seed) | peg-insert-side-v3 | 4/4 | 2/4 (50.0 %) |" in stage, table
    with pytest.raises(Mov3dError, match="no grasp stage"):
        eval_table([d for d in _two_seeds(tmp_path / "old", CLEAN_S0[:10], CLEAN_S1[:10])], grasp_tasks=["reach-v3"])


def test_the_peg_is_peg_insert_sides_manipulated_object():
    """The insertion task of the real-robot protocol: MO texture must paint the peg (not be n/a)."""
    from mov3d.sim.metaworld import MetaWorldTask

    sim = MetaWorldTask("peg-insert-side-v3", seed=0, perturbation=Perturbation("mo_texture"))
    m = sim.env.unwrapped.model
    assert sim.perturbation.applies("mo_texture")
    assert {m.body(m.geom_bodyid[g]).name for g in sim.perturbation.mo_visible} == {"peg"}
    sim.close()


def test_results_pair_conditions_under_one_setting_only(tmp_path):
    """`mov3d results` on perturbation evaluations: RVT vs GeoLink is paired under each setting (clean with clean,
    light colour with light colour), never one setting against another (that is a drop from clean, which eval-table
    pairs by episode)."""
    import csv

    from mov3d.analysis.eval_tables import write_results

    folders = []
    for cond, base in (("rvt", 10), ("geolink", 14)):
        for s in range(3):
            folders.append(_eval_out(tmp_path / f"{cond}-s{s}", f"{cond}-s{s}", {
                "none": {"t1": [1] * (base + s) + [0] * (25 - base - s)},
                "light_color": {"t1": [1] * (base - 4) + [0] * (29 - base)}}))
    md, conds = write_results(folders, tmp_path / "out")
    assert conds["rvt [light_color]"].setting == "light_color" and conds["rvt"].setting == "none"
    rows = [r for r in csv.DictReader(open(tmp_path / "out" / "paired.csv")) if r["task"] == "average"]
    assert [(r["a"], r["b"]) for r in rows] == [("rvt", "geolink"), ("rvt [light_color]", "geolink [light_color]")]
    assert math.isclose(float(rows[0]["mean"]), -4 / 25, abs_tol=1e-6)  # every seed: 10+s vs 14+s of 25
    assert math.isclose(float(rows[1]["mean"]), -4 / 25, abs_tol=1e-6)
    assert "| rvt | geolink [light_color] |" not in md.read_text()

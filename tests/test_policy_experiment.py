"""The policy experiment made valid: seeded distinct scenes, disjoint demo/eval seeds, joint finetuning, paired
initialisation, safetensors policies and checkpoints, RLBench bounds, and the results tables."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from mov3d.config import load_recipe
from mov3d.demos.format import Episode, Frame, write_episode
from mov3d.errors import Mov3dError

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------------------------- scenes


def _layouts(task: str, seeds, sim_seed: int = 0) -> np.ndarray:
    from mov3d.sim.metaworld import MetaWorldTask

    sim = MetaWorldTask(task, sim_seed)
    out = []
    for s in seeds:
        sim.reset(s)
        out.append(sim.layout())
    sim.close()
    return np.array(out)


def _demo_seeds(n: int) -> list[int]:
    from mov3d.sim.generate import SEEDS_PER_EPISODE
    from mov3d.sim.base import DEMO_SEEDS

    return [DEMO_SEEDS[0] + SEEDS_PER_EPISODE * k for k in range(n)]  # each episode's first attempt


def _min_pairwise(a: np.ndarray, b: np.ndarray | None = None) -> float:
    d = np.linalg.norm(a[:, None] - (a if b is None else b)[None], axis=-1)
    if b is None:
        d = d[~np.eye(len(a), dtype=bool)]
    return float(d.min())


@pytest.mark.parametrize("task", ["reach-v3", "pick-place-v3"])
def test_demo_layouts_are_pairwise_distinct_and_no_eval_layout_is_a_demo_layout(task):
    from mov3d.sim.episodes import EVAL_SEED_OFFSET

    demos = _layouts(task, _demo_seeds(20))  # [20, goal xyz + object xyz...]
    evals = _layouts(task, [EVAL_SEED_OFFSET + e for e in range(25)])
    goal, obj = demos[:, :3], demos[:, 3:6]
    assert _min_pairwise(goal) > 1e-3 and _min_pairwise(obj) > 1e-3  # 20 distinct goals and object positions
    assert _min_pairwise(evals) > 1e-3
    assert _min_pairwise(evals, demos) > 1e-3  # no evaluation layout equals a demonstration layout


def test_the_same_seed_gives_the_same_layout_in_a_new_process():
    code = ("import json; from mov3d.sim.metaworld import MetaWorldTask; s = MetaWorldTask('pick-place-v3', 0); "
            "out = []\nfor e in (1000, 1000003, 7):\n    s.reset(e); out.append(s.layout().tolist())\n"
            "print(json.dumps(out))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
    assert res.returncode == 0, res.stderr
    other = np.array(json.loads(res.stdout.strip().splitlines()[-1]))
    here = _layouts("pick-place-v3", [1000, 1000003, 7])
    np.testing.assert_array_equal(here, other)
    assert _min_pairwise(here) > 1e-3


def _synthetic_episode(folder: Path, task: str, targets, seed=None, episode_seed=None, cameras=("top",), size=32):
    """A demonstration folder without a simulator: one downward camera seeing a textured plane at z = 0.1 of
    Meta-World's table; gripper keyframes at ``targets``."""
    rng = np.random.default_rng(abs(hash((task, episode_seed))) % 2**32)
    f = size / 2
    cams = {}
    for c in cameras:
        E = np.eye(4)
        E[:3, 3] = [0.0, 0.65, 1.0]  # cam -> world, looking along -z
        cams[c] = {"rgb": rng.integers(0, 255, (size, size, 3), dtype=np.uint8),
                   "depth": np.full((size, size), 0.9, np.float32), "intrinsics": np.array([[f, 0, f], [0, f, f], [0, 0, 1.0]]),
                   "extrinsics": E, "near": 0.01, "far": 5.0}
    frames = [Frame(cams, np.r_[0.0, 0.6, 0.2, 0, 0, 0, 1.0], 1.0, -1)]
    frames += [Frame(cams, np.r_[t, 0, 0, 0, 1.0], float(i % 2), 10 * (i + 1)) for i, t in enumerate(targets)]
    meta = {"sim": "synthetic"}
    if seed is not None:
        meta.update(seed=seed, episode_seed=episode_seed)
    write_episode(folder, Episode(task, frames, list(range(1, len(frames))), task, meta))


def _synthetic_demos(root: Path, tasks=("reach-v3",), episodes=3) -> Path:
    from mov3d.sim.generate import episode_dir

    for task in tasks:
        for k, s in enumerate(_demo_seeds(episodes)):
            tg = [[0.05 * k, 0.7, 0.1], [-0.05 * k, 0.8, 0.2]]
            _synthetic_episode(episode_dir(root, task, k), task, tg, seed=0, episode_seed=s)
    return root


def test_eval_refuses_an_episode_range_that_overlaps_the_demonstrations(tmp_path):
    from mov3d.sim.evaluate import EVAL_SEED_OFFSET, check_disjoint, evaluate

    demos = _synthetic_demos(tmp_path / "demos")
    seeds = {"reach-v3": [[0, 1000], [0, EVAL_SEED_OFFSET + 3]]}
    check_disjoint(seeds, ["reach-v3"], 0, 0, 3, "P saw")  # episodes 0..2: disjoint
    check_disjoint(seeds, ["reach-v3"], 1, 0, 25, "P saw")  # another sim seed: other layouts
    with pytest.raises(Mov3dError, match=r"reach-v3: evaluation episodes 0\.\.24 .* 1 of them \(first 1,000,003\) are layouts that P saw"):
        check_disjoint(seeds, ["reach-v3"], 0, 0, 25, "P saw")
    with pytest.raises(Mov3dError, match="layouts that the demonstrations in .* contain"):
        evaluate(f"open-loop:{demos}", ["reach-v3"], 2, 0, first_episode=1000 - EVAL_SEED_OFFSET)


def test_the_keyframe_expert_replays_the_experts_keyframes_through_the_policy_controller(monkeypatch):
    """The keyframe replay control: reach and button-press are keyframe tasks (the replay succeeds); a replay that lost
    the keyframes (only the first one driven) fails on button-press, so the count is not a free pass."""
    from mov3d.sim import evaluate as ev
    from mov3d.analysis.outcomes import policy_identity

    got = {t: r.successes for t in ("reach-v3", "button-press-v3") for r in ev.evaluate("keyframe-expert", [t], 3, 0)}
    assert got == {"reach-v3": 3, "button-press-v3": 3}
    assert policy_identity("keyframe-expert", blank=True) == {"label": "keyframe-expert", "condition": "keyframe-expert",
                                                            "train_seed": None, "spec": "keyframe-expert",
                                                            "blank": False}
    import mov3d.demos.keyframes as kf

    every = kf.keyframe_indices
    monkeypatch.setattr(kf, "keyframe_indices", lambda ee, grip, **kw: every(ee, grip, **kw)[:1])
    assert ev.evaluate("keyframe-expert", ["button-press-v3"], 3, 0)[0].successes == 0


# ------------------------------------------------------------------------------- finetune and artefacts


def _tiny_recipe(**sets) -> dict:
    over = ["policy.img_size=112", "policy.dim=32", "policy.heads=2", "policy.per_view_depth=1",
            "policy.joint_depth=1", "finetune.batch_size=2", "finetune.warmup_steps=1", "finetune.ckpt_every=2",
            "finetune.val_episodes=1", "finetune.augment=true"]
    over += [f"{k}={v}" for k, v in sets.items()]
    return load_recipe("finetune_tiny", over)


def test_joint_finetuning_is_the_default_and_moves_the_encoder_at_its_own_rate(tmp_path):
    from mov3d.policy.io import load_policy
    from mov3d.train.finetune import build_encoder, run_finetune

    demos = _synthetic_demos(tmp_path / "demos")
    assert load_recipe("finetune_metaworld")["policy"]["encoder_mode"] == "finetune"
    rec = _tiny_recipe(**{"finetune.encoder_lr_mult": 0.5})
    before = {k: v.clone() for k, v in build_encoder("scratch", rec)[0].state_dict().items()}
    run_finetune(demos, tmp_path / "joint", rec, "scratch", max_steps=2)
    after = load_policy(tmp_path / "joint").encoder.state_dict()
    moved = [k for k in before if not torch.equal(before[k], after[k])]
    assert len(moved) > len(before) // 2  # the encoder trained jointly with the policy
    meta = json.loads((tmp_path / "joint" / "policy.json").read_text())
    assert meta["encoder"]["kind"] == "scratch" and meta["encoder"]["mode"] == "finetune"
    ck = json.loads(__import__("safetensors").safe_open(str(tmp_path / "joint/checkpoints/last.safetensors"), "pt").metadata()["mov3d"])
    lrs = {g["name"]: (g["lr"], g["lr_mult"]) for g in ck["param_groups"]}
    assert lrs["encoder"][1] == 0.5 and math.isclose(lrs["encoder"][0], 0.5 * lrs["policy"][0])

    run_finetune(demos, tmp_path / "frozen", _tiny_recipe(**{"policy.encoder_mode": '"frozen"'}), "scratch", max_steps=2)
    frozen = load_policy(tmp_path / "frozen").encoder.state_dict()
    assert all(torch.equal(before[k], frozen[k]) for k in before)


def test_shared_policy_weights_start_equal_with_or_without_the_geolink_branch():
    from mov3d.models.geolink import GeoLinkConfig
    from mov3d.models.io import Encoder
    from mov3d.policy.rvt import MultiviewPolicy, PolicyConfig

    cfg = PolicyConfig(dim=32, heads=2, tasks=("a",))
    torch.manual_seed(3)
    alone = MultiviewPolicy(cfg)  # RVT alone (--encoder none)
    enc = Encoder(GeoLinkConfig(img_size=112, embed_dim=32, depth=1, num_heads=2))
    torch.manual_seed(3)
    fused = MultiviewPolicy(cfg, enc)
    shared = alone.state_dict()
    other = fused.state_dict()
    assert all(torch.equal(v, other[k]) for k, v in shared.items())  # a training seed pairs the conditions
    assert any(k.startswith("encoder.") for k in other) and not any(k.startswith("encoder.") for k in shared)


def test_a_run_records_the_commit_it_started_on_not_the_one_checked_out_when_it_ends(tmp_path, monkeypatch):
    import mov3d.train.finetune as ft

    commits = iter(["started-on", "moved-while-training"] + ["later"] * 8)
    monkeypatch.setattr(ft, "git_commit", lambda: next(commits))
    ft.run_finetune(_synthetic_demos(tmp_path / "demos"), tmp_path / "a", _tiny_recipe(), "none", max_steps=2)
    prov = json.loads((tmp_path / "a" / "metrics.json").read_text())["provenance"]
    assert prov["git_commit"] == "started-on"


def test_policy_and_checkpoints_are_safetensors_json_resume_is_exact_and_old_format_is_refused(tmp_path):
    from mov3d.policy.io import load_policy
    from mov3d.train.finetune import run_finetune

    demos = _synthetic_demos(tmp_path / "demos")
    rec = _tiny_recipe()
    run_finetune(demos, tmp_path / "a", rec, "none", max_steps=4)
    run_finetune(demos, tmp_path / "b", rec, "none", max_steps=2)
    run_finetune(demos, tmp_path / "b", rec, "none", max_steps=4, resume=True)  # optimizer state round trip
    files = sorted(p.relative_to(tmp_path / "a").as_posix() for p in (tmp_path / "a").rglob("*") if p.is_file()
                   and "tb" not in p.parts)
    assert files == ["checkpoints/last.safetensors", "failures.parquet", "metrics.json", "policy.json",
                     "policy.safetensors"]
    pa, pb = load_policy(tmp_path / "a"), load_policy(tmp_path / "b" / "policy.safetensors")
    assert pa.encoder is None and pa.meta["kind"] == "mov3d-policy"
    for k, v in pa.state_dict().items():
        assert torch.equal(v, pb.state_dict()[k]), k  # resumed at step 2 == uninterrupted
    assert pa.meta["demos"]["seeds"] == {"reach-v3": [[0, 0], [0, 1000], [0, 2000]]}  # the layouts it has seen

    old = tmp_path / "old"
    old.mkdir()
    torch.save({"state_dict": {}}, old / "policy.pt")
    for p in (old, old / "policy.pt"):
        with pytest.raises(Mov3dError, match="old format .*policy.pt.*retrain it"):
            load_policy(p)
    (old / "checkpoints").mkdir()
    torch.save({}, old / "checkpoints" / "last.pt")
    with pytest.raises(Mov3dError, match="old format .*--rebuild.*another --out"):
        run_finetune(demos, old, rec, "none", max_steps=2, resume=True)


def test_a_resumed_run_records_each_sitting_warns_on_other_demo_bytes_and_refuses_other_episodes(tmp_path):
    """A run resumed on regenerated demonstrations whose pixels differ (a software renderer on another CPU) goes on
    with a warning and keeps both fingerprints; on other episodes it is refused; its CPU seconds are its sittings'."""
    from PIL import Image
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file

    from mov3d.analysis.outcomes import finetune_cpu_seconds
    from mov3d.train.finetune import run_finetune

    demos = _synthetic_demos(tmp_path / "demos")
    rec, run = _tiny_recipe(), tmp_path / "a"
    first = run_finetune(demos, run, rec, "none", max_steps=2)
    assert first.warnings == []
    png = sorted(demos.rglob("*_rgb/0.png"))[0]
    img = np.asarray(Image.open(png)).copy()
    img[0, 0] ^= 1  # one pixel's lowest bit: the same episode, other bytes
    Image.fromarray(img).save(png)
    second = run_finetune(demos, run, rec, "none", max_steps=3, resume=True)
    assert len(second.warnings) == 1 and "same demonstration episodes in other bytes" in second.warnings[0]
    assert any(line.startswith("warning: resuming at step 2") for line in second.lines())
    m = json.loads((run / "metrics.json").read_text())
    sit = m["sittings"]
    assert [s["steps"] for s in sit] == [[0, 2], [2, 3]]
    assert sit[0]["demos_sha256"] != sit[1]["demos_sha256"] == json.loads((run / "policy.json").read_text())["demos"]["sha256"]
    assert sit[0]["demos_seeds_sha256"] == sit[1]["demos_seeds_sha256"] and all(s["cpu_s"] > 0 for s in sit)
    assert finetune_cpu_seconds(m) == pytest.approx(sit[0]["cpu_s"] + sit[1]["cpu_s"])
    assert run_finetune(demos, run, rec, "none", max_steps=4, resume=True).warnings == []  # the same bytes again

    other = _synthetic_demos(tmp_path / "other", episodes=2)  # one episode fewer: another dataset
    with pytest.raises(Mov3dError, match="trained on other demonstration episodes"):
        run_finetune(other, run, rec, "none", max_steps=5, resume=True)

    ck = run / "checkpoints" / "last.safetensors"  # a checkpoint from before sittings were recorded
    with safe_open(str(ck), "pt") as f:
        doc = json.loads(f.metadata()["mov3d"])
    doc.pop("sittings")
    save_file(load_file(str(ck)), str(ck), metadata={"mov3d": json.dumps(doc)})
    old = run_finetune(demos, run, rec, "none", max_steps=5, resume=True)
    assert "records no demonstrations fingerprint" in old.warnings[0]
    m = json.loads((run / "metrics.json").read_text())
    assert [s["steps"] for s in m["sittings"]] == [[0, 4], [4, 5]] and m["sittings"][0]["recorded"] is False
    assert finetune_cpu_seconds(m) == pytest.approx(m["sittings"][1]["cpu_s"] * 5)  # the known rate, every step


def test_no_pickle_loading_in_the_policy_the_finetune_or_the_simulator():
    files = [*(ROOT / "mov3d" / "policy").glob("*.py"), ROOT / "mov3d" / "train" / "finetune.py",
             ROOT / "mov3d" / "train" / "checkpoint.py", *(ROOT / "mov3d" / "sim").glob("*.py")]
    for f in files:
        text = f.read_text()
        assert "weights_only=False" not in text and "torch.load(" not in text, f
    for f in [*(ROOT / "mov3d" / "sim").glob("*.py"), *(ROOT / "mov3d" / "policy").glob("*.py")]:
        assert "from mov3d.train" not in f.read_text(), f  # eval and the simulator import the policy, not the trainer


# ------------------------------------------------------------------------------------------- RLBench


def test_targets_outside_the_policy_bounds_are_refused_and_finetune_rlbench_takes_them(tmp_path):
    from typer.testing import CliRunner

    from mov3d.cli import cli
    from mov3d.train.finetune import load_samples

    root = tmp_path / "rlbench"
    cams = ("front", "left_shoulder", "right_shoulder", "wrist", "overhead")
    for k in range(2):  # RLBench's frame: table top at z ~ 0.75 m, targets z 0.8..1.2
        _synthetic_episode(root / "open_drawer" / "variation0" / "episodes" / f"episode{k}", "open_drawer",
                           [[0.2, 0.1 * k, 0.8], [0.25, -0.1, 1.2]], cameras=cams)
    mw = load_recipe("finetune_metaworld")
    with pytest.raises(Mov3dError, match=r"open_drawer: 4 of 4 keyframe targets lie outside the policy's bounds .*"
                                         r"z 0\.80\.\.1\.20 m.*finetune_rlbench"):
        load_samples(root, None, mw["policy"]["bounds"], 1)
    rl = load_recipe("finetune_rlbench")
    assert rl["policy"]["bounds"] == [-0.3, -0.5, 0.6, 0.7, 0.5, 1.6]  # RVT's SCENE_BOUNDS
    names, train, val = load_samples(root, None, rl["policy"]["bounds"], 1, rl["finetune"]["cameras"])
    assert names == ["open_drawer"] and len(train) == 2 and len(val) == 2
    res = CliRunner().invoke(cli, ["demos", "info", str(root)])
    assert res.exit_code == 0, res.output
    assert "keyframe targets x 0.20..0.25, y -0.10..0.10, z 0.80..1.20 m" in res.output


# ------------------------------------------------------------------------------------------- results


def _eval_json(folder: Path, policies: list[tuple[str, int | None, dict]], episodes=25, tasks=("t1", "t2"), seed=0,
               runs: Path | None = None):
    """An eval output; with ``runs``, each learned policy's spec is RUNS/<cond>-s<seed> (whatever is there)."""
    from mov3d.sim.evaluate import TaskResult
    from mov3d.analysis.outcomes import write_results_json

    idents, results = [], []
    for cond, s, succ in policies:
        idents.append({"label": cond if s is None else f"{cond}-s{s}", "condition": cond, "train_seed": s,
                       "wall_s_per_episode": 1.5})
        if runs is not None and s is not None:
            idents[-1]["spec"] = str(runs / f"{cond}-s{s}")
        res = []
        for t in tasks:
            r = TaskResult(t, cond, succ[t], episodes, [1] * succ[t] + [0] * (episodes - succ[t]))
            res.append(r)
        results.append(res)
    write_results_json(folder, idents, results, seed, 0, episodes, list(tasks))
    return folder


def test_results_tables_pool_wilson_and_pair_over_seeds_against_a_float64_reference(tmp_path):
    from scipy import stats

    from mov3d.analysis.significance import mdd
    from mov3d.analysis.eval_tables import write_results

    rng = np.random.default_rng(0)
    a_k = rng.integers(5, 22, (8, 2))
    b_k = np.clip(a_k - rng.integers(-2, 6, (8, 2)), 0, 25)
    for s in range(8):  # A's finetunes: CPU seconds of a resumed run = last sitting's per-step cost x all steps
        (tmp_path / "runs" / f"A-s{s}").mkdir(parents=True)
        (tmp_path / "runs" / f"A-s{s}" / "metrics.json").write_text(json.dumps(
            {"steps": 500, "train_time_this_sitting": {"cpu_s": 100.0 + s, "steps": 250}}))
    _eval_json(tmp_path / "A", [("A", s, {"t1": int(a_k[s, 0]), "t2": int(a_k[s, 1])}) for s in range(8)],
               runs=tmp_path / "runs")
    _eval_json(tmp_path / "B", [("B", s, {"t1": int(b_k[s, 0]), "t2": int(b_k[s, 1])}) for s in range(8)]
               + [("expert", None, {"t1": 25, "t2": 25})])
    md, conds = write_results([tmp_path / "A", tmp_path / "B"], tmp_path / "out")
    text = md.read_text()
    assert set(conds) == {"A", "B", "expert"}
    assert "| A | 207 (200–214) | 1.50 |" in text and "| B | – | 1.50 |" in text
    # pooled Wilson interval of A on t1, by the closed form in float64
    k, n, z = int(a_k[:, 0].sum()), 200, 1.96
    p = k / n
    c, h = (p + z * z / (2 * n)) / (1 + z * z / n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    assert f"| A | 0, 1, 2, 3, 4, 5, 6, 7 | {100 * p:.0f}% [{100 * (c - h):.0f}, {100 * (c + h):.0f}]" in text
    # the paired difference of the per-seed task averages: t-interval and p by hand
    d = (a_k.mean(1) - b_k.mean(1)) / 25.0
    m, sd = d.mean(), d.std(ddof=1)
    t = m / (sd / math.sqrt(8))
    p_ref = 2 * stats.t.sf(abs(t), 7)
    half = stats.t.ppf(0.975, 7) * sd / math.sqrt(8)
    paired = [r for r in __import__("csv").DictReader(open(tmp_path / "out" / "paired.csv")) if r["task"] == "average"]
    assert len(paired) == 1 and paired[0]["a"] == "A" and paired[0]["b"] == "B"
    assert math.isclose(float(paired[0]["mean"]), m, abs_tol=1e-6) and math.isclose(float(paired[0]["p"]), p_ref, abs_tol=1e-6)
    assert f"| {100 * m:+.1f} [{100 * (m - half):+.1f}, {100 * (m + half):+.1f}] | {100 * sd:.1f} | {p_ref:.3f} |" in text
    # the minimal detectable difference has 80 % power: check by simulating paired t-tests
    for n_seeds, s_d in ((8, sd), (2, 0.177), (3, 0.05)):  # df = 1 is where scipy's noncentral t gives NaN
        delta = mdd(s_d, n_seeds)
        sims = np.random.default_rng(1).normal(delta, s_d, (40_000, n_seeds))
        tt = sims.mean(1) / (sims.std(1, ddof=1) / math.sqrt(n_seeds))
        assert abs(np.mean(np.abs(tt) > stats.t.ppf(0.975, n_seeds - 1)) - 0.8) < 0.01, n_seeds
    delta = mdd(sd, 8)
    assert math.isclose(float(paired[0]["mdd"]), delta, rel_tol=1e-5)
    rows = list(__import__("csv").DictReader(open(tmp_path / "out" / "results.csv")))
    assert len(rows) == 8 * 2 * 2 + 2
    # every seed differing by the same amount (coarse 25-episode rates): no t-test, not p = 0
    from mov3d.analysis.significance import paired

    same = paired(np.array([0.48, 0.52]), np.array([0.52, 0.56]))
    assert same["sd"] == 0.0 and math.isnan(same["p"]) and math.isclose(same["mean"], -0.04)
    assert paired(np.array([0.4, 0.6]), np.array([0.4, 0.6]))["p"] == 1.0


def test_seeds_needed_is_the_fewest_seeds_with_the_power():
    """seeds_needed(delta, sd) is the smallest n whose paired t-test power reaches 80 %, by bisection; checked
    against the power at n and n - 1 (and the closed-form normal approximation for a large n)."""
    from scipy import stats

    from mov3d.analysis.significance import seeds_needed, t_power

    for delta, sd in ((1.0, 1.0), (0.5, 1.0), (3.0, 1.0), (0.05, 1.0)):
        n = seeds_needed(delta, sd)
        assert t_power(delta, sd, n) >= 0.8 > (t_power(delta, sd, n - 1) if n > 2 else 0.0), (delta, n)
    z = stats.norm.ppf(0.975) + stats.norm.ppf(0.8)
    assert abs(seeds_needed(0.05, 1.0) - (z / 0.05) ** 2) < 5  # ~ 3,140: t and normal agree at large n
    assert seeds_needed(0.001, 1.0) is None and seeds_needed(0.0, 1.0) is None
    for delta, n in ((1.0, 8), (0.4, 30), (2.5, 3)):  # the power integral against scipy's noncentral t (df >= 2)
        tc, nc = stats.t.ppf(0.975, n - 1), delta * n ** 0.5
        ref = stats.nct.sf(tc, n - 1, nc) + stats.nct.cdf(-tc, n - 1, nc)
        assert abs(t_power(delta, 1.0, n) - ref) < 1e-7, (delta, n)


def test_results_refuses_outputs_that_ran_other_episodes_or_repeat_a_seed(tmp_path):
    from mov3d.analysis.eval_tables import write_results

    _eval_json(tmp_path / "A", [("A", 0, {"t1": 3, "t2": 4})])
    _eval_json(tmp_path / "B", [("B", 0, {"t1": 3, "t2": 4})], seed=1)
    _eval_json(tmp_path / "C", [("A", 0, {"t1": 3, "t2": 4})])
    with pytest.raises(Mov3dError, match="evaluated other episodes"):
        write_results([tmp_path / "A", tmp_path / "B"], tmp_path / "out")
    with pytest.raises(Mov3dError, match="A training seed 0 appears twice"):
        write_results([tmp_path / "A", tmp_path / "C"], tmp_path / "out")


def test_geolink_from_scratch_takes_the_pretrained_encoders_architecture(tmp_path):
    from mov3d.models.geolink import GeoLinkConfig
    from mov3d.train.finetune import build_encoder

    cfg = GeoLinkConfig(img_size=224, embed_dim=48, depth=1, num_heads=2)
    (tmp_path / "encoder.json").write_text(json.dumps({"config": cfg.to_dict(), "view_names": list(cfg.views)}))
    spec = f"scratch:{tmp_path / 'encoder.safetensors'}"  # the weights file itself is not read
    enc, info = build_encoder(spec, _tiny_recipe())
    assert enc.cfg.img_size == 224 and enc.cfg.embed_dim == 48 and enc.grid == 14 and info["kind"] == "scratch"
    again, _ = build_encoder(spec, _tiny_recipe())
    other, _ = build_encoder(spec, _tiny_recipe(**{"finetune.seed": 1}))
    sd, sd2, sd3 = enc.state_dict(), again.state_dict(), other.state_dict()
    assert all(torch.equal(sd[k], sd2[k]) for k in sd) and not all(torch.equal(sd[k], sd3[k]) for k in sd)
    with pytest.raises(Mov3dError, match="scratch:RUN/encoder.safetensors"):
        build_encoder(f"scratch:{tmp_path / 'missing.safetensors'}", _tiny_recipe())


def _finetune_recipes() -> list[str]:
    from mov3d.config import recipe_names

    return [n for n in recipe_names() if n.startswith("finetune")]


@pytest.mark.parametrize("name", _finetune_recipes())
def test_every_finetuning_recipe_runs(tmp_path, name):
    """Every finetuning recipe trains end to end at a tiny size (more samples drawn than there are: past an
    epoch's worth), on synthetic demonstrations in its own frame (RLBench's for finetune_rlbench)."""
    from mov3d.train.finetune import run_finetune

    recipe = load_recipe(name, ["policy.img_size=32", "policy.dim=32", "policy.heads=2", "policy.joint_depth=1",
                                "policy.heatmap_size=16", "finetune.steps=6", "finetune.batch_size=2",
                                "finetune.warmup_steps=1", "finetune.val_episodes=1", "finetune.ckpt_every=100"])
    root = tmp_path / "demos"
    if name == "finetune_rlbench":
        cams = tuple(recipe["finetune"]["cameras"])
        for k in range(3):
            _synthetic_episode(root / "open_drawer" / "variation0" / "episodes" / f"episode{k}", "open_drawer",
                               [[0.2, 0.1 * k, 0.8], [0.25, -0.1, 1.2]], cameras=cams)
    elif name == "finetune_robosuite":  # robosuite's table (z 0.8 m), inside its bounds
        from mov3d.demos.format import episode_dir

        for k in range(3):
            _synthetic_episode(episode_dir(root, "LiftBar", k), "LiftBar", [[0.05 * k, 0.0, 0.85], [-0.05 * k, 0.1, 0.95]])
    else:
        _synthetic_demos(root, episodes=3)
    s = run_finetune(root, tmp_path / "run", recipe, "none")
    assert s.steps == 6 and all(np.isfinite(v) for _, v in s.losses)
    assert (tmp_path / "run" / "policy.safetensors").exists()


def test_finetune_skips_an_unreadable_episode_with_a_failures_row(tmp_path):
    import pyarrow.parquet as pq
    from typer.testing import CliRunner

    from mov3d.cli import cli

    root = _synthetic_demos(tmp_path / "demos", episodes=3)
    bad = sorted(root.rglob("low_dim_obs.pkl"))[1]
    bad.write_bytes(bad.read_bytes()[:20])  # truncated pickle
    run = tmp_path / "run"
    res = CliRunner().invoke(cli, ["train", "finetune", "--demos", str(root), "--encoder", "none", "--config",
                                   "finetune_tiny", "--out", str(run), "--max-steps", "2", "--set", "policy.img_size=32",
                                   "--set", "policy.heatmap_size=16"])
    assert res.exit_code == 0, res.output
    rows = pq.read_table(run / "failures.parquet").to_pylist()
    assert len(rows) == 1 and rows[0]["path"] == str(bad.parent) and rows[0]["stage"] == "demos"
    assert "1 demonstration episode(s) skipped (rows in" in res.output and (run / "policy.safetensors").exists()
    assert "[yellow]" not in res.output  # the console prints text as is: no markup tags


# ------------------------------------------------------------------------------------------- structure


def _sim_imports() -> dict[str, set[str]]:
    """mov3d module -> the mov3d modules it imports (module- and function-level), from the source's AST."""
    import ast

    mods = {".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__"): p
            for p in (ROOT / "mov3d").rglob("*.py")}

    def resolve(name):
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for m, p in mods.items():
        deps = set()
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.Import):
                deps |= {resolve(a.name) for a in node.names if a.name.startswith("mov3d")}
            elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("mov3d") and not node.level:
                deps |= {f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in mods else resolve(node.module)
                         for a in node.names}
        graph[m] = deps - {None, m}
    return graph


def test_sim_holds_simulators_and_their_drivers_and_the_analysis_is_a_package_of_its_own():
    """mov3d.sim: simulators, the interface and registry, the episode drivers; nothing of the analysis, which
    lives in mov3d.analysis (tables, statistics, outcomes, visibility, figures, the probe) and reaches the
    simulators only through the registry; no analysis module's name clashes with mov3d.stats'; the Meta-World
    class is constructed in its own module only."""
    graph = _sim_imports()

    def reaches(a, b):  # breadth first over the import edges
        todo, seen = list(graph.get(a, ())), set()
        while todo:
            m = todo.pop()
            if m == b:
                return True
            if m not in seen:
                seen.add(m)
                todo += graph.get(m, ())
        return False

    sim = sorted(m for m in graph if m.startswith("mov3d.sim"))
    assert set(sim) <= {"mov3d.sim", "mov3d.sim.base", "mov3d.sim.metaworld", "mov3d.sim.robosuite", "mov3d.sim.perturb",
                        "mov3d.sim.metaworld_perturb", "mov3d.sim.robosuite_perturb", "mov3d.sim.mujoco_cameras", "mov3d.sim.robosuite_tasks", "mov3d.sim.robosuite_envs",
                        "mov3d.sim.episodes", "mov3d.sim.policies", "mov3d.sim.evaluate", "mov3d.sim.generate",
                        "mov3d.sim.scenes"}
    analysis = {m for m in graph if m.startswith("mov3d.analysis.")}
    assert {"mov3d.analysis.significance", "mov3d.analysis.outcomes", "mov3d.analysis.eval_tables",
            "mov3d.analysis.perturbation_tables", "mov3d.analysis.visibility", "mov3d.analysis.perturbation_figure",
            "mov3d.analysis.probe", "mov3d.analysis.evaluation"} <= analysis
    assert not [m for m in graph if m.startswith("mov3d.train.") and "probe" in m]
    assert not [m for m in sim if reaches(m, m)]  # no module imports itself through others
    assert not [(m, d) for m in sim for d in graph[m] if d.startswith("mov3d.analysis")]
    assert not {d for d in graph["mov3d.analysis.significance"] if d.startswith("mov3d")}  # pure: numbers in, numbers out
    stats = {m.rpartition(".")[2] for m in graph if m.startswith("mov3d.stats.")}
    assert not stats & {m.rpartition(".")[2] for m in analysis}
    builds = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "mov3d").rglob("*.py") if "MetaWorldTask(" in p.read_text())
    assert builds == ["mov3d/sim/metaworld.py"]


def test_outcomes_pair_by_episode_and_one_rate_cell():
    from mov3d.analysis.outcomes import pair_by_episode
    from mov3d.analysis.eval_tables import rate_cell

    ep, a, b = pair_by_episode([1, 0, 1, 1], [0, 0, 1], first_a=3, first_b=5)  # episodes 3..6 and 5..7
    assert ep.tolist() == [5, 6] and a.tolist() == [1, 1] and b.tolist() == [0, 0]
    ep, a, b = pair_by_episode([1, 0], [1, 1], first_a=0, first_b=2)
    assert len(ep) == len(a) == len(b) == 0
    assert rate_cell(56.0, 52.6, 59.4) == "56% [53, 59]"
    # the callers' arithmetic decides an exact half point: kept as published (rate_cell's docstring)
    assert rate_cell(100 * 23 / 40, 0, 100) == "58% [0, 100]" and rate_cell(100 * (23 / 40), 0, 100) == "57% [0, 100]"


def test_eval_and_demos_defaults_are_base_tomls_and_the_evaluated_near_plane_drops_no_pixel():
    """`mov3d eval` / `demos generate` read their defaults from base.toml ([eval], [demonstrations]); their help
    texts state the same values. Demonstrations and evaluation keep depth beyond one CAMERA_NEAR: MuJoCo's own
    near clip lies beyond it, so no rendered pixel is at or below it (the evaluated clouds are the ones of near 0)."""
    from typer.testing import CliRunner

    from mov3d.cli import cli
    from mov3d.config import base_default
    from mov3d.sim.metaworld import CAMERA_NEAR, MetaWorldTask

    r = CliRunner()
    for cmd, table in ((["eval"], "eval"), (["demos", "generate"], "demonstrations")):
        text = " ".join(r.invoke(cli, [*cmd, "--help"], terminal_width=1000).output.split())
        assert ",".join(base_default(f"{table}.tasks")) in text, cmd
        for key in ("episodes", "seed"):
            assert f"[default: {base_default(f'{table}.{key}')}]" in text, (cmd, key)
    assert base_default("eval.baselines") is True and base_default("eval.max_decisions") == 25
    for task in ("reach-v3", "button-press-v3"):
        m = MetaWorldTask(task, 0)
        model = m.env.unwrapped.model
        assert model.vis.map.znear * model.stat.extent > CAMERA_NEAR + 1e-6, task
        m.reset(1_000_000)
        assert min(float(f.depth.min()) for f in m.observe()) > CAMERA_NEAR + 1e-6
        m.close()


def test_fixed_rotation_is_a_condition_of_its_own_compared_with_its_policy_only(tmp_path):
    """An evaluation with --fixed-rotation tags every policy ``[fixed rotation]`` (label and condition) and records
    fixed_rotation: true; mov3d results pairs a condition with its fixed-rotation twin over the shared seeds and with
    other conditions, never a twin with another condition."""
    from mov3d.analysis.eval_tables import write_results
    from mov3d.analysis.outcomes import FIXED, policy_identity

    ident = policy_identity("keyframe-expert", False, fixed_rotation=True)
    assert ident["label"] == ident["condition"] == "keyframe-expert" + FIXED and ident["fixed_rotation"] is True
    rng = np.random.default_rng(3)
    k = {c: rng.integers(3, 23, (3, 2)) for c in ("rvt", "rvt" + FIXED, "geo", "geo" + FIXED)}
    for c, ks in k.items():
        _eval_json(tmp_path / c.replace(" ", "_"), [(c, s, {"t1": int(ks[s, 0]), "t2": int(ks[s, 1])}) for s in range(3)])
    _, _ = write_results([tmp_path / c.replace(" ", "_") for c in k], tmp_path / "out")
    pairs = {(r["a"], r["b"]) for r in __import__("csv").DictReader(open(tmp_path / "out" / "paired.csv"))}
    assert pairs == {("rvt", "rvt" + FIXED), ("rvt", "geo"), ("geo", "geo" + FIXED)}


def test_tables_over_evaluations_whose_weights_are_unknown_say_so(tmp_path):
    """A results.json without the weights' sha256 (written before mov3d recorded it) is named under the results
    tables and the reproduction table, instead of being paired as if the weights were known."""
    from mov3d.analysis.eval_tables import reproduction_table, write_results
    from mov3d.analysis.outcomes import read_outcomes, unknown_weights

    runs = tmp_path / "runs"
    for s in range(2):
        (runs / f"A-s{s}").mkdir(parents=True)
    for where in ("new", "ref"):
        _eval_json(tmp_path / where / "A", [("A", s, {"t1": 10, "t2": 12}) for s in range(2)], runs=runs)
    doc = json.loads((tmp_path / "new" / "A" / "results.json").read_text())
    doc["policies"][0]["weights_sha256"] = "ab" * 32  # seed 0 known in the new evaluation only
    (tmp_path / "new" / "A" / "results.json").write_text(json.dumps(doc))
    assert unknown_weights(read_outcomes([tmp_path / "new" / "A" / "results.json"])) == ["A-s1"]
    md, _ = write_results([tmp_path / "new" / "A"], tmp_path / "out")
    assert "Weights unknown for 1 evaluation(s) (A-s1)" in md.read_text()
    table = reproduction_table([tmp_path / "new" / "A"], tmp_path / "ref")
    assert "| A-s0 | unknown (reference) |" in table
    assert "Weights unknown for 1 evaluation(s) (A-s0)" in table


def test_the_differences_figure_draws_every_task_averaged_comparison_deterministically(tmp_path):
    from mov3d.analysis.differences_figure import parse_experiments, row_label, write_differences_figure

    k = {"A": np.array([[10, 12], [14, 9], [11, 13]]), "B": np.array([[8, 12], [12, 10], [10, 9]])}
    for c, ks in k.items():
        _eval_json(tmp_path / c, [(c, s, {"t1": int(ks[s, 0]), "t2": int(ks[s, 1])}) for s in range(3)])
    from mov3d.analysis.eval_tables import write_results

    write_results([tmp_path / "A", tmp_path / "B"], tmp_path / "res")
    exps = parse_experiments([f"first={tmp_path / 'res'}", str(tmp_path / "res")])
    assert list(exps) == ["first", "res"]
    path, rows = write_differences_figure(exps, tmp_path / "f1.png")
    _, again = write_differences_figure(exps, tmp_path / "f2.png")
    assert path.read_bytes() == (tmp_path / "f2.png").read_bytes() and path.read_bytes()[:4] == b"\x89PNG"
    d = (k["A"].mean(1) - k["B"].mean(1)) * 100 / 25
    assert len(rows) == 2 and rows[0].n == 3 and math.isclose(rows[0].mean, d.mean(), abs_tol=1e-3)
    assert rows[0].low < rows[0].mean < rows[0].high and rows[0].mdd > 0
    assert row_label(rows[0]) == "A − B (3 seeds)"
    with pytest.raises(Mov3dError, match="no paired.csv"):
        write_differences_figure({"x": tmp_path}, tmp_path / "f3.png")


def test_results_report_each_condition_s_held_out_keyframe_errors(tmp_path):
    from mov3d.analysis.eval_tables import write_results

    runs = tmp_path / "runs"
    for s, (t, r) in enumerate(((0.05, 12.0), (0.07, 20.0), (0.06, 16.0))):
        (runs / f"A-s{s}").mkdir(parents=True)
        by_kf = [{"task": "t1", "keyframe": k, "samples": 9, "translation_error_m": t * (k + 1),
                  "gripper_accuracy": 1.0, "rotation_error_deg": r + 100 * k, "rotation_error_deg_median": r + 150 * k}
                 for k in range(2)]
        (runs / f"A-s{s}" / "metrics.json").write_text(json.dumps(
            {"steps": 10, "offline": {"translation_error_m": t, "rotation_error_deg": r, "gripper_accuracy": 1.0,
                                      "samples": 18, "by_keyframe": by_kf}}))
    _eval_json(tmp_path / "A", [("A", s, {"t1": 10, "t2": 12}) for s in range(3)], runs=runs)
    text = write_results([tmp_path / "A"], tmp_path / "out")[0].read_text()
    assert "| A | 18 | 6.0 (5.0–7.0) | 16.0 (12.0–20.0) | 100 (100–100) |" in text
    # per task and keyframe: keyframe 1's errors (the wrong way round: median 150 deg more) apart from keyframe 0's
    assert "| A | t1 | 0 | 9 | 6.0 (5.0–7.0) | 16.0 (12.0–20.0) | 16.0 (12.0–20.0) | 100 (100–100) |" in text
    assert "| A | t1 | 1 | 9 | 12.0 (10.0–14.0) | 116.0 (112.0–120.0) | 166.0 (162.0–170.0) | 100 (100–100) |" in text


def test_results_say_where_the_failed_episodes_ended(tmp_path):
    """The failed episodes' end (results.json goal_offset) pooled over seeds, per condition and task: their number,
    the grasped among them, the horizontal distance and the height above the goal (median, min–max, cm); successes
    left out, and a results.json without the record gives no table."""
    from mov3d.analysis.eval_tables import write_results
    from mov3d.analysis.outcomes import write_results_json
    from mov3d.sim.evaluate import TaskResult

    offsets = {0: [[0.03, 0.04, 0.10], [0.0, 0.0, 0.0], [0.0, 0.01, 0.02]],  # episode 1 succeeded: not counted
               1: [[0.06, 0.08, -0.01], [0.3, 0.4, 0.0], [0.0, 0.0, 0.0]]}
    outcomes = {0: [0, 1, 0], 1: [0, 0, 1]}
    idents = [{"label": f"rvt-s{s}", "condition": "rvt", "train_seed": s, "weights_sha256": "ab" * 32} for s in (0, 1)]
    results = [[TaskResult("t1", "rvt", sum(outcomes[s]), 3, outcomes[s], grasped=[1, 1, 0], goal_offsets=offsets[s])]
               for s in (0, 1)]
    write_results_json(tmp_path / "A", idents, results, 0, 0, 3, ["t1"])
    assert json.loads((tmp_path / "A" / "results.json").read_text())["policies"][1]["tasks"]["t1"]["goal_offset"] == offsets[1]
    text = write_results([tmp_path / "A"], tmp_path / "out")[0].read_text()
    # failures: s0 e0 (5 cm, +10), s0 e2 (1 cm, +2, not grasped), s1 e0 (10 cm, -1), s1 e1 (50 cm, 0)
    assert "| rvt | t1 | 4 | 3 | 7.5 (1.0–50.0) | 1.0 (-1.0–10.0) |" in text
    from mov3d.analysis.outcomes import FIXED

    fixed = [{**i, "label": i["label"] + FIXED, "condition": "rvt" + FIXED} for i in idents]
    write_results_json(tmp_path / "F", fixed, results, 0, 0, 3, ["t1"])  # a control twin: its own condition's rows
    text = write_results([tmp_path / "A", tmp_path / "F"], tmp_path / "outF")[0].read_text()
    assert f"| rvt{FIXED} | t1 | 4 | 3 | 7.5 (1.0–50.0) |" in text
    write_results_json(tmp_path / "B", idents[:1], [[TaskResult("t1", "rvt", 1, 3, outcomes[0])]], 0, 0, 3, ["t1"])
    assert "Where the failed episodes end" not in write_results([tmp_path / "B"], tmp_path / "out2")[0].read_text()


def test_each_policy_is_paired_with_its_control_twin_by_episode_with_an_exact_mcnemar_test(tmp_path):
    """mov3d results pairs ``rvt-s<k>`` with ``rvt-s<k> [fixed rotation]`` episode by episode: the discordant
    counts pooled over seeds and tasks, computed here from the outcome arrays, and the exact McNemar p against
    scipy's binomial test; twins of other weights are refused."""
    from scipy import stats

    from mov3d.analysis.eval_tables import p_text, write_results
    from mov3d.analysis.outcomes import FIXED, write_results_json
    from mov3d.analysis.significance import mcnemar
    from mov3d.sim.evaluate import TaskResult

    rng = np.random.default_rng(5)
    tasks, n = ("t1", "t2"), 25
    given = rng.random((3, 2, n)) < 0.5  # [seed, task, episode]
    fixed = given & (rng.random((3, 2, n)) < 0.6) | (rng.random((3, 2, n)) < 0.1)

    def write(folder, outcomes, tag, sha="ab" * 32):
        idents = [{"label": f"rvt-s{s}{tag}", "condition": "rvt" + tag, "train_seed": s, "weights_sha256": sha}
                  for s in range(3)]
        results = [[TaskResult(t, "rvt", int(outcomes[s, i].sum()), n, [int(x) for x in outcomes[s, i]])
                    for i, t in enumerate(tasks)] for s in range(3)]
        return write_results_json(folder, idents, results, 0, 0, n, list(tasks))

    write(tmp_path / "given", given, "")
    write(tmp_path / "fixed", fixed, FIXED)
    md, _ = write_results([tmp_path / "given", tmp_path / "fixed"], tmp_path / "out")
    b, c = int((given & ~fixed).sum()), int((~given & fixed).sum())
    assert b != c and b + c > 20
    p = mcnemar(b, c)
    assert math.isclose(p, stats.binomtest(min(b, c), b + c, 0.5).pvalue, rel_tol=1e-12)
    assert mcnemar(0, 0) == 1.0 and mcnemar(3, 3) == 1.0 and math.isclose(mcnemar(0, 5), 2 / 32)
    row = (f"| rvt | rvt{FIXED} | 0, 1, 2 | 150 | {int(given.sum())} | {int(fixed.sum())} | {b} | {c} | "
           f"{100 * (b - c) / 150:+.1f} | {p:.3f} |")
    assert row in md.read_text()
    twins = list(__import__("csv").DictReader(open(tmp_path / "out" / "twins.csv")))
    assert len(twins) == 6 and sum(int(r["only_policy"]) for r in twins) == b
    write(tmp_path / "other", fixed, FIXED, sha="cd" * 32)
    with pytest.raises(Mov3dError, match="other weights"):
        write_results([tmp_path / "given", tmp_path / "other"], tmp_path / "out2")
    text = md.read_text()
    for s in range(3):  # each seed's own McNemar, from its own discordant episodes
        bs, cs = int((given[s] & ~fixed[s]).sum()), int((~given[s] & fixed[s]).sum())
        assert (f"| rvt | rvt{FIXED} | {s} | 50 | {bs} | {cs} | {100 * (bs - cs) / 50:+.1f} | "
                f"{p_text(mcnemar(bs, cs), 3)} |") in text
    assert "| rvt | rvt" + FIXED + " | 3 | " in text and "0.25 |" in text  # over seeds: the sign-flip's floor


def test_sign_flip_is_the_exact_permutation_test_with_its_floor():
    """Against the enumeration by hand: d = (3, -1, 1) has sums +-3 +-1 +-1 in {5, 3, 3, 1, -1, -3, -3, -5}, of
    which 6 of 8 reach |3| -> p = 0.75; three positive differences reach only the floor 2 / 8."""
    from mov3d.analysis.significance import sign_flip

    assert sign_flip(np.array([3.0, -1.0, 1.0])) == {"p": 0.75, "floor": 0.25, "n": 3}
    assert sign_flip(np.array([0.24, 0.12, 0.07]))["p"] == 0.25
    assert sign_flip(np.array([0.1, 0.2, 0.3, 0.4, 0.5]))["p"] == 2 / 32
    assert sign_flip(np.zeros(3))["p"] == 1.0


def test_the_bootstrap_resamples_episodes_and_seeds_together():
    """A difference constant over seeds and episodes has a zero-width interval at it; variation over episodes alone
    (every seed alike) or over seeds alone (every episode alike) each widens it, so both are resampled; the same
    arguments give the same interval. Against a float64 reference of the draws written out."""
    from mov3d.analysis.significance import bootstrap_episodes_seeds

    ones, zeros = np.ones((3, 10)), np.zeros((3, 10))
    r = bootstrap_episodes_seeds(ones, zeros, draws=200)
    assert (r["mean"], r["ci_low"], r["ci_high"]) == (1.0, 1.0, 1.0)
    by_episode = np.tile(np.arange(10) % 2, (3, 1)).astype(float)  # seeds alike, episodes differ
    r = bootstrap_episodes_seeds(by_episode, zeros, draws=2000)
    assert r["ci_low"] < 0.5 < r["ci_high"] and r["ci_high"] - r["ci_low"] > 0.2
    by_seed = np.array([[1.0] * 10, [0.0] * 10, [1.0] * 10])  # episodes alike, seeds differ
    r = bootstrap_episodes_seeds(by_seed, zeros, draws=2000)
    assert r["ci_low"] < 0.67 < r["ci_high"] and r["ci_high"] - r["ci_low"] > 0.3
    rng = np.random.default_rng(3)
    a, b = (rng.random((3, 40)) < 0.5).astype(float), (rng.random((3, 40)) < 0.3).astype(float)
    got = bootstrap_episodes_seeds(a, b, draws=500, seed=7)
    assert got == bootstrap_episodes_seeds(a, b, draws=500, seed=7)
    g = np.random.default_rng([7, 3, 40])
    ref = []
    for _ in range(500):
        rows, cols = g.integers(0, 3, 3), g.integers(0, 40, 40)
        ref.append(sum((a[i, j] - b[i, j]) for i in rows for j in cols) / 120)
    assert math.isclose(got["ci_low"], float(np.quantile(ref, 0.025)), abs_tol=1e-12)
    assert math.isclose(got["ci_high"], float(np.quantile(ref, 0.975)), abs_tol=1e-12)


def test_the_cost_table_gives_a_peers_training_cpu_and_each_policys_ms_per_decision(tmp_path):
    """A LeRobot peer's results.json entry carries its training CPU-s (``train_cpu_s``; its spec names no mov3d run)
    and every timed evaluation its ms per decision and decisions per episode: the cost table shows both, the mean
    over the evaluations of a condition; evaluations without the timing leave the column out."""
    import json as _json

    from mov3d.analysis.eval_tables import write_results

    _eval_json(tmp_path / "old", [("rvt", 0, {"t1": 3, "t2": 4}), ("rvt", 1, {"t1": 5, "t2": 4})])
    md, _ = write_results([tmp_path / "old"], tmp_path / "o1")
    assert "ms per decision" not in md.read_text()
    for seed, (ms, calls, cpu) in enumerate(((40.0, 300.0, 7000.0), (60.0, 200.0, 8000.0))):
        folder = _eval_json(tmp_path / f"act{seed}", [("act", seed, {"t1": 1, "t2": 2})])
        doc = _json.loads((folder / "results.json").read_text())
        doc["policies"][0].update(spec=f"lerobot:/nowhere/act-s{seed}", train_cpu_s=cpu, act_ms_per_call=ms,
                                  act_calls_per_episode=calls,
                                  train_curve=[[s, 10.0 / s] for s in range(50, 1001, 50)])
        (folder / "results.json").write_text(_json.dumps(doc))
    md, _ = write_results([tmp_path / "old", tmp_path / "act0", tmp_path / "act1"], tmp_path / "o2")
    text = md.read_text()
    assert "| act | 7500 (7000–8000) | 1.50 | 50.0 (250.0) |" in text and "| rvt | – | 1.50 | – |" in text
    # the learning curve: the logged loss nearest 10, 25, 50, 75, 100 % of the 1,000 steps (100, 250, 500, 750, 1000)
    assert "| act | 0 | 1000 | 0.100 | 0.040 | 0.020 | 0.013 | 0.010 |" in text and "| act | 1 | 1000 |" in text

"""The robot path end to end, where success can be measured: Meta-World episodes written as the bags a robot
records -> `mov3d demos import` -> `demos info --json` -> `train finetune --config finetune_real` -> `mov3d predict`
on a bag -> `mov3d eval --camera` through `mov3d.policy.load(RUN).act`; and the deployment path deciding exactly
what the simulator's own path decides on the same observation."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from mov3d.cli import app

runner = CliRunner()


def _ok(args):
    r = runner.invoke(app, [str(a) for a in args])
    assert r.exit_code == 0, (args, r.output)
    return r


def _tiny_policy(tmp_path, tasks=("reach-v3",)):
    import torch

    from mov3d.config import load_recipe
    from mov3d.policy.io import save_policy
    from mov3d.policy.rvt import MultiviewPolicy, PolicyConfig

    recipe = load_recipe("finetune_tiny")
    torch.manual_seed(0)
    model = MultiviewPolicy(PolicyConfig.from_recipe(recipe, tasks))
    save_policy(tmp_path / "run", model, {"kind": "none"}, recipe)
    return tmp_path / "run"


def test_act_decides_what_the_simulators_own_path_decides(tmp_path, monkeypatch):
    """One camera (corner), the same observation: the policy's native evaluation path (camera dicts ->
    frames_to_cloud) and the deployment path (ROS intrinsics, optical-frame pose, depth in metres -> act) send the
    controller the same target and gripper command."""
    from mov3d.policy import load
    from mov3d.sim import make_task
    from mov3d.sim.episodes import EVAL_SEED_OFFSET
    from mov3d.sim.policies import cloud_decision, deployed_decision

    run = _tiny_policy(tmp_path)
    policy = load(run)
    sim = make_task("metaworld", "reach-v3", seed=0, cameras=("corner",))
    sent = []
    for e in (0, 1):
        sim.reset(EVAL_SEED_OFFSET + e)
        sent.append((cloud_decision(sim, policy, 0)(), deployed_decision(sim, policy, "reach-v3")()))
    sim.close()
    assert len(sent) == 2
    for native, deployed in sent:
        np.testing.assert_allclose(deployed.position, native.position, atol=1e-5)
        assert deployed.gripper_open == native.gripper_open


@pytest.mark.slow
def test_bags_in_policy_out(tmp_path):
    demos, bags, real = tmp_path / "native", tmp_path / "bags", tmp_path / "imported"
    _ok(["demos", "generate", "--tasks", "reach-v3", "--episodes", 2, "--out", demos, "--as-bags", bags])
    recordings = sorted((bags / "reach-v3").iterdir())
    assert [p.name for p in recordings] == ["episode0", "episode1"]
    r = _ok(["demos", "import", *recordings, "--out", real, "--task", "reach-v3"])  # no options: the defaults
    assert "2 episodes imported" in r.output
    native = json.loads(_ok(["demos", "info", demos, "--json"]).stdout)["episodes"]
    imported = json.loads(_ok(["demos", "info", real, "--json"]).stdout)["episodes"]
    assert [len(e["keyframes"]) for e in imported] == [len(e["keyframes"]) for e in native]
    for a, b in zip(imported, native):
        for ka, kb in zip(a["keyframes"], b["keyframes"]):
            assert ka["gripper_open"] == kb["gripper_open"]
            assert np.linalg.norm(np.subtract(ka["position"], kb["position"])) < 0.002
    run = tmp_path / "run"
    _ok(["train", "finetune", "--demos", real, "--config", "finetune_real", "--encoder", "none", "--out", run,
         "--set", "finetune.steps=2", "--set", "finetune.warmup_steps=1", "--set", "finetune.batch_size=2",
         "--set", "finetune.val_episodes=1"])
    from mov3d.demos.format import demos_fingerprint

    meta = json.loads((run / "policy.json").read_text())
    assert meta["demos"]["sha256"] == demos_fingerprint(real)  # the demonstrations' bytes it was trained on
    prov = json.loads((run / "metrics.json").read_text())["provenance"]
    assert prov["machine"]["cpu_capability"] and prov["versions"]["torch"]
    out = json.loads(_ok(["predict", recordings[0], "--policy", run, "--at", "0.5"]).stdout)
    a = out["action"]
    assert out["task"] == "reach-v3" and len(a["position"]) == 3 and isinstance(a["gripper_open"], bool)
    assert np.linalg.norm(a["quaternion"]) == pytest.approx(1.0)
    _ok(["eval", "--policy", run, "--camera", "corner", "--tasks", "reach-v3", "--episodes", 1, "--no-baselines",
         "--first-episode", 5, "--out", tmp_path / "eval"])
    doc = json.loads((tmp_path / "eval" / "results.json").read_text())
    p = doc["policies"][0]
    assert p["label"] == "run" and p["camera"] == "corner" and p["via"] == "act" and p["tasks"]["reach-v3"]["episodes"] == 1
    r = runner.invoke(app, ["eval", "--policy", str(run), "--camera", "wrist", "--tasks", "reach-v3",
                            "--episodes", "1", "--no-baselines", "--out", str(tmp_path / "e2")])
    assert r.exit_code == 2 and "unknown Meta-World camera wrist" in r.output

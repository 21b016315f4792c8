"""Commands that infer what a run knows, one clear line for each wrong call, and nothing reported that was not done
(issue "Docs that run as written"): eval takes the simulator from the policy, finetune the recipe from the
demonstrations' simulator; demos show, serve and predict refuse in one line naming what was given."""

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mov3d.cli import cli

runner = CliRunner()


def one_line_error(r) -> str:
    lines = [ln for ln in r.output.splitlines() if ln.strip() and not ln.startswith("INFO")]
    assert r.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error: "), r.output
    return lines[0]


@pytest.mark.slow
def test_robosuite_finetune_without_config_and_eval_without_sim(tmp_path):
    pytest.importorskip("robosuite")
    from mov3d.sim.generate import generate_demos

    generate_demos(["LiftBar"], 2, tmp_path / "D", seed=0, sim="robosuite", size=64)
    sets = ["--set", "finetune.steps=2", "--set", "finetune.batch_size=2", "--set", "finetune.warmup_steps=1",
            "--set", "policy.dim=32", "--set", "policy.heads=2", "--set", "policy.img_size=64",
            "--set", "policy.heatmap_size=16"]
    r = runner.invoke(cli, ["train", "finetune", "--demos", str(tmp_path / "D"), "--out", str(tmp_path / "run"), *sets])
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "run" / "policy.json").read_text())
    assert doc["recipe"]["recipe"]["name"] == "finetune_robosuite" and doc["demos"]["sim"] == "robosuite"
    r = runner.invoke(cli, ["eval", "--policy", str(tmp_path / "run"), "--episodes", "1", "--no-baselines",
                            "--first-episode", "30", "--out", str(tmp_path / "eval")])
    assert r.exit_code == 0, r.output
    res = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert res["sim"] == "robosuite"
    prov = res["provenance"]  # what made the evaluation: versions, machine, commit, the decision budget
    from importlib.metadata import version
    assert prov["versions"]["robosuite"] == version("robosuite") and prov["versions"]["mujoco"] == version("mujoco")
    assert prov["budget"]["max_decisions"] > 0 and prov["budget"]["max_steps"]["LiftBar"] > 0 and "cpu" in prov["machine"]
    pol = next(p for p in res["policies"] if p["label"].startswith("run"))
    assert pol["demos_sha256"] == doc["demos"]["sha256"]
    # the cost of acting: one keyframe decision's wall ms, at most the budget's decisions per episode
    assert pol["act_ms_per_call"] > 0 and 1 <= pol["act_calls_per_episode"] <= prov["budget"]["max_decisions"]
    line = one_line_error(runner.invoke(cli, ["eval", "--policy", str(tmp_path / "run"), "--sim", "metaworld",
                                              "--episodes", "1", "--no-baselines", "--out", str(tmp_path / "e2")]))
    assert "--sim metaworld" in line and "robosuite" in line


def test_policy_sim_of_runs_recorded_and_older(tmp_path):
    """A run's recorded demonstrations' simulator, else the simulator whose tasks its task table names."""
    from mov3d.sim import policy_sim, resolve_sim

    for name, tasks, sim in (("old-rs", ["LiftBar"], None), ("old-mw", ["reach-v3"], None), ("new", ["x"], "robosuite")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "policy.json").write_text(json.dumps({"config": {"tasks": tasks}, "demos": {"sim": sim}}))
    assert policy_sim(str(tmp_path / "old-rs")) == "robosuite" and policy_sim(str(tmp_path / "old-mw")) == "metaworld"
    assert policy_sim(str(tmp_path / "new")) == "robosuite" and policy_sim("expert") is None
    assert resolve_sim(None, [str(tmp_path / "old-rs")]) == "robosuite" and resolve_sim(None, []) == "metaworld"
    from mov3d.errors import Mov3dError

    with pytest.raises(Mov3dError, match="--sim metaworld: the policy .* was trained in robosuite"):
        resolve_sim("metaworld", [str(tmp_path / "old-rs")])


def test_default_finetune_recipe_follows_the_demonstrations(tmp_path):
    from mov3d.train.runs import default_finetune_recipe

    for sim in ("robosuite", "metaworld"):
        ep = tmp_path / sim / "t" / "all_variations" / "episodes" / "episode0"
        ep.mkdir(parents=True)
        (ep / "low_dim_obs.pkl").write_bytes(b"")
        (ep / "meta.json").write_text(json.dumps({"sim": sim}))
    assert default_finetune_recipe(tmp_path / "robosuite") == "finetune_robosuite"
    assert default_finetune_recipe(tmp_path / "metaworld") == "finetune_metaworld"


def test_wrong_calls_are_one_line(tmp_path):
    from mov3d.sim.generate import generate_demos

    generate_demos(["reach-v3"], 1, tmp_path / "D", seed=0, size=32)
    r = runner.invoke(cli, ["demos", "show", str(tmp_path / "D"), "--out", str(tmp_path / "x.png")])
    assert r.exit_code == 0 and "the first episode of the folder given" in r.output and (tmp_path / "x.png").exists()
    line = one_line_error(runner.invoke(cli, ["demos", "show", str(tmp_path), "--out", str(tmp_path / "y.png")]))
    assert "not an episode folder" in line
    runs = tmp_path / "runs"
    runs.mkdir()
    for cmd in (["serve", "--policy", str(runs / "nosuch"), "--port", "0"],
                ["eval", "--policy", str(runs / "nosuch"), "--episodes", "1", "--no-baselines"]):
        assert f"no policy at {runs / 'nosuch'}" in one_line_error(runner.invoke(cli, cmd))
    line = one_line_error(runner.invoke(cli, ["eval", "--policy", "expert", "--fixed-rotation", "--episodes", "1",
                                              "--no-baselines", "--out", str(tmp_path / "e")]))
    assert "--fixed-rotation" in line and "expert" in line
    assert not (tmp_path / "e").exists()


def test_predict_past_the_recording_names_its_length_and_reports_the_time_used(tmp_path):
    pytest.importorskip("rosbags")
    from recordings import record

    from mov3d.demos.ros import read_frame
    from mov3d.errors import Mov3dError

    record(tmp_path / "rec", n=30)  # 30 frames at 30 Hz: 0.97 s
    f = read_frame(tmp_path / "rec", at=0.5)
    assert abs(f.at_s - 0.5) < 1 / 30
    with pytest.raises(Mov3dError, match=r"--at 999: the recording's colour frames span 0 to 0.97 s"):
        read_frame(tmp_path / "rec", at=999)


def test_demos_show_on_robosuite_says_where_the_frames_are(tmp_path):
    """A robosuite episode is in robosuite's world frame (its origin under the table), with the robot base's pose
    recorded beside the episodes (OUT/<task>/frame.json); demos show names both origins and says when one falls
    outside the image; two targets one view lines up but 10 cm apart keep their own labels."""
    pytest.importorskip("robosuite")
    from mov3d.demos.format import read_episode
    from mov3d.demos.show import show_episode, target_labels
    from mov3d.sim.generate import generate_demos

    generate_demos(["LiftBar"], 1, tmp_path / "D", seed=0, sim="robosuite", size=64)
    rec = json.loads((tmp_path / "D" / "LiftBar" / "frame.json").read_text())
    assert rec["frame"] == "robosuite world" and rec["robot_base_pose"][:3] == [-0.56, 0.0, 0.912]
    ep_dir = tmp_path / "D" / "LiftBar" / "all_variations" / "episodes" / "episode0"
    assert read_episode(ep_dir).meta["robot_base_pose"] == rec["robot_base_pose"]
    line = show_episode(ep_dir, tmp_path / "a.png", "agentview").lines()[0]
    assert "robosuite world frame origin at pixel" in line and "outside the 64 x 64 image" in line
    assert "robot base origin" in line
    uv = np.array([[10.0, 10.0], [12.0, 11.0]])
    assert target_labels(uv, [1, 2]) == [(0, "1,2")]
    assert target_labels(uv, [1, 2], points=[[0, 0, 0], [0, 0, 0.1]]) == [(0, "1"), (1, "2")]
    assert target_labels(uv, [1, 2], points=[[0, 0, 0], [0, 0, 0.01]]) == [(0, "1,2")]

"""What an evaluation episode costs on each simulator, measured in one run: CPU seconds per episode of the expert,
the keyframe replay and a learned policy, and the learned policy's split per decision (cameras, cloud, act, the
controller's steps), one thread.

Meta-World: the policy experiment's geolink-s0 (weights from 3962361, read from the history) on two of its tasks;
robosuite: a run of the orientation experiment (``--robosuite-policy``, default experiments/robosuite/runs/rvt-s0)
on its three tasks. The same seeded evaluation episodes (1,000,000 + e) for every runner. Cameras are rendered only
when the policy decides (``mov3d.sim.policies``); the expert and the replay render nothing.

Usage: OMP_NUM_THREADS=1 python benchmarks/sim_cost.py [--episodes 3] [--robosuite-policy RUN]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from eval_speed import committed_run
from timing import ROOT


def decision_split(sim, policy, task: str, episodes: int) -> dict:
    """The learned policy's episodes with each decision's parts timed (CPU s): cameras, cloud, act, controller."""
    from mov3d.sim.base import policy_cloud
    from mov3d.sim.episodes import EVAL_SEED_OFFSET, execute_keyframe
    from mov3d.sim.policies import action_target

    t = {"cameras": 0.0, "cloud": 0.0, "act": 0.0, "controller": 0.0, "reset": 0.0}
    decisions = 0
    ti = policy.task_index(task)
    for e in range(episodes):
        c0 = time.process_time()
        sim.reset(EVAL_SEED_OFFSET + e)
        t["reset"] += time.process_time() - c0
        steps, was_open = 0, True
        for _ in range(25):
            if steps >= sim.max_steps:
                break
            c0 = time.process_time()
            frames = sim.observe()
            c1 = time.process_time()
            xyz, rgb = policy_cloud(sim, policy.bounds, frames)
            c2 = time.process_time()
            target = action_target(policy.act_on_cloud(xyz, rgb, ti))
            c3 = time.process_time()
            n, ok = execute_keyframe(sim, target, was_open, sim.max_steps - steps)
            t["controller"] += time.process_time() - c3
            t["cameras"], t["cloud"], t["act"] = t["cameras"] + c1 - c0, t["cloud"] + c2 - c1, t["act"] + c3 - c2
            steps, was_open, decisions = steps + n, target.gripper_open, decisions + 1
            if ok:
                break
    return {k: v / episodes for k, v in t.items()} | {"decisions": decisions / episodes}


def per_episode(run, episodes: int) -> float:
    c0 = time.process_time()
    for e in range(episodes):
        run(e)
    return (time.process_time() - c0) / episodes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--robosuite-policy", type=Path, default=ROOT / "experiments/robosuite/runs/rvt-s0")
    a = ap.parse_args()
    torch.set_num_threads(1)
    from mov3d.policy import load
    from mov3d.sim import make_task
    from mov3d.sim.policies import parse_policy

    mw_run = committed_run(Path(tempfile.mkdtemp(prefix="mov3d-cost-")) / "geolink-s0")
    plan = [("metaworld", mw_run, ("button-press-wall-v3", "handle-press-side-v3")),
            ("robosuite", a.robosuite_policy, ("NutAssemblySquare", "LiftBar", "PickPlaceBar"))]
    print(f"CPU s per episode, {a.episodes} episodes per task, 1 thread")
    print("| simulator | task | expert | keyframe replay | learned policy | decisions | per decision: cameras, cloud, "
          "act, controller (ms) |")
    print("|---|---|---|---|---|---|---|")
    totals: dict = {}
    for sim_name, run, tasks in plan:
        policy = load(run)
        spec = parse_policy(str(run))
        for task in tasks:
            sim = make_task(sim_name, task, 0)
            try:
                ex = per_episode(parse_policy("expert").runner(sim, task), a.episodes)
                kf = per_episode(parse_policy("keyframe-expert").runner(sim, task), a.episodes)
                pol = per_episode(spec.runner(sim, task, policy), a.episodes)
                s = decision_split(sim, policy, task, a.episodes)
            finally:
                sim.close()
            d = max(s["decisions"], 1e-9)
            print(f"| {sim_name} | {task} | {ex:.2f} | {kf:.2f} | {pol:.2f} | {s['decisions']:.1f} | "
                  + ", ".join(f"{1000 * s[k] / d:.0f}" for k in ("cameras", "cloud", "act", "controller")) + " |",
                  flush=True)
            totals.setdefault(sim_name, []).append((ex, kf, pol))
    for sim_name, rows in totals.items():
        ex, kf, pol = np.mean(rows, axis=0)
        print(f"{sim_name}: mean over its tasks: expert {ex:.2f}, keyframe replay {kf:.2f}, learned policy {pol:.2f} "
              "CPU s per episode")


if __name__ == "__main__":
    main()

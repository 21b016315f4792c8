"""What an evaluation episode costs on each simulator, measured in one run: CPU seconds per episode of the expert,
the keyframe replay and a learned policy, and the learned policy's split per decision (cameras, act, the simulator's
control steps, the rest: the cloud and the keyframe driver), one thread, from the same episodes.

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


def timed(obj, name: str, into: dict, key: str, count: str | None = None) -> None:
    """Wrap ``obj.name`` (on the instance) so that its CPU seconds add up in ``into[key]`` (and its calls in
    ``into[count]``)."""
    fn = getattr(obj, name)

    def wrapper(*args, **kwargs):
        c0 = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            into[key] += time.process_time() - c0
            if count:
                into[count] += 1

    setattr(obj, name, wrapper)


def learned_episodes(sim, spec, task: str, policy, episodes: int) -> tuple[float, dict]:
    """The learned policy's episodes through its own runner (``PolicySpec.runner``: the evaluation's decision loop),
    with the simulator's cameras, its control steps and the policy's ``act_on_cloud`` timed on the instances: CPU s
    per episode and the parts per episode (the rest: the cloud, the keyframe driver's own work, resets)."""
    t = {"cameras": 0.0, "act": 0.0, "controller": 0.0, "decisions": 0}
    sim.observe()  # the renderer's one-time creation, outside the timing (an evaluation pays it once per task)
    timed(sim, "observe", t, "cameras")
    timed(sim, "step", t, "controller")
    timed(policy, "act_on_cloud", t, "act", count="decisions")
    try:
        total = per_episode(spec.runner(sim, task, policy), episodes)
    finally:
        for name in ("observe", "step"):
            del sim.__dict__[name]
        del policy.__dict__["act_on_cloud"]
    parts = {k: v / episodes for k, v in t.items()}
    parts["rest"] = total - parts["cameras"] - parts["act"] - parts["controller"]
    return total, parts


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
    print("| simulator | task | expert | keyframe replay | learned policy | decisions | per decision (ms): cameras | "
          "act | control steps | the rest |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    totals: dict = {}
    for sim_name, run, tasks in plan:
        policy = load(run)
        spec = parse_policy(str(run))
        for task in tasks:
            sim = make_task(sim_name, task, 0)
            try:
                ex = per_episode(parse_policy("expert").runner(sim, task), a.episodes)
                kf = per_episode(parse_policy("keyframe-expert").runner(sim, task), a.episodes)
                pol, s = learned_episodes(sim, spec, task, policy, a.episodes)
            finally:
                sim.close()
            d = max(s["decisions"], 1e-9)
            print(f"| {sim_name} | {task} | {ex:.2f} | {kf:.2f} | {pol:.2f} | {s['decisions']:.1f} | "
                  + " | ".join(f"{1000 * s[k] / d:.0f}" for k in ("cameras", "act", "controller", "rest")) + " |",
                  flush=True)
            totals.setdefault(sim_name, []).append((ex, kf, pol))
    for sim_name, rows in totals.items():
        ex, kf, pol = np.mean(rows, axis=0)
        print(f"{sim_name}: mean over its tasks: expert {ex:.2f}, keyframe replay {kf:.2f}, learned policy {pol:.2f} "
              "CPU s per episode")


if __name__ == "__main__":
    main()

"""The cost of acting in robosuite, a keyframe policy beside LeRobot's dense ones, on the same scene in one process:
CPU milliseconds per decision and per control step.

1. RVT alone (``--rvt RUN``, the baseline, measured first): one keyframe decision on the simulator's own path
   (every camera -> the cloud cropped to the policy's bounds -> ``Policy.act_on_cloud``), median over ``--decisions``.
2. Each ``--peer SPEC`` (``lerobot:RUN`` or ``lerobot:RUN:FIELD=VALUE+...``, as ``mov3d eval --policy`` takes it):
   ``act_dense`` at every control step for ``--steps`` steps from the episode's reset (the worker already started:
   its start is not counted), the simulator's cameras rendered at every step as the dense runner renders them; the
   policy runs its network only when its action queue is empty (the simulator's step itself is not counted) (ACT every 100 steps, Diffusion Policy every 8 or 32),
   so the mean over whole queues is the per-step cost, and the slowest step is one inference.
3. Per episode at the task's horizon: RVT alone's ``max_decisions`` decisions (the budget's ceiling) against a dense
   policy's ``max_steps`` steps; the ratio dense / keyframe.

CPU time is the benchmark process's (``time.process_time``) plus the worker's (its own ``process_time``, asked
before and after: ``LeRobotPolicy.worker_cpu_s``), on one thread (``OMP_NUM_THREADS=1``, as the evaluations run). Rendering is counted on both sides: RVT
alone renders its cameras once per decision, a dense policy its own cameras every step.

Usage: OMP_NUM_THREADS=1 python benchmarks/peer_act_cost.py --rvt experiments/robosuite/retrain/runs/rvt-s0 \\
           --peer lerobot:experiments/robosuite/peers/runs/act-s0 \\
           --peer lerobot:experiments/robosuite/peers/runs/diffusion-s0 \\
           --peer lerobot:experiments/robosuite/peers/runs/diffusion-s0:num_inference_steps=10+noise_scheduler_type=DDIM
"""

from __future__ import annotations

import argparse
import time

from mov3d.config import base_default
from mov3d.sim import default_cameras, make_task
from mov3d.sim.base import robot_state
from mov3d.sim.episodes import EVAL_SEED_OFFSET
from mov3d.sim.policies import cloud_decision, parse_policy
from timing import median_ms  # benchmarks/timing.py (a script's folder is on sys.path)


def rvt_cost(run: str, task: str, episode: int, decisions: int) -> float:
    """CPU ms of one keyframe decision of the mov3d policy ``run`` (median of ``decisions`` after one warm-up)."""
    from mov3d.policy import load

    policy = load(run)
    sim = make_task("robosuite", task, 0, cameras=default_cameras("robosuite"))
    try:
        sim.reset(EVAL_SEED_OFFSET + episode)
        decide = cloud_decision(sim, policy, policy.tasks.index(task))
        return median_ms(decide, decisions, clock=time.process_time)
    finally:
        sim.close()


def peer_cost(spec_text: str, task: str, episode: int, steps: int) -> dict:
    """CPU ms per control step of the dense policy ``spec_text`` over ``steps`` steps (this process's and its
    worker's), the slowest step's wall ms, and its action queue's length."""
    from mov3d.policy.lerobot import load

    spec = parse_policy(spec_text)
    policy = load(spec.run, dict(spec.overrides))
    sim = make_task("robosuite", task, 0, cameras=tuple(policy.cameras))
    try:
        sim.reset(EVAL_SEED_OFFSET + episode)
        policy.reset()  # the worker starts here, outside the timing
        k0, mine, walls = policy.worker_cpu_s(), 0.0, []
        for _ in range(steps):  # the observation and the decision timed, the simulator's step not
            c0, w0 = time.process_time(), time.perf_counter()
            action = policy.act_dense(sim.observe(), robot_state(sim), task)
            mine += time.process_time() - c0
            walls.append(time.perf_counter() - w0)
            sim.step(action)
        worker = policy.worker_cpu_s() - k0
        queue = policy.n_action_steps
    finally:
        policy.close()
        sim.close()
    return {"ms_per_step": 1000 * (mine + worker) / steps, "worker_share": worker / max(mine + worker, 1e-9),
            "slowest_wall_ms": 1000 * max(walls), "n_action_steps": queue}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rvt", required=True, help="a mov3d robosuite run (the baseline: RVT alone)")
    ap.add_argument("--peer", action="append", required=True, help="lerobot:RUN[:FIELD=VALUE+...] (repeatable)")
    ap.add_argument("--task", default="LiftBar")
    ap.add_argument("--episode", type=int, default=25)
    ap.add_argument("--decisions", type=int, default=5)
    ap.add_argument("--steps", type=int, default=64, help="control steps per peer (whole action queues: 64 = 2 x 32)")
    args = ap.parse_args()
    sim = make_task("robosuite", args.task, 0, cameras=(), size=8)
    horizon = sim.max_steps
    sim.close()
    decisions = int(base_default("eval.max_decisions"))
    rvt = rvt_cost(args.rvt, args.task, args.episode, args.decisions)
    print(f"task {args.task}, episode {args.episode}: horizon {horizon} control steps, at most {decisions} decisions")
    print(f"RVT alone ({args.rvt}): {rvt:.0f} CPU-ms per keyframe decision; an episode at the budget's ceiling "
          f"{decisions * rvt / 1000:.1f} CPU-s of deciding")
    for text in args.peer:
        r = peer_cost(text, args.task, args.episode, args.steps)
        episode_s = horizon * r["ms_per_step"] / 1000
        print(f"{text}: {r['ms_per_step']:.1f} CPU-ms per control step ({100 * r['worker_share']:.0f} % in LeRobot's "
              f"worker; one inference every {r['n_action_steps']} steps, the slowest step {r['slowest_wall_ms']:.0f} "
              f"wall-ms); a {horizon}-step episode {episode_s:.1f} CPU-s of acting, "
              f"{episode_s / (decisions * rvt / 1000):.2f} x RVT alone's ceiling")


if __name__ == "__main__":
    main()

"""Seconds per evaluated episode, clean vs perturbed, in one run: what sizes `mov3d eval --perturb` can afford.

For the scripted expert and (with ``--policy RUN``) a finetuned policy, per task: build the task once per
condition (timed separately: the perturbed model is compiled through MjSpec), then run ``--episodes`` seeded
evaluation episodes under ``none`` (the baseline) and under each ``--conditions`` entry, and print wall and CPU
seconds per episode and the ratio perturbed / clean. A policy that fails its episodes runs all 25 keyframes
(the worst case); a successful one stops early.

Usage: OMP_NUM_THREADS=1 python benchmarks/eval_episode.py [--policy RUN] [--tasks reach-v3,pick-place-v3]
       [--episodes 4] [--conditions all]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", type=Path, default=None)
    ap.add_argument("--tasks", default="reach-v3,button-press-v3,drawer-open-v3,pick-place-v3")
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--conditions", default="all")
    a = ap.parse_args()

    import torch

    from mov3d.sim import make_task
    from mov3d.sim.perturb import Perturbation, parse_settings
    from mov3d.sim.policies import parse_policy, run_expert

    torch.set_num_threads(1)
    tasks = [t for t in a.tasks.split(",") if t]
    conds = ["none"] + [c for c in parse_settings(a.conditions) if c != "none"]
    runners = {"expert": lambda sim, e, task: run_expert(sim, e)}
    if a.policy is not None:
        from mov3d.policy import load

        pol, spec = load(a.policy), parse_policy(str(a.policy))
        runners[a.policy.name] = lambda sim, e, task: spec.runner(sim, task, pol)(e)
    print(f"{'runner':<12} {'condition':<10} {'build s':>8} {'wall s/ep':>10} {'cpu s/ep':>9} {'success':>8}")
    for name, run in runners.items():
        base = None
        for cond in conds:
            build = wall = cpu = 0.0
            wins = n = 0
            for task in tasks:
                t0 = time.perf_counter()
                sim = make_task("metaworld", task, 0, perturbation=None if cond == "none" else Perturbation(cond))
                build += time.perf_counter() - t0
                w0, c0 = time.perf_counter(), time.process_time()
                for e in range(a.episodes):
                    wins += bool(run(sim, e, task))
                    n += 1
                wall += time.perf_counter() - w0
                cpu += time.process_time() - c0
                sim.close()
            line = (f"{name:<12} {cond:<10} {build / len(tasks):>8.2f} {wall / n:>10.2f} {cpu / n:>9.2f} "
                    f"{wins:>4}/{n:<3}")
            if base is None:
                base = cpu / n
            else:
                line += f"  cpu ratio {cond} / none = {cpu / n / base:.2f}"
            print(line, flush=True)


if __name__ == "__main__":
    main()

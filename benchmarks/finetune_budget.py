"""The policy experiment's budget (docs/pilots.md "Meta-World: why 500 finetuning steps"): CPU-seconds of a
finetuning step for each encoder kind, with RVT alone as the baseline in the same process, and of evaluation
episodes; then the whole experiment's CPU time at ``--plan-steps`` finetuning steps.

1. ``--steps`` finetuning steps (``finetune_metaworld_cpu``, batch 8) of: RVT alone (``--encoder none``); a GeoLink
   encoder of the pretrain_tiny width at the policy's resolution (224 px, 14 x 14 tokens) finetuned jointly; the same
   encoder frozen. CPU seconds per step from each run's metrics.json (``time.process_time``), and the ratio to RVT
   alone.
2. ``--episodes`` evaluation episodes per task of the first two policies and of the expert, no-op and blind plan.
3. The experiment: 8 seeds x (RVT + 3 encoder conditions) finetunes, 32 x 100 policy episodes, 8 x 100 blank-image
   episodes, 3 x 100 control episodes, 2 pretraining runs (``--pretrain-steps`` x ``--pretrain-step-s``) — in hours
   on 2 cores.

One thread per process (run it with OMP_NUM_THREADS=1, as the experiment runs two processes side by side).

Usage: OMP_NUM_THREADS=1 python benchmarks/finetune_budget.py --demos DEMOS [--steps 10] [--episodes 2] [--plan-steps 500]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch

from mov3d.config import load_recipe
from mov3d.sim.evaluate import evaluate
from mov3d.train.finetune import run_finetune

TASKS = ["reach-v3", "button-press-v3", "drawer-open-v3", "pick-place-v3"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos", type=Path, required=True)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--plan-steps", type=int, default=500)
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--pretrain-steps", type=int, default=2000)
    ap.add_argument("--pretrain-step-s", type=float, default=0.5, help="CPU-s per pretraining step (measure it)")
    a = ap.parse_args()
    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp(prefix="mov3d-budget-"))
    enc = tmp / "encoder224.toml"
    enc.write_text('extends = "pretrain_tiny"\n[model]\nimg_size = 224\ntopk = 8\n')
    per_step = {}
    for name, spec, sets in [("rvt", "none", []), ("geolink-joint", "scratch", []),
                             ("geolink-frozen", "scratch", ["policy.encoder_mode='frozen'"])]:
        rec = load_recipe("finetune_metaworld_cpu", sets + [f"finetune.scratch_encoder_recipe='{enc}'",
                                                             "finetune.ckpt_every=100000"])
        run = tmp / name
        run_finetune(a.demos, run, rec, spec, max_steps=a.steps)
        t = json.loads((run / "metrics.json").read_text())["train_time_this_sitting"]
        per_step[name] = t["cpu_s"] / a.steps
        print(f"finetune step {name:15s} {per_step[name]:.2f} CPU-s  ({t['wall_s'] / a.steps:.2f} s wall)  "
              f"x{per_step[name] / per_step['rvt']:.2f} of RVT alone", flush=True)
    per_ep = {}
    for name, spec in [("geolink-joint", str(tmp / "geolink-joint")), ("rvt", str(tmp / "rvt")), ("expert", "expert"),
                       ("noop", "noop"), ("open-loop", f"open-loop:{a.demos}")]:
        c0 = time.process_time()
        evaluate(spec, TASKS, a.episodes, 0)
        per_ep[name] = (time.process_time() - c0) / (a.episodes * len(TASKS))
        print(f"eval episode {name:15s} {per_ep[name]:.2f} CPU-s", flush=True)
    S, n = a.plan_steps, a.seeds
    policy_ep = (per_ep["geolink-joint"] + per_ep["rvt"]) / 2
    control_ep = (per_ep["expert"] + per_ep["noop"] + per_ep["open-loop"]) / 3
    parts = {"finetunes": n * (per_step["rvt"] + 3 * per_step["geolink-joint"]) * S,
             "eval": 4 * n * 100 * policy_ep, "blank": n * 100 * policy_ep, "controls": 300 * control_ep,
             "pretraining": 2 * a.pretrain_steps * a.pretrain_step_s}
    total = sum(parts.values())
    print("experiment at %d steps: " % S + ", ".join(f"{k} {v:,.0f}" for k, v in parts.items())
          + f" CPU-s; total {total:,.0f} CPU-s = {total / 7200:.2f} h on 2 cores; one finetune "
            f"{per_step['rvt'] * S:,.0f} (RVT alone) to {per_step['geolink-joint'] * S:,.0f} CPU-s (GeoLink, joint)")


if __name__ == "__main__":
    main()

"""Finetune step, this checkout against a baseline commit (issue 25: d8bd993), side by side in one run.

Both versions run the same command in turn — ``mov3d train finetune --config finetune_metaworld_cpu --encoder ENC
--max-steps STEPS`` on the same demonstrations, one thread (OMP_NUM_THREADS=1) — the baseline from a ``git archive``
of ``--base`` put first on PYTHONPATH (the same virtual environment, so only mov3d's code differs). CPU seconds per
step come from each run's metrics.json (``train_time_this_sitting``: the training loop, ``time.process_time``);
the runs alternate ``--repeat`` times so that load on the machine falls on both alike, and the ratio is baseline /
this checkout of the per-version medians (> 1: this checkout is faster).

Usage: python benchmarks/finetune_step.py [--base d8bd993] [--steps 8] [--repeat 2] [--demos DEMOS]
       [--encoder experiments/policy/runs/pt-geolink/encoder.safetensors]
(without --demos, 4 Meta-World episodes each of reach-v3 and button-press-v3 are generated into a temporary folder:
with one per task held out, enough keyframes to fill the recipe's batch of 8, which the run checks).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from timing import ROOT, run_mov3d, side_by_side

from mov3d.config import load_recipe

BATCH = int(load_recipe("finetune_metaworld_cpu")["finetune"]["batch_size"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="d8bd993")
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--demos", type=Path)
    ap.add_argument("--encoder", default=str(ROOT / "experiments/policy/runs/pt-geolink/encoder.safetensors"))
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="mov3d-step-"))
    demos = a.demos
    if demos is None:
        demos = tmp / "demos"
        run_mov3d(ROOT, ["demos", "generate", "--sim", "metaworld", "--tasks", "reach-v3,button-press-v3",
                         "--episodes", "4", "--out", str(demos)])

    def measure(pythonpath: Path, out: Path) -> tuple[float, str]:
        run_mov3d(pythonpath, ["train", "finetune", "--config", "finetune_metaworld_cpu", "--demos", str(demos),
                               "--encoder", a.encoder, "--out", str(out), "--max-steps", str(a.steps)])
        m = json.loads((out / "metrics.json").read_text())
        if m["train_samples"] < BATCH:  # the trainer draws min(batch, samples) per step: a smaller step
            raise SystemExit(f"{demos}: {m['train_samples']} training samples, fewer than the recipe's batch {BATCH}")
        t = m["train_time_this_sitting"]
        return t["cpu_s"] / t["steps"], ""

    b, t = side_by_side(a.base, tmp, a.repeat, measure, "CPU-s per step")
    print(f"finetune step (finetune_metaworld_cpu, {Path(a.encoder).parent.name} finetuned jointly, 1 thread): "
          f"{a.base} {b:.3f} CPU-s, this checkout {t:.3f} CPU-s -> x{b / t:.2f}")


if __name__ == "__main__":
    main()

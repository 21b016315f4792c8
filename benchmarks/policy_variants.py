"""What a cheaper policy would buy: one forward + backward of the finetune_metaworld_cpu policy (batch 8, 5 views, the
experiment's GeoLink finetuned jointly, one thread) against variants of its shape, interleaved in one process.

Each variant is a ``--set`` list on the recipe; the ratio is the recipe's median CPU seconds / the variant's (> 1:
cheaper). Every variant is a change of the experiment (docs/results.md's policies were trained with the recipe), so
this only prices the options; it decides nothing about how well a variant learns.

Usage: OMP_NUM_THREADS=1 python benchmarks/policy_variants.py [--repeat 3]
       [--encoder experiments/policy/runs/pt-geolink/encoder.safetensors]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from mov3d.config import load_recipe
from mov3d.models.io import load_encoder
from mov3d.policy.rvt import MultiviewPolicy, PolicyConfig

VARIANTS = {
    "the recipe (4 heads, joint depth 2, 224 px)": [],
    "2 heads of 64": ["policy.heads=2"],
    "1 joint block": ["policy.joint_depth=1"],
    "policy at 112 px (GeoLink at 224)": ["policy.img_size=112", "policy.heatmap_size=28"],
}


def training_step(sets: list[str], encoder: str, batch: int = 8):
    """A closure running one forward + backward of the policy the recipe with ``sets`` builds, on fixed inputs."""
    torch.manual_seed(0)
    cfg = PolicyConfig.from_recipe(load_recipe("finetune_metaworld_cpu", sets), tasks=("a", "b", "c", "d"))
    model = MultiviewPolicy(cfg, load_encoder(encoder)).train()
    s, v = cfg.img_size, len(cfg.views)
    rgb = torch.randint(0, 256, (batch, v, 3, s, s), dtype=torch.uint8)  # [B, V, 3, S, S]
    depth = torch.randint(0, 65536, (batch, v, s, s), dtype=torch.int32).to(torch.uint16)  # [B, V, S, S]
    task = torch.zeros(batch, dtype=torch.long)

    def step() -> None:
        out = model.predict(rgb, depth, task, list(cfg.views))
        (out["heatmap"].logsumexp((-1, -2)).mean() + out["gripper"].sum()).backward()

    step()  # warm-up
    return step


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--encoder", default="experiments/policy/runs/pt-geolink/encoder.safetensors")
    a = ap.parse_args()
    torch.set_num_threads(1)
    steps = {name: training_step(sets, a.encoder) for name, sets in VARIANTS.items()}
    cpu: dict[str, list[float]] = {name: [] for name in VARIANTS}
    for _ in range(a.repeat):  # interleaved: load on the machine falls on every variant alike
        for name, step in steps.items():
            t0 = time.process_time()
            step()
            cpu[name].append(time.process_time() - t0)
    base = statistics.median(cpu[next(iter(VARIANTS))])
    for name, ts in cpu.items():
        print(f"{name:<44} {statistics.median(ts):.3f} CPU-s per forward + backward  x{base / statistics.median(ts):.2f}")


if __name__ == "__main__":
    main()

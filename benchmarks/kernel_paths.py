"""Do a training step's bits depend on the CPU kernels' code path? One forward + backward of the policy experiment's
policy (finetune_metaworld_cpu's size, RVT alone, a fixed random batch), one thread, in a fresh process per
setting; prints the sha256 of every gradient's bytes and the loss under the default kernels and under forced
alternatives: MKL's conditional numerical reproducibility (``MKL_CBWR``) and oneDNN's instruction-set cap
(``ONEDNN_MAX_CPU_ISA``). A different hash under a forced path means the same code and data give other bits on a
CPU whose default path is that one (docs/results.md "Held-out episodes": why retrained policies drift).

Usage: python benchmarks/kernel_paths.py
"""

from __future__ import annotations

import os
import subprocess
import sys

SETTINGS = [{}, {"MKL_CBWR": "AVX2"}, {"MKL_CBWR": "COMPATIBLE"}, {"ONEDNN_MAX_CPU_ISA": "AVX2"},
            {"ONEDNN_MAX_CPU_ISA": "SSE41"}]

STEP = r"""
import hashlib, torch
torch.set_num_threads(1)
from mov3d.config import load_recipe
from mov3d.policy.rvt import MultiviewPolicy, PolicyConfig
torch.manual_seed(0)
m = MultiviewPolicy(PolicyConfig.from_recipe(load_recipe("finetune_metaworld_cpu"), ("a",)))
g = torch.Generator().manual_seed(1)
rgb = torch.randint(0, 255, (8, 5, 3, 224, 224), generator=g, dtype=torch.uint8)
dep = torch.randint(0, 65535, (8, 5, 224, 224), generator=g).int()
o = m.predict(rgb, dep, torch.zeros(8, dtype=torch.long), m.cfg.views)
loss = o["heatmap"].logsumexp((-1, -2)).mean() + o["gripper"].sum()
loss.backward()
h = hashlib.sha256()
for p in m.parameters():
    h.update(p.grad.numpy().tobytes())
print(h.hexdigest()[:16], f"{loss.item():.9g}", torch.backends.cpu.get_cpu_capability())
"""


def main() -> None:
    print(f"{'setting':<28} {'gradients sha256':<17} {'loss':<13} torch capability")
    base = {k: v for k, v in os.environ.items() if k not in ("MKL_CBWR", "ONEDNN_MAX_CPU_ISA")}
    for extra in SETTINGS:
        out = subprocess.run([sys.executable, "-c", STEP], env={**base, "OMP_NUM_THREADS": "1", **extra},
                             capture_output=True, text=True, check=True).stdout.split()
        name = " ".join(f"{k}={v}" for k, v in extra.items()) or "default"
        print(f"{name:<28} {out[0]:<17} {out[1]:<13} {out[2]}")


if __name__ == "__main__":
    main()

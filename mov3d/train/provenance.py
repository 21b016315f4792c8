"""What made a run: the code (git commit, package versions) and the machine (CPU, the instruction set the
numerical libraries use), recorded in every training run's files.

Why the machine: a float32 training step's bits depend on the kernels MKL and oneDNN pick at run time for the CPU's
instruction set. Forcing another code path on one machine changes the gradients' bytes of a single policy step
(``MKL_CBWR=COMPATIBLE``, or ``ONEDNN_MAX_CPU_ISA=sse41``, against the default AVX2 path; docs/results.md
"Held-out episodes"), so a run retrained on another CPU drifts (≈ 1e-5 per weight over 500 steps) and a
reproduction check must know where each run was trained.
"""

from __future__ import annotations

import platform
import subprocess
from pathlib import Path


def git_commit() -> str | None:
    """The checkout's HEAD commit, or None outside a git checkout."""
    try:
        here = Path(__file__).resolve().parent
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                              timeout=5).stdout.strip() or None
    except Exception:
        return None


def versions() -> dict:
    """mov3d's and its numerical dependencies' versions."""
    import numpy as np
    import torch
    import webdataset

    import mov3d

    return {"mov3d": mov3d.__version__, "torch": torch.__version__, "numpy": np.__version__,
            "webdataset": getattr(webdataset, "__version__", "?"), "python": platform.python_version()}


def sim_versions(sim: str) -> dict:
    """The simulator's packages' versions: MuJoCo and robosuite or Meta-World (None where one is not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    def v(name: str):
        try:
            return version(name)
        except PackageNotFoundError:
            return None

    return {"mujoco": v("mujoco"), **({"robosuite": v("robosuite")} if sim == "robosuite" else {"metaworld": v("metaworld")})}


def machine() -> dict:
    """The CPU (its model name from /proc/cpuinfo where there is one), the SIMD capability torch's kernels use
    (``torch.backends.cpu.get_cpu_capability()``: AVX2, AVX512, ...), the threads torch uses."""
    import torch

    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": model, "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "torch_threads": torch.get_num_threads(), "platform": platform.platform()}

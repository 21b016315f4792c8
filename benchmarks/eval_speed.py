"""Evaluation and ``act``, this checkout against a baseline commit (issue 34: 3adb563), side by side in one run.

1. Evaluation: CPU seconds per added episode. Both versions run ``mov3d eval --sim metaworld --policy RUN --tasks
   A,B --episodes N --seed 0 --no-baselines`` with N = 1 and N = ``--episodes`` (5), one thread; per episode =
   (CPU(N) - CPU(1)) / ((N - 1) x tasks), so start-up and building the tasks cancel. Every episode's outcome is
   compared between the versions (the same seeded episodes: they must agree, else it stops).
2. ``act``: CPU milliseconds per call of ``mov3d.policy.load(RUN).act`` on one synthetic 640 x 480 RGB-D frame
   (benchmarks/act_latency.py's D435-like camera over Meta-World's table), one thread, median over ``--iters``
   calls after a warm-up, each version in its own process; the two Actions must be identical. Then the split of
   ``act`` (a second pass under cProfile): the cloud (cameras -> back-projected, cropped points), rendering the
   policy's views, the network's forward pass, decoding its outputs, the rest.

The baseline is a ``git archive`` of ``--base`` put first on PYTHONPATH with its own recipes (the same virtual
environment, so only mov3d's code differs); the versions alternate ``--repeat`` times so that load on the machine
falls on both alike; ratios are baseline / this checkout of the per-version medians (> 1: this checkout is faster).
The policy is the experiment's geolink-s0 (its weights from 3962361, read from the history), or ``--policy RUN``.

Usage: python benchmarks/eval_speed.py [--base 3adb563] [--policy RUN] [--tasks handle-press-side-v3,button-press-wall-v3]
       [--episodes 5] [--repeat 2] [--iters 10]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from timing import ROOT, archive_commit, run_mov3d

WEIGHTS_COMMIT = "3962361"  # the policy experiment's geolink-s0, weights committed while its evaluations ran
RUN_FILES = ("policy.json", "policy.safetensors", "metrics.json", "params.json")

ACT_SCRIPT = r"""
import json, sys, time
import numpy as np, torch
torch.set_num_threads(1)
sys.path.insert(0, sys.argv[2])
from act_latency import synthetic_frame
from mov3d.geometry import look_at
from mov3d.policy import load
pol = load(sys.argv[1])
K = np.array([[615.0, 0.0, 320.0], [0.0, 615.0, 240.0], [0.0, 0.0, 1.0]])
T = look_at([0.0, 0.2, 0.8], [0.0, 0.7, 0.1])
rgb, depth = synthetic_frame(K, T)
a = pol.act(rgb, depth, K, T, task=pol.tasks[0])
ts = []
for _ in range(int(sys.argv[3])):
    t0 = time.process_time()
    pol.act(rgb, depth, K, T, task=pol.tasks[0])
    ts.append(time.process_time() - t0)
import cProfile, pstats
prof = cProfile.Profile(timer=time.process_time)  # the split: a second, profiled pass over as many calls
prof.enable()
for _ in range(int(sys.argv[3])):
    pol.act(rgb, depth, K, T, task=pol.tasks[0])
prof.disable()
total, split = 0.0, {"cloud": 0.0, "render": 0.0, "network": 0.0, "decode": 0.0}
parts = {("policy/deploy.py", "cloud"): "cloud", ("render/__init__.py", "render_views"): "render",
         ("policy/rvt.py", "predict"): "network", ("policy/rvt.py", "decode"): "decode"}
for (path, _, name), (_, _, _, cum, _) in pstats.Stats(prof).stats.items():
    path = path.replace("\\", "/")
    for (tail, fn), part in parts.items():
        if name == fn and path.endswith(tail):
            split[part] += cum
    if name == "act" and path.endswith("policy/deploy.py"):
        total += cum
n = int(sys.argv[3])
split = {k: 1000 * v / n for k, v in split.items()} | {"other": 1000 * (total - sum(split.values())) / n}
import mov3d
print(json.dumps({"ms": 1000 * float(np.median(ts)), "action": a.as_dict(), "mov3d": mov3d.__file__,
                  "split": split}))
"""


def committed_run(dest: Path) -> Path:
    """geolink-s0's run folder as committed at ``WEIGHTS_COMMIT`` (policy.json, weights, metrics, params)."""
    dest.mkdir(parents=True, exist_ok=True)
    for f in RUN_FILES:
        blob = subprocess.run(["git", "-C", str(ROOT), "show", f"{WEIGHTS_COMMIT}:experiments/policy/runs/geolink-s0/{f}"],
                              check=True, capture_output=True).stdout
        (dest / f).write_bytes(blob)
    return dest


def with_recipes(base: Path) -> Path:
    """The archived baseline, its pipelines/ and manifests/ also inside its package (where an installed mov3d has
    them), so that the baseline reads its own recipes, not this checkout's."""
    import shutil

    for d in ("pipelines", "manifests"):
        if (base / d).is_dir() and not (base / "mov3d" / d).exists():
            shutil.copytree(base / d, base / "mov3d" / d)
    return base


def outcomes(out: Path) -> list[int]:
    """Every episode's outcome (0/1) of the one policy in an eval output's results.json, task by task."""
    pol = json.loads((out / "results.json").read_text())["policies"][0]
    return [o for task in sorted(pol["tasks"]) for o in pol["tasks"][task]["outcomes"]]


def act_ms(pythonpath: Path, run: Path, iters: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(pythonpath), "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", ACT_SCRIPT, str(run), str(ROOT / "benchmarks"), str(iters)], env=env,
                         check=True, capture_output=True, text=True, cwd=str(pythonpath)).stdout  # its own mov3d
    got = json.loads(out.strip().splitlines()[-1])
    if Path(got["mov3d"]).resolve() != (Path(pythonpath) / "mov3d" / "__init__.py").resolve():
        raise SystemExit(f"the act run imported {got['mov3d']}, not the mov3d of {pythonpath}")
    return got


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="3adb563")
    ap.add_argument("--policy", type=Path, default=None)
    ap.add_argument("--tasks", default="handle-press-side-v3,button-press-wall-v3")
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--iters", type=int, default=10)
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="mov3d-speed-"))
    run = (a.policy or committed_run(tmp / "runs" / "geolink-s0")).resolve()
    base = with_recipes(archive_commit(a.base, tmp / "base"))
    n_tasks = len([t for t in a.tasks.split(",") if t])
    per_episode: dict[str, list[float]] = {"base": [], "this": []}
    act: dict[str, list[float]] = {"base": [], "this": []}
    seen: dict[str, list] = {}
    splits: dict[str, list[dict]] = {}
    for r in range(a.repeat):
        for name, path in (("base", base), ("this", ROOT)):
            cpu = {}
            for n in (1, a.episodes):
                out = tmp / f"{name}-{r}-{n}"
                cpu[n] = run_mov3d(path, ["eval", "--sim", "metaworld", "--policy", str(run), "--tasks", a.tasks,
                                          "--episodes", str(n), "--seed", "0", "--no-baselines", "--out", str(out)])
                got = outcomes(out)
                if seen.setdefault(f"eval{n}", got) != got:
                    raise SystemExit(f"{out.name}: outcomes {got} differ from {seen[f'eval{n}']}")
            per_episode[name].append((cpu[a.episodes] - cpu[1]) / ((a.episodes - 1) * n_tasks))
            got = act_ms(path, run, a.iters)
            if seen.setdefault("action", got["action"]) != got["action"]:
                raise SystemExit(f"{name}: act gave {got['action']}, not {seen['action']}")
            act[name].append(got["ms"])
            splits.setdefault(name, []).append(got["split"])
            label = a.base if name == "base" else "this checkout"
            print(f"{label} run {r}: {per_episode[name][-1]:.3f} CPU-s per added episode "
                  f"({sum(seen[f'eval{a.episodes}'])}/{len(seen[f'eval{a.episodes}'])} successes), act {got['ms']:.1f} ms",
                  flush=True)
    eb, et = statistics.median(per_episode["base"]), statistics.median(per_episode["this"])
    ab, at = statistics.median(act["base"]), statistics.median(act["this"])
    print(f"evaluation ({run.name}, {a.tasks}, {a.episodes} - 1 episodes, 1 thread): {a.base} {eb:.3f} CPU-s per episode, "
          f"this checkout {et:.3f} -> x{eb / et:.2f}; outcomes identical episode by episode")
    print(f"act (640 x 480 RGB-D, 1 thread): {a.base} {ab:.1f} ms, this checkout {at:.1f} ms -> x{ab / at:.2f}; "
          f"the same Action {seen['action']}")
    for name in ("base", "this"):  # cProfile's cumulative CPU ms per call (profiling adds a little to each part)
        med = {k: statistics.median(s[k] for s in splits[name]) for k in splits[name][0]}
        print(f"act split, {a.base if name == 'base' else 'this checkout'} (cProfile, ms per call): "
              + ", ".join(f"{k} {v:.1f}" for k, v in med.items()))


if __name__ == "__main__":
    main()

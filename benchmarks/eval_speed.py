"""Evaluation seconds per episode, this checkout against a baseline commit (issue 25: d8bd993), side by side in one run.

Both versions run the same command in turn — ``mov3d eval --sim metaworld --policy RUN --episodes N --seed 0
--no-baselines`` on the same seeded episodes, one thread (OMP_NUM_THREADS=1) — the baseline from a ``git archive`` of
``--base`` put first on PYTHONPATH (the same virtual environment). Per version: CPU seconds of the whole command
(start-up, task setup and every episode) per evaluated episode, and every episode's outcome (the same episodes:
they must agree, else it stops); the runs alternate ``--repeat`` times so that load on the machine falls on both alike, and the ratio is
baseline / this checkout of the per-version medians (> 1: this checkout is faster).

Usage: python benchmarks/eval_speed.py [--base d8bd993] [--policy experiments/policy/retrain/runs/geolink-s0]
       [--episodes 2] [--repeat 2]
(the tasks are the policy's own.)
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from timing import ROOT, run_mov3d, side_by_side


def outcomes(out: Path) -> list[int]:
    """Every episode's outcome (0/1) of the one policy in an eval output's results.json, task by task."""
    pol = json.loads((out / "results.json").read_text())["policies"][0]
    return [o for task in sorted(pol["tasks"]) for o in pol["tasks"][task]["outcomes"]]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="d8bd993")
    ap.add_argument("--policy", type=Path, default=ROOT / "experiments/policy/retrain/runs/geolink-s0")
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="mov3d-eval-"))
    n_tasks = len(json.loads((a.policy / "policy.json").read_text())["config"]["tasks"])
    first: list[list[int]] = []  # the first run's outcomes: every run evaluates the same episodes

    def measure(pythonpath: Path, out: Path) -> tuple[float, str]:
        cpu = run_mov3d(pythonpath, ["eval", "--sim", "metaworld", "--policy", str(a.policy), "--episodes",
                                     str(a.episodes), "--seed", "0", "--no-baselines", "--out", str(out)])
        got = outcomes(out)
        first.append(got)
        if got != first[0]:
            raise SystemExit(f"{out.name}: outcomes {got} differ from the first run's {first[0]}")
        return cpu / (n_tasks * a.episodes), f", {sum(got)}/{len(got)} successes"

    b, t = side_by_side(a.base, tmp, a.repeat, measure, "CPU-s per episode")
    print(f"evaluation ({a.policy.name}, {n_tasks} tasks x {a.episodes} episodes, start-up included, 1 thread): "
          f"{a.base} {b:.2f} CPU-s per episode, this checkout {t:.2f} -> x{b / t:.2f}")

if __name__ == "__main__":
    main()

"""What the benchmarks here time with: the median wall milliseconds of a call after one warm-up call, and (for the
side-by-side ratios against a baseline commit) a ``git archive`` of that commit and ``mov3d`` run from either
checkout in a subprocess, one thread, its CPU seconds counted."""

from __future__ import annotations

import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def median_ms(fn, repeat: int, clock=time.perf_counter) -> float:
    """Call ``fn()`` once to warm up, then ``repeat`` times; the median time in milliseconds by ``clock`` (wall
    time, or ``time.process_time`` for this process's CPU time)."""
    fn()
    ts = []
    for _ in range(repeat):
        t0 = clock()
        fn()
        ts.append(clock() - t0)
    return 1000 * float(np.median(ts))


def archive_commit(commit: str, dest: Path) -> Path:
    """The tree of ``commit`` extracted into ``dest`` (a folder to put first on PYTHONPATH): the baseline's code in
    this virtual environment, so that only mov3d's code differs between the two sides."""
    dest.mkdir(parents=True, exist_ok=True)
    tree = subprocess.run(["git", "-C", str(ROOT), "archive", commit], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=tree, check=True)
    return dest


def run_mov3d(pythonpath: Path, args: list[str]) -> float:
    """``python -m mov3d ARGS`` with the mov3d of ``pythonpath``, one thread; the CPU seconds (user + system) it took.
    It runs in ``pythonpath`` itself: ``python -m`` puts the working directory first on sys.path, so run from this
    checkout every version would import this checkout's mov3d (paths in ``args`` must be absolute)."""
    env = {**os.environ, "PYTHONPATH": str(pythonpath), "OMP_NUM_THREADS": "1"}
    env.pop("MOV3D_WORK", None)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([sys.executable, "-m", "mov3d", *args], env=env, check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL, cwd=str(pythonpath))
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def side_by_side(commit: str, tmp: Path, repeat: int, measure, unit: str) -> tuple[float, float]:
    """``measure(pythonpath, out) -> (value, note)`` for the baseline ``commit`` (archived into ``tmp/base``) and
    this checkout in turn, ``repeat`` times, so that load on the machine falls on both alike; each value printed in
    ``unit`` with its note. Returns the per-version medians (baseline, this checkout)."""
    base = archive_commit(commit, tmp / "base")
    values: dict[str, list[float]] = {"base": [], "this": []}
    for r in range(repeat):
        for name, path in (("base", base), ("this", ROOT)):
            v, note = measure(path, tmp / f"{name}-{r}")
            values[name].append(v)
            print(f"{commit if name == 'base' else 'this checkout'} run {r}: {v:.3f} {unit}{note}", flush=True)
    return statistics.median(values["base"]), statistics.median(values["this"])

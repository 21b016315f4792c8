"""Memory and per-cloud cost as a build grows: peak RSS of the driver and of a worker for ingest and render.

For each size N (default 1,000 / 5,000 / 20,000 clouds; ``--quick``: 200 / 1,000 / 2,000) a fresh work directory
is built from N procedural TO-Scene-style tabletop .npz files (20,000 points each), then ingested and rendered
with 2 worker processes, each stage in its own subprocess. Peak RSS is read as ``VmHWM`` from /proc: the driver's
own, and the largest of its worker processes' (polled while they run). ``ru_maxrss`` would be wrong here: a
spawned worker is fork+exec'd and inherits the driver's RSS at fork time as its high-water mark. Goal: flat within ±10% from the smallest size to
the largest. Also printed: ingest and render milliseconds per cloud (wall time x workers / clouds).

Usage: python benchmarks/scale.py [--quick] [--sizes 1000,5000] [--workers 2] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

STAGE = r"""
import json, os, sys, threading, time
from pathlib import Path


def hwm_mb(pid="self"):
    # VmHWM: peak RSS of the process's current image (reset by exec, unlike ru_maxrss, which a fork+exec'd
    # worker inherits from the parent's RSS at fork time)
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return 0.0


worker_peak = [0.0]


def watch():  # poll this process's children (the pool workers)
    me = str(os.getpid())
    while True:
        for d in Path("/proc").iterdir():
            if d.name.isdigit():
                try:
                    if (d / "stat").read_text().split(") ")[1].split()[1] == me:
                        worker_peak[0] = max(worker_peak[0], hwm_mb(d.name))
                except (OSError, IndexError):
                    pass
        time.sleep(0.2)


threading.Thread(target=watch, daemon=True).start()
from mov3d.config import load_recipe
from mov3d.executor import LocalExecutor
from mov3d.store import WorkDir
stage, work, src, workers = sys.argv[1], WorkDir(sys.argv[2]), sys.argv[3], int(sys.argv[4])
t = time.perf_counter()
if stage == "ingest":
    from mov3d.ingest import ingest
    r = load_recipe("3dmov", ["sources.toscene.variant='vanilla'"])
    s = ingest("toscene", work, r, root=src, executor=LocalExecutor(workers))
    n = s.clouds
else:
    from mov3d.render.stage import RenderSpec, run_render
    s = run_render(work, RenderSpec(), n_val=100, shard_size=500, executor=LocalExecutor(workers))
    n = s.clouds
dt = time.perf_counter() - t
print(json.dumps({"n": n, "seconds": dt, "driver_mb": hwm_mb(), "worker_mb": worker_peak[0]}))
"""


def write_sources(folder: Path, n: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        k = 20_000
        table = rng.uniform([-0.7, -0.4, 0.7], [0.7, 0.4, 0.75], (k // 2, 3))
        objs = rng.normal(0, 0.05, (k - k // 2, 3)) + np.r_[rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3), 0.85]
        xyz = np.concatenate([table, objs]).astype(np.float32)
        rgb = rng.integers(0, 256, (k, 3)).astype(np.uint8)
        np.savez(folder / f"scene_{i:06d}.npz", xyz=xyz, color=rgb)


def run_stage(stage: str, work: Path, src: Path, workers: int) -> dict:
    out = subprocess.run([sys.executable, "-c", STAGE, stage, str(work), str(src), str(workers)],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--sizes", default=None)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--keep", type=Path, default=None)
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")] if args.sizes else ([200, 1000, 2000] if args.quick else [1000, 5000, 20000])
    base = args.keep or Path(tempfile.mkdtemp(prefix="mov3d-scale-"))
    rows = []
    print(f"{'clouds':>7} {'ingest driver MB':>17} {'ingest worker MB':>17} {'render driver MB':>17} "
          f"{'render worker MB':>17} {'ingest ms/cloud':>16} {'render ms/cloud':>16}")
    for n in sizes:
        src, work = base / f"src-{n}", base / f"work-{n}"
        t = time.perf_counter()
        write_sources(src, n)
        ing = run_stage("ingest", work, src, args.workers)
        ren = run_stage("render", work, src, args.workers)
        row = {"clouds": n, "ingest": ing, "render": ren, "write_s": time.perf_counter() - t}
        rows.append(row)
        print(f"{n:>7} {ing['driver_mb']:>17.0f} {ing['worker_mb']:>17.0f} {ren['driver_mb']:>17.0f} "
              f"{ren['worker_mb']:>17.0f} {1000 * ing['seconds'] * args.workers / n:>16.1f} "
              f"{1000 * ren['seconds'] * args.workers / n:>16.1f}", flush=True)
        if args.keep is None:  # sources + store + shards of 20K clouds are ~13 GB: free them before the next size
            shutil.rmtree(src, ignore_errors=True)
            shutil.rmtree(work, ignore_errors=True)
    first, last = rows[0], rows[-1]
    for stage in ("ingest", "render"):
        for who in ("driver_mb", "worker_mb"):
            change = last[stage][who] / first[stage][who] - 1
            print(f"{stage} {who[:-3]}: {first[stage][who]:.0f} MB -> {last[stage][who]:.0f} MB ({100 * change:+.1f}%)")
    (base / "scale.json").write_text(json.dumps(rows, indent=1))
    print(f"(details: {base / 'scale.json'})")


if __name__ == "__main__":
    main()

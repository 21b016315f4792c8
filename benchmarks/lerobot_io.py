"""LeRobot datasets both ways, measured: what ``demos generate --as-lerobot`` adds to a generation (frames per
second of the dense export), what ``demos import DATASET`` reads (frames per second), the two layouts' sizes, and
the depth precision LeRobot's 12-bit quantisation keeps over the cameras' actual depth range.

In one process and on the same episodes: the simulator's expert demonstrations generated once without and once
with ``--as-lerobot`` (the difference is the export: every control step of every camera rendered, encoded as AV1
colour and lossless 12-bit HEVC depth); the dataset imported (one camera, frame 0 and the keyframes decoded);
sizes as ``du -b``; per camera the depth range of its valid pixels in the first frame and the
depth one code spans there (``DepthCoding.step_m``; a round trip loses half a code at most).

Usage: OMP_NUM_THREADS=1 python benchmarks/lerobot_io.py [--sim robosuite] [--task LiftBar] [--episodes 4]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def size_of(folder: Path) -> int:
    return sum(p.stat().st_size for p in Path(folder).rglob("*") if p.is_file())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sim", default="robosuite")
    ap.add_argument("--task", default="LiftBar")
    ap.add_argument("--episodes", type=int, default=4)
    a = ap.parse_args()

    from mov3d.demos.lerobot.importer import import_lerobot
    from mov3d.demos.lerobot.layout import DepthCoding
    from mov3d.demos.lerobot.reader import open_dataset
    from mov3d.sim.generate import generate_demos

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        generate_demos([a.task], a.episodes, tmp / "plain", seed=0, sim=a.sim)
        t1 = time.perf_counter()
        s = generate_demos([a.task], a.episodes, tmp / "D", seed=0, sim=a.sim, as_lerobot=tmp / "L")
        t2 = time.perf_counter()
        frames = s.lerobot_totals["frames"]
        imp = import_lerobot(tmp / "L", tmp / "B", a.task)
        t3 = time.perf_counter()
        info = json.loads((tmp / "L/meta/info.json").read_text())
        cams = [k for k, f in info["features"].items() if (f.get("info") or {}).get("is_depth_map")]
        export = (t2 - t1) - (t1 - t0)
        print(f"{a.sim} {a.task}, {a.episodes} episodes, {frames} frames, {len(cams)} RGB-D cameras at "
              f"{info['features'][cams[0]]['shape'][0]} px, fps {info['fps']}")
        print(f"generate alone {t1 - t0:.1f} s; with --as-lerobot {t2 - t1:.1f} s: the export {export:.1f} s, "
              f"{frames / export:.1f} frames/s ({frames * len(cams) / export:.1f} camera frames/s)")
        print(f"import (one camera, {imp.keyframes} keyframes + {imp.episodes} initial frames decoded): "
              f"{t3 - t2:.2f} s, {frames / (t3 - t2):.0f} frames/s")
        print(f"sizes: LeRobotDataset {size_of(tmp / 'L') / 1e6:.2f} MB (every step); episode layout "
              f"{size_of(tmp / 'D') / 1e6:.2f} MB (keyframes only); imported {size_of(tmp / 'B') / 1e6:.2f} MB")
        c = DepthCoding()
        src = open_dataset(tmp / "L")
        for k in cams:
            d = src.frames(src.episodes[0], k, [0])[0]
            lo, hi = float(d[d > 0].min()), float(d[d > 0].max())
            print(f"{k}: depth of the first frame's valid pixels {lo:.2f}..{hi:.2f} m ({(d > 0).mean():.0%} valid), "
                  f"one code {1000 * c.step_m(lo):.2f}..{1000 * c.step_m(hi):.2f} mm")


if __name__ == "__main__":
    main()

"""Render speed: mov3d's splatting vs the plain vectorised-numpy baseline, in one run; then the full stage.

1. Renderer: a 100,000-point coloured cloud (a noisy sphere surface), 5 views at 224², median ms per cloud
   for mov3d's ``render_views`` and, in the same process, two baselines at one pixel per point:
   - ``baseline``: the plain vectorised-numpy z-buffer (project, argsort by depth, keep the first point per
     pixel with np.unique) -- the ratio the docs quote, at radius 0 and at the default radius 1;
   - ``combined_key_baseline``, a stronger one: per view one integer sort of the combined key
     ``pixel << 48 | depth code << 32 | index`` and the heads of its runs (mov3d's algorithm without sharing
     a sort between mirror views or the axis-aligned column picks).
   Both baselines are also run on mov3d's own projection (``cameras.project``, each view on its own), and the
   benchmark asserts their radius-0 images and depth maps are identical to ``render_views``' (it stops with
   an AssertionError otherwise).
2. PNG encoding options for one RGB and one 16-bit depth view (what the stage uses is marked).
3. The render stage end to end (store read + sha check + 5 views + PNG encode + JSON + tar write) on
   ``--clouds`` such clouds, one worker, with a per-phase breakdown, and with ``--workers`` for scaling.

Usage: python benchmarks/render.py [--clouds 40] [--workers 2] [--repeat 20]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from mov3d.render import render_views
from mov3d.render.cameras import VIEW_ROTATIONS, Cube
from timing import median_ms  # benchmarks/timing.py (a script's folder is on sys.path)

VIEWS = ("top", "front", "back", "left", "right")


def baseline(xyz: np.ndarray, rgb: np.ndarray, views=VIEWS, size: int = 224):
    """Project, argsort by depth, keep the first point per pixel with np.unique."""
    cube = Cube.around(xyz)
    out = []
    for v in views:
        q = (xyz - cube.center) @ VIEW_ROTATIONS[v].T / cube.half
        col = np.clip(np.floor((q[:, 0] + 1) / 2 * size).astype(int), 0, size - 1)
        row = np.clip(np.floor((1 - q[:, 1]) / 2 * size).astype(int), 0, size - 1)
        d = (1 - q[:, 2]) / 2
        order = np.argsort(d)
        pix = (row * size + col)[order]
        _, first = np.unique(pix, return_index=True)
        win = order[first]
        img = np.zeros((size * size, 3), np.uint8)
        img[pix[first]] = rgb[win]
        dep = np.zeros(size * size, np.uint16)
        dep[pix[first]] = 1 + np.rint(d[win] * 65534)
        out.append((img.reshape(size, size, 3), dep.reshape(size, size)))
    return out


def _same_projection_views(xyz: np.ndarray, rgb: np.ndarray, winner, views=VIEWS, size: int = 224):
    """RGB and depth per view from mov3d's projection of each view on its own, the nearest point per pixel
    chosen by ``winner(pix, v) -> (pixels, winning point indices)``. Ties in depth code go to the lowest point
    index, in mirror views to the highest (mov3d's documented rule: docs/cameras.md), so the point order is
    reversed for those."""
    from mov3d.render.cameras import MIRRORS, normalise, project

    xyz = np.asarray(xyz, np.float32)
    xt = np.ascontiguousarray(xyz.T)
    cube = Cube.around(xt, 0.05)
    u = normalise(xt, cube, transposed=True)
    out = []
    for view in views:
        col, row, v, inside = project(None, view, cube, size, u)
        idx = np.arange(len(xyz)) if inside is None else np.flatnonzero(inside)
        if view in MIRRORS:
            idx = idx[::-1]
        pix = (row.astype(np.int64) * size + col)[idx]
        px, win = winner(pix, v[idx].astype(np.int64))
        win = idx[win]
        img = np.zeros((size * size, 3), np.uint8)
        img[px] = rgb[win]
        dep = np.zeros(size * size, np.uint16)
        dep[px] = v[win]
        out.append((img.reshape(size, size, 3), dep.reshape(size, size)))
    return out


def _argsort_unique(pix, v):
    order = np.argsort(v, kind="stable")  # nearest first; equal depth codes: lowest index first
    _, first = np.unique(pix[order], return_index=True)
    return pix[order][first], order[first]


def _combined_key(pix, v):
    keys = (pix.astype(np.uint64) << np.uint64(48)) | (v.astype(np.uint64) << np.uint64(32)) \
        | np.arange(len(pix), dtype=np.uint64)
    keys.sort()
    p = keys >> np.uint64(48)
    head = np.concatenate(([True], p[1:] != p[:-1]))
    return p[head].astype(np.int64), (keys[head] & np.uint64(0xFFFFFFFF)).astype(np.int64)


def combined_key_baseline(xyz: np.ndarray, rgb: np.ndarray, views=VIEWS, size: int = 224):
    """The stronger baseline: one combined-key integer sort per view (no sort shared between mirror views)."""
    return _same_projection_views(xyz, rgb, _combined_key, views, size)


def check_identical_at_radius_0(xyz: np.ndarray, rgb: np.ndarray) -> None:
    """Both baselines, on mov3d's projection, give render_views' radius-0 images and depths exactly."""
    ours = render_views(xyz, rgb, radius=0)
    for name, winner in (("baseline (argsort + unique)", _argsort_unique), ("combined-key baseline", _combined_key)):
        ref = _same_projection_views(xyz, rgb, winner)
        for i, v in enumerate(VIEWS):
            assert np.array_equal(ours.rgb[i], ref[i][0]), f"{name}: {v} RGB differs from render_views at radius 0"
            assert np.array_equal(ours.depth[i], ref[i][1]), f"{name}: {v} depth differs from render_views at radius 0"
    print("   identical at radius 0: render_views == baseline == combined-key baseline (RGB and depth, 5 views)")


def cloud(n: int = 100_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    p *= 1 + 0.02 * rng.normal(size=(n, 1))
    rgb = ((p * 0.5 + 0.5).clip(0, 1) * 255).astype(np.uint8)
    return p.astype(np.float32), rgb


def bench_renderer(repeat: int) -> None:
    xyz, rgb = cloud()
    print("1. renderer: 100,000 points, 5 views, 224 px (median of %d)" % repeat)
    check_identical_at_radius_0(xyz, rgb)
    base = median_ms(lambda: baseline(xyz, rgb), repeat)
    strong = median_ms(lambda: combined_key_baseline(xyz, rgb), repeat)
    for radius, label in ((0, "one pixel per point"), (1, "default radius 1")):
        ours = median_ms(lambda: render_views(xyz, rgb, radius=radius), repeat)
        print(f"   {label:<20} baseline {base:7.1f} ms   mov3d {ours:6.1f} ms   ratio {base / ours:.1f}x   "
              f"| combined-key baseline {strong:6.1f} ms   ratio {strong / ours:.1f}x")


def bench_png(repeat: int) -> None:
    import cv2

    xyz, rgb = cloud()
    out = render_views(xyz, rgb)
    img, dep = np.ascontiguousarray(out.rgb[1][..., ::-1]), out.depth[1]
    print("2. PNG encoding per view (opencv; stage uses level 1 + RLE + 'up' filter)")
    options = {
        "default (level 1)": [cv2.IMWRITE_PNG_COMPRESSION, 1],
        "level 1, RLE, filter up  <- stage": [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY,
                                              cv2.IMWRITE_PNG_STRATEGY_RLE, cv2.IMWRITE_PNG_FILTER,
                                              cv2.IMWRITE_PNG_FILTER_UP],
        "level 3": [cv2.IMWRITE_PNG_COMPRESSION, 3],
        "level 0 (stored)": [cv2.IMWRITE_PNG_COMPRESSION, 0],
    }
    for name, prm in options.items():
        t_rgb = median_ms(lambda: cv2.imencode(".png", img, prm), repeat)
        t_dep = median_ms(lambda: cv2.imencode(".png", dep, prm), repeat)
        b_rgb, b_dep = len(cv2.imencode(".png", img, prm)[1]), len(cv2.imencode(".png", dep, prm)[1])
        print(f"   {name:<34} rgb {t_rgb:5.2f} ms {b_rgb / 1024:6.1f} KiB   depth {t_dep:5.2f} ms {b_dep / 1024:6.1f} KiB")


def bench_stage(n_clouds: int, workers: int) -> None:
    from mov3d.executor import LocalExecutor
    from mov3d.render.stage import RenderSpec, _png, load_checked_cloud, run_render
    from mov3d.store import WorkDir
    from mov3d.store.clouds import cloud_relpath, write_cloud, Cloud
    from mov3d.store.manifest import CLOUDS_SCHEMA, write_manifest
    from mov3d.shards.writer import TarShardWriter

    with tempfile.TemporaryDirectory() as tmp:
        work = WorkDir(Path(tmp) / "work")
        rows = []
        for i in range(n_clouds):
            xyz, rgb = cloud(seed=i)
            sid = f"bench-{i:05d}"
            rel = cloud_relpath("objaverse", sid)
            sha = write_cloud(work.clouds / rel, Cloud(xyz, rgb))
            rows.append({"sample_id": sid, "source": "objaverse", "source_id": f"{sid}.glb", "group_id": sid,
                         "cloud_sha256": sha, "cloud_path": rel, "n_points": len(xyz)})
        write_manifest(work.clouds_manifest, rows, CLOUDS_SCHEMA)
        spec = RenderSpec()
        # per-phase breakdown, one process
        phases = {"store read + sha256": 0.0, "render 5 views": 0.0, "PNG encode (10 images)": 0.0, "JSON + tar write": 0.0}
        with TarShardWriter(Path(tmp) / "phase.tar") as w:
            for row in rows:
                t0 = time.perf_counter()
                c = load_checked_cloud(work.clouds, row)
                t1 = time.perf_counter()
                out = render_views(c.xyz, c.rgb, views=spec.views, size=spec.size, radius=spec.radius)
                t2 = time.perf_counter()
                pngs = [(_png(out.rgb[i], spec.png_level), _png(out.depth[i], spec.png_level)) for i in range(5)]
                t3 = time.perf_counter()
                import json

                w.add(f"{row['sample_id']}.json", json.dumps({"row": row, "views": out.cameras}).encode())
                for i, (a, b) in enumerate(pngs):
                    w.add(f"{row['sample_id']}.{spec.views[i]}.png", a)
                    w.add(f"{row['sample_id']}.{spec.views[i]}.depth.png", b)
                t4 = time.perf_counter()
                for k, dt in zip(phases, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                    phases[k] += dt
            w.close()
        total = sum(phases.values())
        print(f"3. render stage, {n_clouds} clouds of 100,000 points, one process: "
              f"{n_clouds / total:.1f} clouds/s/core ({1000 * total / n_clouds:.1f} ms per cloud)")
        for k, v in phases.items():
            print(f"   {k:<24} {1000 * v / n_clouds:6.2f} ms  ({100 * v / total:4.1f}%)")
        times = {}
        for wk in sorted({1, workers}):
            for p in work.shards.glob("*"):
                p.unlink()
            for p in (work.state / "render").glob("*") if (work.state / "render").exists() else []:
                p.unlink()
            t = time.perf_counter()
            run_render(work, spec, n_val=0, shard_size=max(1, n_clouds // (4 * wk)), executor=LocalExecutor(wk))
            times[wk] = time.perf_counter() - t
        for wk, t in times.items():
            print(f"   `run_render` with {wk} worker(s): {n_clouds / t:.1f} clouds/s "
                  f"(scaling {times[1] / t:.2f}x of 1 worker, {wk} cores)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clouds", type=int, default=40)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args()
    bench_renderer(args.repeat)
    bench_png(args.repeat)
    bench_stage(args.clouds, args.workers)


if __name__ == "__main__":
    main()

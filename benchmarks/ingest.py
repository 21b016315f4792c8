"""Ingest throughput per source on realistic sizes, one worker: clouds/s and inputs/s.

Inputs are written first (not timed), in the real formats:
- ScanNet: scans of 150,000 vertices / 300,000 faces (binary PLY, the size of a typical vh_clean_2) -> 4 clouds each
- TO-Scene: scenes of 80,000 points (.npz with labels)
- Objaverse: textured GLB icospheres (20,480 faces) sampled to 100,000 points

Usage: python benchmarks/ingest.py [--n 8] [--workers 1]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image
from plyfile import PlyData, PlyElement

from mov3d.config import load_recipe
from mov3d.ingest import ingest
from mov3d.store import WorkDir


def write_inputs(root: Path, n: int) -> None:
    rng = np.random.default_rng(0)
    for i in range(n):
        d = root / "scannet" / "scans" / f"scene{i:04d}_00"
        d.mkdir(parents=True)
        nv = 150_000
        v = np.empty(nv, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")])
        xyz = rng.uniform([0, 0, 0], [6, 5, 2.5], size=(nv, 3))
        v["x"], v["y"], v["z"] = xyz.T
        v["red"], v["green"], v["blue"], v["alpha"] = 100, 150, 200, 255
        f = np.empty(2 * nv, dtype=[("vertex_indices", "i4", (3,))])
        f["vertex_indices"] = rng.integers(0, nv, size=(2 * nv, 3))
        PlyData([PlyElement.describe(v, "vertex"), PlyElement.describe(f, "face", len_types={"vertex_indices": "u1"})],
                byte_order="<").write(str(d / f"{d.name}_vh_clean_2.ply"))
        (d / f"{d.name}.txt").write_text("axisAlignment = " + " ".join(map(str, np.eye(4).reshape(-1))) + "\n")
        (root / "toscene" / "TO_vanilla").mkdir(parents=True, exist_ok=True)
        np.savez(root / "toscene" / "TO_vanilla" / f"s{i:04d}.npz", xyz=rng.normal(size=(80_000, 3)).astype(np.float32),
                 color=rng.integers(0, 256, (80_000, 3)).astype(np.uint8), semantic_label=np.zeros(80_000, np.int32))
        m = trimesh.creation.icosphere(subdivisions=5, radius=1 + 0.01 * i)
        uv = np.column_stack([np.arctan2(m.vertices[:, 1], m.vertices[:, 0]) / (2 * np.pi) + 0.5, m.vertices[:, 2] * 0.5 + 0.5])
        tex = Image.fromarray(rng.integers(0, 256, (256, 256, 3)).astype(np.uint8))
        m.visual = trimesh.visual.TextureVisuals(uv=uv, material=trimesh.visual.material.PBRMaterial(baseColorTexture=tex))
        (root / "objaverse").mkdir(parents=True, exist_ok=True)
        (root / "objaverse" / f"o{i:04d}.glb").write_bytes(m.export(file_type="glb"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=8, help="inputs per source")
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        write_inputs(tmp / "src", args.n)
        recipe = load_recipe("3dmov")
        print(f"{'source':<10} {'inputs':>6} {'clouds':>6} {'seconds':>8} {'inputs/s':>9} {'clouds/s':>9}  (workers={args.workers})")
        for source in ("scannet", "toscene", "objaverse"):
            work = WorkDir(tmp / f"work-{source}")
            t0 = time.perf_counter()
            s = ingest(source, work, recipe, root=tmp / "src" / source, workers=args.workers)
            dt = time.perf_counter() - t0
            assert s.n_failures == 0, s.failures
            print(f"{source:<10} {s.processed:>6} {s.clouds:>6} {dt:>8.2f} {s.processed / dt:>9.2f} {s.clouds / dt:>9.2f}")


if __name__ == "__main__":
    main()

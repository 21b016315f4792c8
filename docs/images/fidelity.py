"""Before/after contact sheets of issue 14 (hole-free scenes, the right way up, true colours).

    python docs/images/fidelity.py [--before 9d36e3c] [--out docs/images]

Writes ``fidelity_room.png`` (one ScanNet-format room partition, five views: the mesh vertices as the cloud
before, faces sampled after, each view labelled with its hole fraction) and ``fidelity_formats.png`` (one
object written as GLB, glTF, OBJ, PLY and STL the way Blender exports them: front and top views before and
after). "Before" runs the ingest code of git revision ``--before`` (extracted with ``git archive`` into a
temporary folder, run in a subprocess); "after" runs this checkout's. Both are rendered by this checkout's
renderer at 224 px, radius 1; "after" with the recipe's density-following splats (``render.max_radius``).

``--holes`` instead prints the hole fractions per source, before and after, over the embedded demo's sources
(``mov3d ingest demo``'s files, n = 8: 8 objects, 8 tabletops, 4 ScanNet-format scans = 16 partitions):
median and max over samples of each sample's worst view.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

INGEST = r"""
import json, sys
from mov3d.config import load_recipe
from mov3d.ingest import ingest
from mov3d.store import WorkDir
source, root, work, sets = sys.argv[1], sys.argv[2], sys.argv[3], json.loads(sys.argv[4])
r = load_recipe("3dmov", sets)
s = ingest(source, WorkDir(work), r, root=root)
print(json.dumps({"clouds": s.clouds, "failures": s.n_failures}))
"""


def _checkout(rev: str, dest: Path) -> Path:
    """``git archive`` of ``rev``'s mov3d/, pipelines/ and manifests/ into ``dest`` (an importable tree)."""
    data = subprocess.run(["git", "-C", str(REPO), "archive", rev, "mov3d", "pipelines", "manifests"],
                          check=True, capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(data)) as tf:
        tf.extractall(dest, filter="data")
    for name in ("pipelines", "manifests"):  # the installed layout: mov3d.pipelines = pipelines/
        link = dest / "mov3d" / name
        if not link.exists():
            link.symlink_to(Path("..") / name)
    return dest


def _ingest(tree: Path, source: str, root: Path, work: Path, sets: list[str]) -> None:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    subprocess.run([sys.executable, "-c", INGEST, source, str(root), str(work), json.dumps(sets)], check=True,
                   env=env, cwd=str(tree), capture_output=True)


def write_room(folder: Path) -> Path:
    """The demo's ScanNet-format room (~122K vertices, ScanNet's density) as scans/scene0001_00/."""
    from mov3d.ingest.procedural import _room, _scan_bytes

    rng = np.random.default_rng([0, 3])
    room = _room(rng)
    ply, txt = _scan_bytes(room, rng)
    d = folder / "scans" / "scene0001_00"
    d.mkdir(parents=True, exist_ok=True)
    (d / "scene0001_00_vh_clean_2.ply").write_bytes(ply)
    (d / "scene0001_00.txt").write_bytes(txt)
    return folder


def _chair():
    """An asymmetric object (a chair: seat, back on one side, four legs), z-up, metres."""
    import trimesh

    parts = []
    for ext, c in (((0.5, 0.5, 0.06), (0, 0, 0.45)), ((0.5, 0.06, 0.5), (0, 0.22, 0.73))):
        b = trimesh.creation.box(extents=ext)
        b.apply_translation(c)
        parts.append(b)
    for sx in (-0.2, 0.2):
        for sy in (-0.2, 0.2):
            leg = trimesh.creation.box(extents=(0.05, 0.05, 0.42))
            leg.apply_translation((sx, sy, 0.21))
            parts.append(leg)
    return trimesh.util.concatenate(parts)


def write_formats(folder: Path) -> Path:
    """The chair as Blender exports it: glTF/GLB/OBJ y-up, PLY/STL z-up; colours as each format stores them."""
    import trimesh

    from mov3d.ingest.mesh import srgb_u8_to_linear

    folder.mkdir(parents=True, exist_ok=True)
    shown = np.array([200, 120, 60], np.uint8)  # the colour the object should display (sRGB)
    z_to_y = trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0])  # z-up -> y-up (glTF, OBJ)
    m = _chair()
    # GLB: a factor-only PBR material, linear as the glTF spec says
    g = m.copy()
    g.apply_transform(z_to_y)
    g.visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(
        baseColorFactor=np.append(srgb_u8_to_linear(shown), 1.0)))
    (folder / "chair.glb").write_bytes(g.export(file_type="glb"))
    # glTF: COLOR_0 vertex colours (linear)
    t = m.copy()
    t.apply_transform(z_to_y)
    lin = np.round(srgb_u8_to_linear(shown) * 255).astype(np.uint8)
    t.visual = trimesh.visual.ColorVisuals(t, vertex_colors=np.tile(np.append(lin, 255), (len(t.vertices), 1)))
    for name, data in trimesh.exchange.gltf.export_gltf(trimesh.Scene(t)).items():
        (folder / ("chair.gltf" if name == "model.gltf" else name)).write_bytes(data)
    # OBJ with UVs whose .mtl (and texture) did not come along
    o = m.copy()
    o.apply_transform(z_to_y)
    lines = ["mtllib chair_missing.mtl"] + [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in o.vertices]
    lines += [f"vt {u:.4f} {v:.4f}" for u, v in np.random.default_rng(0).uniform(0, 1, (len(o.vertices), 2))]
    lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in o.faces]
    (folder / "chair.obj").write_text("\n".join(lines) + "\n")
    # PLY: vertex colours (stored sRGB), z-up as Blender writes it
    p = m.copy()
    p.visual = trimesh.visual.ColorVisuals(p, vertex_colors=np.tile(np.append(shown, 255), (len(p.vertices), 1)))
    (folder / "chair.ply").write_bytes(p.export(file_type="ply"))
    # STL: no colour, z-up
    (folder / "chair.stl").write_bytes(m.export(file_type="stl"))
    return folder


def _views(work: Path, sample_filter=None, max_radius: int | None = None) -> dict:
    import pyarrow.parquet as pq

    from mov3d.render import render_views
    from mov3d.render.holes import hole_fractions
    from mov3d.store import read_cloud

    out = {}
    for row in pq.read_table(work / "manifests" / "clouds.parquet").to_pylist():
        if sample_filter and not sample_filter(row):
            continue
        c = read_cloud(work / "clouds" / row["cloud_path"])
        r = render_views(c.xyz, c.rgb, max_radius=max_radius)
        out[row["source_id"] if row["source"] == "objaverse" else row["sample_id"]] = (r, hole_fractions(r.depth), row)
    return out


def _sheet(cells: list[list[tuple[np.ndarray, str]]], row_labels: list[str], col_labels: list[str], path: Path) -> Path:
    from PIL import Image, ImageDraw

    S, lw, th = 224, 120, 18
    canvas = Image.new("RGB", (lw + S * len(col_labels), th + (S + th) * len(cells)), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    for j, c in enumerate(col_labels):
        draw.text((lw + j * S + 4, 3), c, fill=(0, 0, 0))
    for i, (row, label) in enumerate(zip(cells, row_labels)):
        y = th + i * (S + th)
        draw.text((4, y + S // 2 - 6), label, fill=(0, 0, 0))
        for j, (img, cap) in enumerate(row):
            canvas.paste(Image.fromarray(img), (lw + j * S, y))
            draw.text((lw + j * S + 4, y + S + 3), cap, fill=(0, 0, 0))
    path.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(path, optimize=True)
    return path


def _max_radius(label: str) -> int | None:
    """Before: every view at radius 1; after: the recipe's density-following splats (render.max_radius)."""
    from mov3d.config import load_recipe

    return None if label == "before" else int(load_recipe("3dmov")["render"]["max_radius"])


def holes_table(before_rev: str) -> None:
    from mov3d.ingest.procedural import PROCEDURAL_LICENSE, write_procedural_sources

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        old = _checkout(before_rev, tmp / "before-tree")
        roots = write_procedural_sources(tmp / "demo-sources", 8, 0)
        print(f"{'source':<10} {'samples':>7}  {'before median':>13} {'before max':>10}  {'after median':>12} {'after max':>9}")
        for source in ("scannet", "objaverse", "toscene"):
            res = {}
            for label, tree in (("before", old), ("after", REPO)):
                sets = ["sources.objaverse.points=40000", f"sources.{source}.license='{PROCEDURAL_LICENSE}'"]
                _ingest(tree, source, roots[source], tmp / f"{label}-{source}", sets)
                views = _views(tmp / f"{label}-{source}", max_radius=_max_radius(label))
                res[label] = np.array([max(h) for _, h, _ in views.values()])
            b, a = res["before"], res["after"]
            print(f"{source:<10} {len(a):>7}  {100 * np.median(b):>12.2f}% {100 * b.max():>9.2f}%  "
                  f"{100 * np.median(a):>11.2f}% {100 * a.max():>8.2f}%")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--before", default="9d36e3c", help="git revision whose ingest is 'before' (issue 14's base)")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "images")
    ap.add_argument("--holes", action="store_true", help="print hole fractions per source, before and after")
    args = ap.parse_args()
    if args.holes:
        holes_table(args.before)
        return
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        old = _checkout(args.before, tmp / "before-tree")
        room, objs = write_room(tmp / "room"), write_formats(tmp / "objs")
        runs = {}
        for label, tree in (("before", old), ("after", REPO)):
            _ingest(tree, "scannet", room, tmp / f"{label}-room", [])
            _ingest(tree, "objaverse", objs, tmp / f"{label}-objs", ["sources.objaverse.points=60000"])
            runs[label] = (_views(tmp / f"{label}-room", lambda r: r["partition"] == 0, _max_radius(label)),
                           _views(tmp / f"{label}-objs", max_radius=_max_radius(label)))
        views = ("top", "front", "back", "left", "right")
        cells, labels = [], []
        for label in ("before", "after"):
            (r, holes, row), = runs[label][0].values()
            cells.append([(r.rgb[i], f"holes {100 * holes[i]:.1f}%") for i in range(5)])
            labels.append(f"{label}\n{row['n_points']} pts")
        _sheet(cells, labels, list(views), args.out / "fidelity_room.png")
        cells, labels = [], []
        for name in ("chair.glb", "chair.gltf", "chair.obj", "chair.ply", "chair.stl"):
            row_cells = []
            for label in ("before", "after"):
                r, _, row = runs[label][1][name]
                cap = f"up {row['up_axis']}, {row['color_source']}, rgb {tuple(int(x) for x in np.median(read_rgb(r), 0))}"
                row_cells += [(r.rgb[1], cap), (r.rgb[0], "")]
            cells.append(row_cells)
            labels.append(name)
        _sheet(cells, labels, ["before: front", "before: top", "after: front", "after: top"],
               args.out / "fidelity_formats.png")
    print(f"wrote {args.out / 'fidelity_room.png'} and {args.out / 'fidelity_formats.png'}")


def read_rgb(r) -> np.ndarray:
    """Colours of the non-empty pixels of the front view."""
    return r.rgb[1][r.depth[1] > 0]


if __name__ == "__main__":
    main()

"""Pictures of a build, read from its shards (no re-rendering)."""

from __future__ import annotations

import json
import tarfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mov3d.shards.members import META, depth_member, rgb_member
from mov3d.shards.read import decode_depth, decode_rgb


def iter_shard_samples(tar_path: Path) -> Iterator[dict]:
    """Samples of one mov3d shard as {"json": dict, "<view>.png": bytes, "<view>.depth.png": bytes}."""
    sample: dict = {}
    key = None
    with tarfile.open(tar_path) as tf:
        for m in tf:
            if not m.isfile():
                continue
            k, _, ext = m.name.partition(".")
            if key is not None and k != key:
                yield sample
                sample = {}
            key = k
            data = tf.extractfile(m).read()
            sample[ext] = json.loads(data) if ext == META else data
    if sample:
        yield sample


def depth_to_gray(depth: np.ndarray) -> np.ndarray:
    """Near = bright, far = dark, empty = black (for looking at, not for computing)."""
    d = depth.astype(np.float64)
    out = np.where(depth > 0, 255.0 - 200.0 * (d - 1) / 65534.0, 0.0)
    return np.repeat(out.astype(np.uint8)[..., None], 3, axis=2)


def contact_sheet(shards: list[Path], out: Path, samples: int = 6, per_source: bool = True) -> Path:
    """A PNG grid: one row per sample (RGB views, then depth views), at most ``samples`` rows.

    With ``per_source``, rows are spread over the sources present (round robin) so every kind shows.
    """
    from PIL import Image, ImageDraw

    by_source: dict[str, list[np.ndarray]] = {}
    labels: dict[int, str] = {}
    for tar in sorted(shards):
        for s in iter_shard_samples(tar):
            meta = s[META]
            src = meta["manifest"]["source"] + (f"/{meta['manifest']['variant']}" if meta["manifest"].get("variant") else "")
            bucket = by_source.setdefault(src if per_source else "all", [])
            if len(bucket) >= samples:
                continue
            names = [v["name"] for v in meta["views"]]
            row = [decode_rgb(s[rgb_member(v)]) for v in names] + [depth_to_gray(decode_depth(s[depth_member(v)])) for v in names]
            bucket.append((np.concatenate(row, axis=1), f"{meta['sample_id']}  ({src})", names))
    rows, captions = [], []
    while len(rows) < samples and any(by_source.values()):
        for src in sorted(by_source):
            if by_source[src] and len(rows) < samples:
                img, cap, names = by_source[src].pop(0)
                rows.append(img)
                captions.append(cap)
    if not rows:
        raise ValueError("no samples in the shards")
    width = max(r.shape[1] for r in rows)
    band = 18
    canvas = Image.new("RGB", (width, sum(r.shape[0] + band for r in rows) + band), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    size = rows[0].shape[0]
    for i, name in enumerate(names + [f"{n} depth" for n in names]):
        draw.text((i * size + 4, 3), name, fill=(0, 0, 0))
    y = band
    for img, cap in zip(rows, captions):
        draw.text((4, y + 2), cap, fill=(0, 0, 0))
        canvas.paste(Image.fromarray(img), (0, y + band))
        y += img.shape[0] + band
    out.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(out)
    return out

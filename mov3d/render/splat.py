"""Orthographic z-buffer point splatting in vectorised numpy (headless, no GPU).

Per view: project every point to a pixel and a 16-bit depth code ``v`` (``cameras.project``), then keep,
per pixel, the nearest point. Every point gets one unique 64-bit key ``pixel << 48 | v << 32 | index``;
sorting the keys puts each pixel's points in one run, nearest first. The first key of a run is the pixel's
nearest point, with ties in quantised depth going to the lowest point index: deterministic, whatever order
the work happens in. (Sorting unique integers has one answer, whichever algorithm numpy picks.)

Why it is fast:

- one SIMD integer sort per view and one gather of the run heads: no argsort-then-gather by depth, no
  ``np.unique``, no ``np.minimum.at`` scatter;
- mirror views share that sort: back is front seen from the other side (same rows, mirrored columns,
  reversed depth), likewise right/left and bottom/top (``cameras.MIRRORS``). The mirror's nearest point is
  the *last* key of the same run (farthest for the primary; ties go to the highest index). Five views cost
  three sorts. A mirror view's depth code is ``65536 - v_primary`` and its column ``S - 1 - col_primary``:
  the same as projecting it on its own, except for points exactly on a pixel or quantisation boundary;
- the axis-aligned views' projections are column picks of the cube coordinates, computed once per cloud.

Splat radius r > 0: each point covers the (2r+1)×(2r+1) pixel square around its pixel, nearest point wins:
a min-filter of the per-pixel key image over that square, separable into rows then columns.
"""

from __future__ import annotations

import numpy as np

from mov3d.render.cameras import DEPTH_LEVELS, MIRRORS, Cube, normalise, project

_LOW32 = np.uint64(0xFFFFFFFF)
_LOW48 = np.uint64(0xFFFFFFFFFFFF)
_SHIFT = np.uint64(32)
_PIX_SHIFT = np.uint64(48)


def empty_key(n_points: int) -> np.uint64:
    """The key of an empty pixel: larger than any point's key (high part 2^16 > any depth code), with low
    bits ``n_points`` (the background row of the colour table) and high bits that cast to depth 0 as uint16.
    So ``key & 0xFFFFFFFF`` indexes colours + background and ``uint16(key >> 32)`` is the depth code, with no
    masking of empty pixels."""
    return np.uint64((0x10000 << 32) | n_points)


def _sorted_runs(view, cube, size, u, index):
    """The points of ``view`` as sorted 64-bit keys ``pixel << 48 | v << 32 | index``, and each pixel's run.

    Sorting unique integer keys (numpy's SIMD sort) puts every pixel's points together, nearest first:
    the run's first key is the pixel's nearest point (ties: lowest index), its last key the farthest
    (ties: highest index) — the nearest point of the mirror view.
    Returns (first keys, last keys, pixel per run), keys restricted to their low 48 bits (v << 32 | index).
    """
    col, row, v, inside = project(None, view, cube, size, u)
    row *= size
    row += col
    keys = row.astype(np.uint64)
    keys <<= _PIX_SHIFT
    keys |= v.astype(np.uint64) << _SHIFT
    keys |= index
    if inside is not None and not inside.all():
        keys = keys[inside]
    keys.sort()
    if len(keys) == 0:
        z = np.zeros(0, np.uint64)
        return z, z, np.zeros(0, np.int64)
    pix = keys >> _PIX_SHIFT
    change = np.flatnonzero(pix[1:] != pix[:-1])
    starts = np.concatenate(([0], change + 1))
    ends = np.concatenate((change, [len(keys) - 1]))
    return keys[starts] & _LOW48, keys[ends] & _LOW48, pix[starts].astype(np.int64)


def zbuffer_keys(xyz: np.ndarray | None, views: tuple[str, ...], cube: Cube, size: int,
                 u: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per view, the (S, S) image of the nearest point's key ``v << 32 | index`` at radius 0."""
    if size * size > 1 << 16:
        raise ValueError("the renderer packs pixel ids in 16 bits: size must be <= 256")
    u = normalise(xyz, cube) if u is None else u  # [3, N]
    n = u.shape[1]
    if n >= 1 << 32:
        raise ValueError("too many points for 32-bit point indices")
    index = np.arange(n, dtype=np.uint64)
    EMPTY = empty_key(n)
    wanted = set(views)
    out: dict[str, np.ndarray] = {}
    primaries = []
    for v in views:  # each primary once, in first-use order
        p = MIRRORS.get(v, v)
        if p not in primaries:
            primaries.append(p)
    for p in primaries:
        near, far, pix = _sorted_runs(p, cube, size, u, index)
        if p in wanted:
            img = np.full(size * size, EMPTY, np.uint64)
            img[pix] = near
            out[p] = img.reshape(size, size)
        for m, prim in MIRRORS.items():
            if prim != p or m not in wanted:
                continue
            img = np.full(size * size, EMPTY, np.uint64)
            v_m = np.uint64(DEPTH_LEVELS + 2) - (far >> _SHIFT)  # reversed depth code
            img[pix] = (v_m << _SHIFT) | (far & _LOW32)
            out[m] = img.reshape(size, size)[:, ::-1]
    return out


def min_filter_square(img: np.ndarray, r: int) -> np.ndarray:
    """Minimum over the (2r+1)² square around each pixel of a 2D image (pixels outside the image ignored).

    Separable: shifted minima along rows, then along columns, each in place on slices (no padding).
    """
    if r <= 0:
        return img
    out = img.copy()
    for k in range(1, r + 1):
        np.minimum(out[k:], img[:-k], out=out[k:])
        np.minimum(out[:-k], img[k:], out=out[:-k])
    rows = out.copy()
    for k in range(1, r + 1):
        np.minimum(out[:, k:], rows[:, :-k], out=out[:, k:])
        np.minimum(out[:, :-k], rows[:, k:], out=out[:, :-k])
    return out


def images_from_keys(keys: np.ndarray, rgb_ext: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """(RGB (S,S,3) uint8, depth (S,S) uint16) from a key image; ``rgb_ext`` = colours + background row."""
    k = min_filter_square(keys, radius)
    idx = (k & _LOW32).astype(np.intp)  # empty pixels index the background row
    depth = (k >> _SHIFT).astype(np.uint16)  # empty pixels: 0x10000 -> 0
    return np.take(rgb_ext, idx, axis=0), depth  # take: ~5x faster than rgb_ext[idx] here

"""Area-weighted samples on a triangle mesh with barycentric vertex colours (numpy only, deterministic).

For a mesh with vertices ``V`` (n, 3), triangles ``F`` (m, 3) and vertex colours ``C`` (n, 3):

1. triangle areas ``A_f = |(V1 - V0) x (V2 - V0)| / 2``; a triangle is drawn with probability ``A_f / sum A``
   (inverse CDF: ``searchsorted`` of uniform draws in the cumulative areas), so points are uniform per m²;
2. a uniform point in the triangle from two uniforms ``r1, r2``:
   ``b = (1 - sqrt(r1), sqrt(r1) (1 - r2), sqrt(r1) r2)``, ``p = b0 V0 + b1 V1 + b2 V2`` (Osada et al. 2002);
3. its colour ``b0 C0 + b1 C1 + b2 C2``, rounded to uint8.

All draws come from one ``numpy.random.Generator``: seeded by a stable id, the same mesh gives the same points.
"""

from __future__ import annotations

import numpy as np


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) float64 areas of the triangles ``faces`` (m, 3) of ``vertices`` (n, 3)."""
    v = np.asarray(vertices, np.float64)
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def sample_triangles(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray, n: int,
                     rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points uniform on the surface: (xyz (n, 3) float64, rgb (n, 3) uint8 interpolated colours).

    Raises ValueError when the mesh has no area (every triangle degenerate).
    """
    v = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    areas = triangle_areas(v, faces)
    areas[~np.isfinite(areas)] = 0.0
    cdf = np.cumsum(areas)
    if len(cdf) == 0 or cdf[-1] <= 0:
        raise ValueError("mesh has no surface area")
    pick = np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right")
    np.minimum(pick, len(faces) - 1, out=pick)
    tri = faces[pick]  # [n, 3]
    r1 = np.sqrt(rng.random(n))
    r2 = rng.random(n)
    bary = np.stack([1.0 - r1, r1 * (1.0 - r2), r1 * r2], axis=1)  # [n, 3]
    xyz = np.einsum("nk,nkd->nd", bary, v[tri])
    c = np.asarray(colors, np.float64)[:, :3]
    rgb = np.clip(np.round(np.einsum("nk,nkd->nd", bary, c[tri])), 0, 255).astype(np.uint8)
    return xyz, rgb

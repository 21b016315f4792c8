"""Area-weighted samples on a triangle mesh with barycentric vertex colours (numpy only, deterministic).

For a mesh with vertices ``V`` (n, 3), triangles ``F`` (m, 3) and vertex colours ``C`` (n, 3):

1. triangle areas ``A_f = |(V1 - V0) x (V2 - V0)| / 2``; a triangle is drawn with probability ``A_f / sum A``
   (inverse CDF: ``searchsorted`` of sorted uniform draws in the cumulative areas), so points are uniform per m²;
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
    a = v[faces[:, 0]]
    e1 = v[faces[:, 1]] - a  # [m, 3]
    e2 = v[faces[:, 2]] - a
    cx = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]  # the cross product by components (np.cross is ~3x slower)
    cy = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
    cz = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    return 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)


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
    u = rng.random(n)
    u.sort()  # sorted queries: a cache-friendly search and gathers in face order (partitioning re-sorts anyway)
    pick = np.searchsorted(cdf, u * cdf[-1], side="right")
    np.minimum(pick, len(faces) - 1, out=pick)
    tri = faces[pick]  # [n, 3]
    r1 = np.sqrt(rng.random(n))
    r2 = rng.random(n)
    b = (1.0 - r1, r1 * (1.0 - r2), r1 * r2)  # barycentric weights, each [n]
    c = np.asarray(colors, np.float64)[:, :3]
    xyz = np.zeros((n, 3))
    rgb = np.zeros((n, 3))
    for k in range(3):  # gathers of one corner at a time: no [n, 3, 3] temporaries
        xyz += b[k][:, None] * v[tri[:, k]]
        rgb += b[k][:, None] * c[tri[:, k]]
    return xyz, np.clip(np.round(rgb), 0, 255).astype(np.uint8)

"""The hole metric: how much of a view's object is background showing through gaps between splats.

Per view, with ``filled`` the non-empty pixels (depth code > 0):

    silhouette = close(filled, K)          # morphological closing: dilate, then erode, with kernel K
    holes      = silhouette & ~filled      # empty pixels inside the closed silhouette
    hole_fraction = |holes| / |silhouette| # 0 for an empty view

K (``HOLE_KERNEL``) is a 7 x 7 square: closing fills every gap narrower than 7 px (3 % of a 224-px view),
the size of the pepper a too-sparse cloud leaves between radius-1 splats, while real openings wider than
that (between table legs, a doorway) stay outside the silhouette and do not count. Pixels beyond the image
border count as empty, so a silhouette touching the border is not grown by it.
"""

from __future__ import annotations

import numpy as np

HOLE_KERNEL = 7  # side of the square structuring element, pixels


def closed_silhouette(filled: np.ndarray, kernel: int = HOLE_KERNEL) -> np.ndarray:
    """Morphological closing of a boolean (H, W) mask with a ``kernel`` x ``kernel`` square."""
    import cv2

    k = np.ones((kernel, kernel), np.uint8)
    m = np.ascontiguousarray(filled, dtype=np.uint8)
    pad = kernel  # zero border: the outside is empty
    big = cv2.copyMakeBorder(m, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    closed = cv2.morphologyEx(big, cv2.MORPH_CLOSE, k, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return closed[pad:-pad, pad:-pad].astype(bool)


def hole_fraction(depth: np.ndarray, kernel: int = HOLE_KERNEL) -> float:
    """Fraction of empty pixels inside the closed silhouette of one view (``depth`` (H, W), 0 = empty)."""
    filled = np.asarray(depth) > 0
    sil = closed_silhouette(filled, kernel) | filled
    n = int(sil.sum())
    return 0.0 if n == 0 else float((sil & ~filled).sum()) / n


def hole_fractions(depths: np.ndarray, kernel: int = HOLE_KERNEL) -> list[float]:
    """``hole_fraction`` of each view of a (V, H, W) depth stack."""
    return [hole_fraction(d, kernel) for d in depths]

"""Decoders for mov3d shard members (usable as webdataset handlers).

webdataset chooses a decoder by a member's *last* extension, so ``.top.depth.png`` would go through the
same 8-bit "rgb" image handler as ``.top.png`` and lose its 16 bits. Put the depth handler first::

    ds = wds.WebDataset(urls).decode(wds.handle_extension("depth.png", decode_depth), "rgb8")
"""

from __future__ import annotations

import io

import numpy as np


def decode_depth(data: bytes) -> np.ndarray:
    """16-bit depth PNG -> (S, S) uint16, bit-exact (0 = empty)."""
    from PIL import Image

    with Image.open(io.BytesIO(data)) as im:
        arr = np.asarray(im)
    if arr.dtype != np.uint16:
        arr = arr.astype(np.uint16)
    return arr


def decode_rgb(data: bytes) -> np.ndarray:
    """RGB PNG -> (S, S, 3) uint8 (cv2 when installed: several times faster than PIL)."""
    try:
        import cv2

        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        return img[..., ::-1].copy()
    except ImportError:  # pragma: no cover - cv2 is a dependency
        from PIL import Image

        with Image.open(io.BytesIO(data)) as im:
            return np.asarray(im.convert("RGB"))

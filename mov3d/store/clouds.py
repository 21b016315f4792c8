"""One coloured point cloud per file, readable with numpy alone: ``np.load(path)``.

A cloud file is a standard ``.npz`` (a ZIP of ``.npy`` arrays) with

- ``xyz``  float32 (N, 3)  world coordinates, z up (docs/cameras.md)
- ``rgb``  uint8   (N, 3)
- ``semantic``, ``instance``  int32 (N,)  optional per-point labels (TO-Scene)

``np.savez`` stamps each member with the current time, so two identical clouds would differ in bytes.
:func:`write_cloud` writes the same ZIP layout with a fixed timestamp and no compression, so the same
arrays always give the same bytes (and the same ``cloud_sha256``), and it writes atomically.
"""

from __future__ import annotations

import hashlib
import io
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mov3d.store.atomic import atomic_write_bytes

_FIXED_ZIP_TIME = (1980, 1, 1, 0, 0, 0)
_LABEL_KEYS = ("semantic", "instance")


@dataclass
class Cloud:
    """A coloured point cloud in memory. ``labels`` maps a label name to an int32 (N,) array."""

    xyz: np.ndarray  # [N, 3] float32
    rgb: np.ndarray  # [N, 3] uint8
    labels: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.xyz = np.ascontiguousarray(self.xyz, dtype=np.float32).reshape(-1, 3)
        self.rgb = np.ascontiguousarray(self.rgb, dtype=np.uint8).reshape(-1, 3)
        if len(self.xyz) != len(self.rgb):
            raise ValueError(f"xyz has {len(self.xyz)} points but rgb has {len(self.rgb)}")
        for k, v in list(self.labels.items()):
            if k not in _LABEL_KEYS:
                raise ValueError(f"unknown label array {k!r}; expected one of {_LABEL_KEYS}")
            self.labels[k] = np.ascontiguousarray(v, dtype=np.int32).reshape(-1)
            if len(self.labels[k]) != len(self.xyz):
                raise ValueError(f"label {k!r} has {len(self.labels[k])} entries for {len(self.xyz)} points")

    def __len__(self) -> int:
        return len(self.xyz)

    def subset(self, idx: np.ndarray) -> "Cloud":
        return Cloud(self.xyz[idx], self.rgb[idx], {k: v[idx] for k, v in self.labels.items()})

    @property
    def bbox(self) -> tuple[np.ndarray, np.ndarray]:
        return self.xyz.min(axis=0), self.xyz.max(axis=0)


def cloud_bytes(cloud: Cloud) -> bytes:
    """The deterministic ``.npz`` encoding of ``cloud`` (fixed member order, timestamps, no compression)."""
    arrays = [("xyz", cloud.xyz), ("rgb", cloud.rgb)]
    arrays += [(k, cloud.labels[k]) for k in _LABEL_KEYS if k in cloud.labels]
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name, arr in arrays:
            info = zipfile.ZipInfo(name + ".npy", date_time=_FIXED_ZIP_TIME)
            info.external_attr = 0o644 << 16
            member = io.BytesIO()
            np.lib.format.write_array(member, arr, allow_pickle=False)
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def write_cloud(path: str | os.PathLike, cloud: Cloud) -> str:
    """Atomically write ``cloud`` to ``path``; returns the sha256 of the bytes written."""
    data = cloud_bytes(cloud)
    atomic_write_bytes(path, data)
    return hashlib.sha256(data).hexdigest()


def read_cloud(path) -> Cloud:
    """Read a cloud file (a path or a binary file object; never with pickles allowed)."""
    with np.load(Path(path) if isinstance(path, (str, os.PathLike)) else path, allow_pickle=False) as z:
        labels = {k: z[k] for k in _LABEL_KEYS if k in z.files}
        return Cloud(z["xyz"], z["rgb"], labels)


def cloud_relpath(source: str, sample_id: str) -> str:
    """Relative path of a cloud inside ``WORK/clouds``: a 2-hex fan-out keeps folders small at 200K clouds."""
    fan = hashlib.sha1(sample_id.encode("ascii")).hexdigest()[:2]
    return f"{source}/{fan}/{sample_id}.npz"

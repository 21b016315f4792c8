"""Pieces every source shares: tasks, ids, hashing, down-sampling, failure rows."""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mov3d import SCHEMA_VERSION
from mov3d.errors import InputError
from mov3d.store.clouds import Cloud, cloud_relpath, write_cloud
from mov3d.store.hashing import json_hash

#: Bump when ingest code changes what it writes for the same inputs and parameters (forces re-ingest).
INGEST_CODE_VERSION = 2

_SAFE_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


@dataclass(frozen=True)
class Task:
    """One input to process, as sent to a worker (picklable, small)."""

    source: str
    root: str
    relpath: str  # posix, relative to root
    fingerprint: str
    params: dict
    params_hash: str
    clouds_dir: str

    @property
    def path(self) -> Path:
        return Path(self.root) / self.relpath


def params_hash(source: str, params: dict) -> str:
    """Hash of everything that determines a source's output (parameters + ingest code version).

    Keys starting with ``_`` are run-time plumbing (e.g. the path of an index inside the work directory)
    and do not count: the same data and settings give the same hash in any work directory.
    """
    kept = {k: v for k, v in params.items() if not k.startswith("_")}
    doc = {"source": source, "params": kept, "code": INGEST_CODE_VERSION, "schema": SCHEMA_VERSION}
    return json_hash(doc)


def fingerprint(*paths: str | os.PathLike) -> str:
    """Sizes and mtimes of the files an input consists of (missing files count as absent)."""
    parts = []
    for p in paths:
        try:
            st = os.stat(p)
            parts.append(f"{st.st_size}:{st.st_mtime_ns}")
        except FileNotFoundError:
            parts.append("-")
    return "|".join(parts)


def safe_id_part(text: str, fallback_from: str) -> str:
    """``text`` if it is already a safe id fragment (ASCII letters, digits, ``_-``), else a hash of
    ``fallback_from``. Sample ids are therefore never built from non-ASCII or dotted file names."""
    if _SAFE_ID.match(text):
        return text
    return hashlib.sha256(fallback_from.encode("utf-8")).hexdigest()[:20]


def derive_seed(*parts: str) -> int:
    """A 63-bit RNG seed from strings (sample id, parameter hash): same inputs, same random choices."""
    return int.from_bytes(hashlib.sha256("\x1f".join(parts).encode()).digest()[:8], "little") >> 1


def iter_files(root: Path, suffixes: tuple[str, ...] | None = None) -> Iterator[Path]:
    """Files under ``root`` in a deterministic (sorted) order, skipping hidden and temporary files."""
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for name in sorted(filenames):
            if name.startswith("."):
                continue
            if suffixes is None or name.lower().endswith(suffixes):
                yield Path(dirpath) / name


def drop_nonfinite(xyz: np.ndarray, *others: np.ndarray) -> tuple[np.ndarray, list[np.ndarray], int]:
    """Remove points with NaN/Inf coordinates; returns (xyz, others, how many were dropped)."""
    ok = np.isfinite(xyz).all(axis=1)
    n_bad = int((~ok).sum())
    if n_bad == 0:
        return xyz, list(others), 0
    return xyz[ok], [o[ok] for o in others], n_bad


def downsample_indices(n: int, max_points: int, seed: int) -> np.ndarray | None:
    """Sorted indices of a uniform random subset of ``max_points`` out of ``n`` (None: keep all)."""
    if max_points <= 0 or n <= max_points:
        return None
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n, size=max_points, replace=False))


def finish_cloud(task: Task, sample_id: str, cloud: Cloud, row: dict) -> dict:
    """Write ``cloud`` into the store and complete its manifest row."""
    if len(cloud) == 0:
        raise InputError("empty", "no points left to store")
    rel = cloud_relpath(task.source, sample_id)
    sha = write_cloud(Path(task.clouds_dir) / rel, cloud)
    lo, hi = cloud.bbox
    base = {
        "sample_id": sample_id,
        "source": task.source,
        "source_id": task.relpath,
        "partition": 0,
        "n_partitions": 1,
        "license": task.params.get("license") or "unknown",
        "cloud_sha256": sha,
        "cloud_path": rel,
        "n_points": len(cloud),
        "n_dropped": 0,
        "bbox_min": [float(v) for v in lo],
        "bbox_max": [float(v) for v in hi],
        "axis_aligned": None,
        "synthetic": bool(task.params.get("synthetic", False)),
        "warnings": "",
        "params_hash": task.params_hash,
    }
    base.update(row)
    base["sample_id"] = sample_id
    return base


def split_warnings(text: str | None) -> list[tuple[str, str]]:
    """A manifest ``warnings`` cell (``'; '``-joined ``kind: message`` entries) -> [(kind, message)].

    Kinds are snake_case words (``no_alignment``, ``nonfinite_dropped``, ``missing_mtl``, ``no_labels``,
    ``no_faces``); an entry without one (written by older code) is of kind ``other``."""
    out = []
    for entry in (text or "").split("; "):
        entry = entry.strip()
        if not entry:
            continue
        kind, sep, message = entry.partition(": ")
        if sep and re.fullmatch(r"[a-z][a-z0-9_]*", kind):
            out.append((kind, message))
        else:
            out.append(("other", entry))
    return out


def failure(task: Task, error_type: str, message: str, stage: str = "ingest") -> dict:
    return {"path": task.relpath, "source": task.source, "stage": stage, "error_type": error_type,
            "message": message}


Z_UP_FROM = {
    # rotation taking the named up axis to +z (right-handed): y-up -> z-up is +90 deg about x
    "z": np.eye(3, dtype=np.float64),
    "y": np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=np.float64),
    "x": np.array([[0, 0, -1], [0, 1, 0], [1, 0, 0]], dtype=np.float64),
}


def to_z_up(xyz: np.ndarray, up_axis: str) -> np.ndarray:
    """Rotate coordinates whose up axis is ``up_axis`` (x, y or z) into mov3d's z-up world frame."""
    if up_axis not in Z_UP_FROM:
        raise ValueError(f"up axis must be x, y or z, not {up_axis!r}")
    if up_axis == "z":
        return xyz.astype(np.float32, copy=False)
    return (xyz.astype(np.float64) @ Z_UP_FROM[up_axis].T).astype(np.float32)


def read_ply(path: str | os.PathLike):
    """A PLY file through plyfile (``plyfile.PlyData``), ScanNet's meshes and Objaverse's PLYs alike. plyfile reads
    list properties one by one unless told their length: all-triangle faces read ~60x faster when it is."""
    from plyfile import PlyData

    try:
        return PlyData.read(str(path), known_list_len={"face": {"vertex_indices": 3}})
    except Exception:  # not all-triangle faces (or a damaged file): the general path decides
        return PlyData.read(str(path))

"""TO-Scene tabletop scenes (``.npz``) -> clouds, one per scene, with its variant recorded.

Key names differ between TO-Scene releases, so they are looked up from a list of aliases and a missing
key is a clear failure naming the keys the file does have. Arrays are loaded with ``allow_pickle=False``:
an object array is refused, never unpickled. Colours may be uint8 0..255 or float 0..1 / 0..255.
Points with NaN/Inf coordinates are dropped and counted (``n_dropped``).

Variant: ``vanilla`` or ``crowd`` from ``--variant``, or with ``auto`` from the path (a folder or file
name containing "vanilla" or "crowd", case-insensitive; e.g. ``TO_Vanilla/``, ``TO-crowd/``).
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mov3d.errors import InputError, Mov3dError
from mov3d.ingest.common import (
    Task,
    derive_seed,
    downsample_indices,
    drop_nonfinite,
    finish_cloud,
    fingerprint,
    iter_files,
    safe_id_part,
)
from mov3d.ingest.state import ItemResult
from mov3d.store.clouds import Cloud
from mov3d.store.hashing import sha256_file

NAME = "toscene"
VARIANTS = ("vanilla", "crowd")

XYZ_KEYS = ("xyz", "coord", "coords", "points", "point", "pos", "vertices")
RGB_KEYS = ("color", "colors", "rgb", "colour", "colours")
SEMANTIC_KEYS = ("semantic_label", "semantic_labels", "sem_label", "sem_labels", "semantic", "label", "labels")
INSTANCE_KEYS = ("instance_label", "instance_labels", "ins_label", "ins_labels", "instance")
BOX_KEYS = ("bbox", "bboxes", "boxes", "box", "instance_bboxes")


def discover(root: Path, params: dict) -> Iterator[tuple[str, str]]:
    for p in iter_files(root, (".npz",)):
        yield p.relative_to(root).as_posix(), fingerprint(p)


def variant_of(relpath: str, requested: str, root_name: str = "") -> str:
    """``vanilla``/``crowd``: the requested one, else from the path under the root, else from the root's name."""
    if requested in VARIANTS:
        return requested
    for where in (relpath, root_name):
        found = [v for v in VARIANTS if v in where.lower()]
        if len(found) == 1:
            return found[0]
    raise InputError("unknown_variant",
                     "cannot tell vanilla from crowd from the path; pass --variant vanilla|crowd")


def preflight(root: Path, params: dict) -> None:
    """With ``--variant auto``, every file's variant must follow from its path: otherwise one error names how
    many files (and one of them) before any work, instead of one ``unknown_variant`` row per file."""
    if params.get("variant", "auto") in VARIANTS:
        return
    n, unknown = 0, []
    for p in iter_files(root, (".npz",)):
        n += 1
        rel = p.relative_to(root).as_posix()
        try:
            variant_of(rel, "auto", root.name)
        except InputError:
            unknown.append(rel)
    if unknown:
        raise Mov3dError(f"{len(unknown)} of {n} TO-Scene files under {root} (e.g. {unknown[0]}) are in no folder "
                         f"named vanilla or crowd, so their variant is unknown: pass --variant vanilla or --variant "
                         f"crowd, or ingest each variant's folder on its own")


def _pick(files: list[str], aliases: tuple[str, ...]) -> str | None:
    lower = {f.lower(): f for f in files}
    return next((lower[a] for a in aliases if a in lower), None)


def _load(z, key: str) -> np.ndarray:
    try:
        return z[key]
    except ValueError as e:  # "Object arrays cannot be loaded when allow_pickle=False"
        raise InputError("pickle_refused", f"array {key!r} is a pickled object array; refused ({e})") from None


def read_toscene_npz(path: Path) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray], dict]:
    """(xyz float64 (N,3), rgb uint8 (N,3), labels, info) from a TO-Scene .npz."""
    if path.stat().st_size == 0:
        raise InputError("parse_error", "zero-byte .npz file")
    try:
        z = np.load(path, allow_pickle=False)
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
        raise InputError("parse_error", f"not a readable .npz: {type(e).__name__}: {e}") from None
    with z:
        files = list(z.files)
        xkey = _pick(files, XYZ_KEYS)
        if xkey is None:
            raise InputError("missing_key", f"no coordinate array (looked for {', '.join(XYZ_KEYS)}); "
                                            f"file has {', '.join(files) or 'nothing'}")
        arr = _load(z, xkey)
        if arr.ndim != 2 or arr.shape[1] < 3 or not np.issubdtype(arr.dtype, np.number):
            raise InputError("bad_shape", f"{xkey!r} has shape {arr.shape} and dtype {arr.dtype}; expected (N, 3+)")
        xyz = arr[:, :3].astype(np.float64)
        ckey = _pick(files, RGB_KEYS)
        info = {"xyz_key": xkey}
        if ckey is not None:
            col = _load(z, ckey)
            info["color_key"] = ckey
        elif arr.shape[1] >= 6:  # packed (N, 6+) xyzrgb
            col = arr[:, 3:6]
            info["color_key"] = f"{xkey}[:, 3:6]"
        else:
            raise InputError("missing_key", f"no colour array (looked for {', '.join(RGB_KEYS)}); "
                                            f"file has {', '.join(files)}")
        if col.ndim != 2 or col.shape[0] != len(xyz) or col.shape[1] < 3:
            raise InputError("bad_shape", f"colours have shape {col.shape} for {len(xyz)} points")
        rgb = _to_uint8(col[:, :3])
        labels = {}
        for name, aliases in (("semantic", SEMANTIC_KEYS), ("instance", INSTANCE_KEYS)):
            k = _pick(files, aliases)
            if k is None:
                continue
            lab = _load(z, k).reshape(-1)
            if len(lab) != len(xyz):
                raise InputError("bad_shape", f"{k!r} has {len(lab)} labels for {len(xyz)} points")
            labels[name] = lab.astype(np.int32)
        bkey = _pick(files, BOX_KEYS)
        if bkey is not None:
            info["n_boxes"] = int(_load(z, bkey).shape[0])
    return xyz, rgb, labels, info


def _to_uint8(col: np.ndarray) -> np.ndarray:
    if col.dtype == np.uint8:
        return col
    c = col.astype(np.float64)
    c = np.nan_to_num(c, nan=0.0, posinf=255.0, neginf=0.0)
    if c.size and c.max() <= 1.0:
        c = c * 255.0
    return np.clip(np.round(c), 0, 255).astype(np.uint8)


def process(task: Task) -> ItemResult:
    variant = variant_of(task.relpath, task.params.get("variant", "auto"), Path(task.root).name)
    xyz, rgb, labels, info = read_toscene_npz(task.path)
    src_sha = sha256_file(task.path)
    names = list(labels)
    xyz, kept, n_bad = drop_nonfinite(xyz, rgb, *[labels[k] for k in names])
    rgb, labels = kept[0], dict(zip(names, kept[1:]))
    # the stem alone may repeat across folders (train/ and test/): a short hash of the path keeps ids unique
    tag = hashlib.sha1(task.relpath.encode("utf-8")).hexdigest()[:8]
    sample_id = f"toscene-{variant}-{safe_id_part(task.path.stem[:40], task.relpath)}-{tag}"
    cloud = Cloud(xyz, rgb, labels)
    n_src = len(cloud)
    sub = downsample_indices(n_src, int(task.params.get("max_points", 0)), derive_seed(sample_id, task.params_hash))
    if sub is not None:
        cloud = cloud.subset(sub)
    warnings = [f"nonfinite_dropped: {n_bad} non-finite points dropped"] if n_bad else []
    if not labels:
        warnings.append("no_labels: no semantic or instance labels (test split?)")
    row = finish_cloud(task, sample_id, cloud, {
        "group_id": sample_id,
        "variant": variant,
        "src_sha256": src_sha,
        "file_type": "npz",
        "n_source_points": n_src,
        "n_dropped": n_bad,
        "up_axis": "z",
        "color_source": "file",
        "metadata": json.dumps(info, sort_keys=True),
        "warnings": "; ".join(warnings),
    })
    return ItemResult(NAME, task.relpath, task.fingerprint, task.params_hash, src_sha, rows=[row])

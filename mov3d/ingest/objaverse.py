"""Objaverse-XL objects from a local folder -> sampled coloured clouds (one per distinct file content).

- Inputs: every file under ROOT except sidecars (textures, ``.mtl``, ``.bin``, annotation tables, text).
  Formats trimesh reads (``glb gltf obj stl ply off``) are sampled; everything else (fbx, blend, abc,
  usdz, dae, Draco- or meshopt-compressed glTF, ...) is a failure of type ``unsupported`` naming the format.
- Identity: ``sample_id = objaverse-<first 24 hex of the file's sha256>``: the same content under two names
  is ingested once (the copy with the smallest path is the one the manifest lists; the others count as
  duplicates).
- Sampling: ``points`` points, area-weighted over the flattened scene, colour from texture, vertex
  colours, face colours or material colour (``mesh.py``). Point-cloud PLYs are down-sampled straight from a
  memory map, never loaded whole.
- Up axis: as Objaverse-XL's own renderer imports the file (Blender's importers at their defaults): glTF/GLB
  y-up (the glTF spec; the importer converts), OBJ y-up (imported with forward -Z, up Y), PLY and STL z-up
  (imported as they are); the ``up_axis`` table in the recipe. An annotations ``up_axis`` column overrides it
  per file; ``--up-axis`` forces one for every file. Converted to z-up and recorded (``resolve_up_axis``).
- Colour: sRGB; glTF factors and COLOR_0 are linear and converted (``mesh.py``).
- Annotations (optional Parquet/JSON with fileIdentifier, source, license, fileType, sha256, metadata):
  indexed once into SQLite so every worker can look a file up by relative path (``path``/``local_path``
  column), by sha256, or by file stem vs. the last part of fileIdentifier. A file whose sha256 disagrees
  with the annotation it was matched to by path or name is a ``sha256_mismatch`` failure.
- ``licenses``: when non-empty, only files whose licence is listed are ingested; the rest are counted as
  filtered out (not failures).
"""

from __future__ import annotations

import json
import sqlite3
import struct
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mov3d.errors import InputError, Mov3dError
from mov3d.ingest.common import Task, derive_seed, drop_nonfinite, finish_cloud, fingerprint, iter_files, read_ply, to_z_up
from mov3d.ingest.state import ItemResult
from mov3d.store.clouds import Cloud
from mov3d.store.hashing import sha256_file

NAME = "objaverse"

SUPPORTED = ("glb", "gltf", "obj", "stl", "ply", "off")
SIDECARS = {
    "mtl", "bin", "png", "jpg", "jpeg", "bmp", "tga", "tif", "tiff", "webp", "gif", "ktx2", "dds", "exr",
    "hdr", "json", "parquet", "csv", "txt", "md", "sqlite",
}
_UNSUPPORTED_EXTENSIONS = ("KHR_draco_mesh_compression", "EXT_meshopt_compression", "KHR_meshopt_compression")
ANNOTATION_COLUMNS = ("fileIdentifier", "source", "license", "fileType", "sha256", "metadata", "up_axis")
LINEAR_COLOUR_FORMATS = ("glb", "gltf")  # baseColorFactor and COLOR_0 are linear light by the glTF spec
UP_AXES = ("x", "y", "z")


def resolve_up_axis(ftype: str, params: dict, annotation: dict | None) -> str:
    """The up axis a file is read with: ``--up-axis`` (``up_axis_override``) forces every file; else the
    annotation's ``up_axis`` column for this file; else the recipe's per-format default
    (``[sources.objaverse.up_axis]``, Blender's importer defaults), else y."""
    forced = params.get("up_axis_override")
    if forced:
        return forced
    ann = str((annotation or {}).get("up_axis") or "").strip().lower()
    if ann:
        if ann not in UP_AXES:
            raise InputError("bad_annotation", f"annotation up_axis {ann!r} is not x, y or z")
        return ann
    return params.get("up_axis", {}).get(ftype, "y")


def file_type(path: Path) -> str:
    return path.suffix.lower().lstrip(".")


def discover(root: Path, params: dict) -> Iterator[tuple[str, str]]:
    for p in iter_files(root):
        if file_type(p) in SIDECARS or p.name.lower().startswith(("license", "readme")):
            continue
        yield p.relative_to(root).as_posix(), fingerprint(p)


# ---------------------------------------------------------------------------------------------- annotations


def _identifier_stem(file_identifier: str) -> str:
    last = file_identifier.split("?")[0].rstrip("/").rsplit("/", 1)[-1]
    return last.rsplit(".", 1)[0] if "." in last else last


def _annotation_records(path: Path) -> Iterator[dict]:
    if path.suffix.lower() == ".parquet":
        import pyarrow.parquet as pq

        pf = pq.ParquetFile(path)
        for batch in pf.iter_batches(batch_size=65536):
            yield from batch.to_pylist()
    elif path.suffix.lower() == ".json":
        doc = json.loads(path.read_text())
        if isinstance(doc, dict):  # Objaverse 1.0 style {uid: {...}}
            for uid, rec in doc.items():
                rec = dict(rec)
                rec.setdefault("fileIdentifier", uid)
                yield rec
        else:
            yield from doc
    else:
        raise Mov3dError(f"annotations must be .parquet or .json, not {path.name}")


def build_annotation_index(annotations: Path, index_path: Path) -> Path:
    """Index an annotations file into SQLite (once per file content) for lookups from workers."""
    if index_path.exists():
        return index_path
    index_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = index_path.with_name(".tmp-" + index_path.name)
    tmp.unlink(missing_ok=True)
    db = sqlite3.connect(str(tmp))
    db.execute("CREATE TABLE ann (n INTEGER PRIMARY KEY, path TEXT, stem TEXT, sha256 TEXT, rec TEXT)")
    rows = []
    for n, rec in enumerate(_annotation_records(annotations)):
        rec = {k: rec.get(k) for k in (*ANNOTATION_COLUMNS, "path", "local_path") if rec.get(k) is not None}
        if "metadata" in rec and not isinstance(rec["metadata"], str):
            rec["metadata"] = json.dumps(rec["metadata"], sort_keys=True, default=str)
        local = rec.get("local_path") or rec.get("path")
        stem = _identifier_stem(str(rec["fileIdentifier"])) if rec.get("fileIdentifier") else None
        sha = str(rec["sha256"]).lower() if rec.get("sha256") else None
        rows.append((n, local, stem, sha, json.dumps(rec, sort_keys=True, default=str)))
        if len(rows) >= 10000:
            db.executemany("INSERT INTO ann VALUES (?,?,?,?,?)", rows)
            rows = []
    db.executemany("INSERT INTO ann VALUES (?,?,?,?,?)", rows)
    for col in ("path", "stem", "sha256"):
        db.execute(f"CREATE INDEX ann_{col} ON ann ({col})")
    db.commit()
    db.close()
    tmp.replace(index_path)
    return index_path


def _lookup(index: str, relpath: str, stem: str, sha: str) -> tuple[dict | None, str]:
    """(annotation, how it matched): by path, then sha256, then a unique stem match."""
    db = sqlite3.connect(f"file:{index}?mode=ro", uri=True)
    try:
        for how, q, arg in (("path", "SELECT rec FROM ann WHERE path=? ORDER BY n", relpath),
                            ("sha256", "SELECT rec FROM ann WHERE sha256=? ORDER BY n", sha),
                            ("stem", "SELECT rec FROM ann WHERE stem=? ORDER BY n", stem)):
            hits = db.execute(q, (arg,)).fetchmany(2)
            if len(hits) == 1 or (hits and how != "stem"):
                return json.loads(hits[0][0]), how
            if not hits and how == "stem":
                # Sketchfab identifiers end in "<slug>-<uid>" while the file is "<uid>.glb"
                hits = db.execute("SELECT rec FROM ann WHERE stem LIKE ? ORDER BY n", (f"%-{stem}",)).fetchmany(2)
                if len(hits) == 1:
                    return json.loads(hits[0][0]), how
        return None, ""
    finally:
        db.close()


# ---------------------------------------------------------------------------------------------- loading


def _check_gltf(path: Path, ftype: str) -> None:
    """Refuse compressed glTF clearly, and catch a non-GLB or truncated GLB before trimesh does."""
    if ftype == "glb":
        with open(path, "rb") as f:
            head = f.read(20)
        if len(head) < 20 or head[:4] != b"glTF":
            raise InputError("parse_error", "not a GLB file (missing 'glTF' magic)")
        _, _, declared, chunk_len, chunk_type = struct.unpack("<4sIIII", head)
        size = path.stat().st_size
        if size < declared:
            raise InputError("parse_error", f"truncated GLB: header says {declared} bytes, file has {size}")
        if chunk_type != 0x4E4F534A:
            raise InputError("parse_error", "GLB's first chunk is not JSON")
        with open(path, "rb") as f:
            f.seek(20)
            raw = f.read(chunk_len)
    else:
        raw = path.read_bytes()
    try:
        doc = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError("parse_error", f"glTF JSON is unreadable: {e}") from None
    used = set(doc.get("extensionsRequired", [])) | set(doc.get("extensionsUsed", []))
    bad = sorted(used.intersection(_UNSUPPORTED_EXTENSIONS))
    if bad:
        raise InputError("unsupported", f"{ftype} uses {', '.join(bad)}, which trimesh cannot decode")
    if ftype == "glb":
        declared_bin = sum(int(b.get("byteLength", 0)) for b in doc.get("buffers", []) if "uri" not in b)
        have = path.stat().st_size - 20 - chunk_len - 8
        if declared_bin > max(have, 0):
            raise InputError("parse_error", f"GLB buffers too short: {declared_bin} bytes declared, {max(have, 0)} present")


def _missing_mtls(path: Path) -> list[str]:
    missing = []
    with open(path, "r", errors="replace") as f:
        for line in f:
            if line.startswith("mtllib"):
                for name in line.split(None, 1)[1:]:
                    name = name.strip()
                    if name and not (path.parent / name).exists():
                        missing.append(name)
    return missing


def _ply_point_cloud(path: Path, n: int, seed: int) -> tuple[np.ndarray, np.ndarray] | None:
    """A face-less PLY read through a memory map and down-sampled; None if the PLY has faces."""
    try:
        ply = read_ply(path)
    except Exception as e:
        raise InputError("parse_error", f"unreadable PLY: {type(e).__name__}: {e}") from None
    names = [el.name for el in ply.elements]
    if "face" in names and ply["face"].count > 0:
        return None
    v = ply["vertex"]
    count = v.count
    idx = np.arange(count) if count <= n else np.sort(np.random.default_rng(seed).choice(count, n, replace=False))
    try:
        xyz = np.stack([np.asarray(v[c][idx], np.float64) for c in ("x", "y", "z")], axis=1)
        props = v.data.dtype.names
        if all(c in props for c in ("red", "green", "blue")):
            rgb = np.stack([np.asarray(v[c][idx]) for c in ("red", "green", "blue")], axis=1).astype(np.uint8)
        else:
            rgb = np.full((len(idx), 3), 128, np.uint8)
    except Exception as e:
        raise InputError("parse_error", f"unreadable PLY vertex data: {type(e).__name__}: {e}") from None
    return xyz, rgb


def load_and_sample(path: Path, ftype: str, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, str, list[str]]:
    """(xyz, rgb, colour kinds, warnings) for one supported file."""
    import trimesh

    from mov3d.ingest.mesh import cloud_points, flatten, linear_to_srgb_u8, sample_meshes

    warnings: list[str] = []
    if ftype in ("glb", "gltf"):
        _check_gltf(path, ftype)
    if ftype == "obj":
        missing = _missing_mtls(path)
        if missing:
            warnings.append(f"missing_mtl: material library missing ({', '.join(missing)}): ingested without texture")
    if ftype == "ply":
        pc = _ply_point_cloud(path, n, seed)
        if pc is not None:
            return pc[0], pc[1], "vertex", warnings
    try:
        geom = trimesh.load(str(path), file_type=ftype, force="scene", process=False)
        meshes, clouds = flatten(geom)
    except InputError:
        raise
    except Exception as e:
        raise InputError("parse_error", f"trimesh cannot read this {ftype}: {type(e).__name__}: {e}") from None
    rng = np.random.default_rng(seed)
    linear = ftype in LINEAR_COLOUR_FORMATS
    if meshes:
        xyz, rgb, kinds = sample_meshes(meshes, n, rng, linear=linear)
    elif clouds:
        xyz, rgb, kinds = cloud_points(clouds, n, rng)
        if linear:
            rgb = linear_to_srgb_u8(rgb)
    else:
        raise InputError("empty", f"{ftype} holds no triangles or points")
    return xyz, rgb, kinds, warnings


def process(task: Task) -> ItemResult:
    params = task.params
    path = task.path
    ftype = file_type(path)
    base = ItemResult(NAME, task.relpath, task.fingerprint, task.params_hash)
    if path.stat().st_size == 0:
        raise InputError("parse_error", "zero-byte file")
    if ftype not in SUPPORTED:
        raise InputError("unsupported", f"format .{ftype or '(none)'} is not readable by trimesh")
    sha = sha256_file(path)
    base.src_sha256 = sha
    ann, how = (None, "")
    if params.get("_annotation_index"):
        ann, how = _lookup(params["_annotation_index"], task.relpath, path.stem, sha)
    if ann and how != "sha256" and ann.get("sha256") and str(ann["sha256"]).lower() != sha:
        raise InputError("sha256_mismatch", f"sha256 {sha[:16]}… differs from the annotation's "
                                            f"{str(ann['sha256'])[:16]}… (matched by {how})")
    license_ = (ann or {}).get("license") or params.get("license") or "unknown"
    allowed = [s.lower() for s in params.get("licenses", [])]
    if allowed and str(license_).lower() not in allowed:
        base.status = "filtered"
        return base

    sample_id = f"objaverse-{sha[:24]}"
    up = resolve_up_axis(ftype, params, ann)
    xyz, rgb, kinds, warnings = load_and_sample(path, ftype, int(params["points"]), derive_seed(sample_id, task.params_hash))
    n_src = len(xyz)
    xyz, (rgb,), n_bad = drop_nonfinite(xyz, rgb)
    if n_bad:
        warnings.append(f"nonfinite_dropped: {n_bad} non-finite points dropped")
    row = finish_cloud(task, sample_id, Cloud(to_z_up(xyz, up), rgb), {
        "group_id": sample_id,
        "license": license_,
        "src_sha256": sha,
        "file_type": ftype,
        "n_source_points": n_src,
        "n_dropped": n_bad,
        "up_axis": up,
        "color_source": kinds,
        "file_identifier": (ann or {}).get("fileIdentifier"),
        "annotation_source": (ann or {}).get("source"),
        "metadata": (ann or {}).get("metadata"),
        "warnings": "; ".join(warnings),
    })
    base.rows = [row]
    return base

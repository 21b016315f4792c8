"""Objaverse-XL -> ``ROOT/objects/<sha256>.<ext>``: select from the annotations, download through ``objaverse.xl``.

The paper's 180K-object list is not published, so a build selects its own objects reproducibly:

1. **Annotations**: ``objaverse.xl.get_annotations()`` (the package downloads the per-source Parquet files
   once and caches them in its download dir), or a local table (``.parquet``, ``.csv``, ``.json``) with
   fileIdentifier, source, sha256 and, optionally, license, fileType, metadata.
2. **Selection** (``select_objects``): filters on source, licence and file type (default: the formats
   ``ingest objaverse`` reads from a single file); an explicit ``ids`` list (sha256 or fileIdentifier);
   duplicates by sha256 dropped (the smallest fileIdentifier kept); then ``n`` objects drawn by
   ``rank(o) = blake2b(f"{seed}:{sha256(o)}")``, the ``n`` smallest ranks. The draw does not depend on the
   annotations' row order, and a larger ``n`` keeps every object of a smaller one (nested selections).
3. **The selection is written first**, as ``ROOT/annotations.parquet`` (the annotation columns plus
   ``local_path = objects/<sha256>.<ext>``), so ``mov3d ingest objaverse`` finds files and licences.
4. **Download**: the objects not on disk, in batches (one source per batch; a GitHub repository is never split
   across batches), each batch one ``objaverse.xl.download_objects`` call with four callbacks. They run in the
   package's worker processes and communicate through the file system only:

   - ``handle_found_object``: the file is copied to ``ROOT/.fetch/tmp/`` then renamed to
     ``ROOT/objects/<sha256>.<ext>`` (a kill never leaves a partial file under ``objects/``); the cloned
     repository itself is not kept (``save_repo_format=None``);
   - ``handle_modified_object`` / ``handle_missing_object``: a record ``ROOT/.fetch/failures/<sha256>.json``
     with the reason (sha256 found vs expected; repository gone or file absent; HTTP 404);
   - ``handle_new_object``: a file of a cloned repository that was not asked for; kept only when its content
     is one the batch wants (the selected file moved inside its repository).

   A batch call that raises (``git lfs pull`` failing, an HTTP error the package does not catch) is re-run one
   unit (a repository, or one object) at a time, so the failure stays with its repository or object. An object
   the package reported nothing about (a request that died without a status) is a ``no_result`` failure.
5. **Failures** of the selected objects still missing go to ``WORK/manifests/failures.parquet`` (stage
   ``fetch``). A rerun skips objects on disk (by sha256) and objects that failed, unless ``retry_failed``.

Process-wide settings while downloading (restored afterwards): ``GIT_TERMINAL_PROMPT=0`` (a deleted or
private repository fails at once instead of asking for a password), ``GIT_LFS_SKIP_SMUDGE=1`` (the clone does
not fetch LFS files; the package's own ``git lfs pull`` does, and a failure there is caught per repository),
git-lfs's filter configuration through ``GIT_CONFIG_COUNT`` (so ``git lfs pull`` checks files out even where
``git lfs install`` was never run), temporary files (the clones) under ``ROOT/.fetch/tmp/``, and the package's
own loguru messages and tqdm bars silenced (the failure rows and the caller's progress bar say the same).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import logging
import os
import shutil
import subprocess
import tempfile
import time
import uuid
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa

from mov3d.errors import Mov3dError
from mov3d.store.layout import WorkDir
from mov3d.store.manifest import write_manifest

log = logging.getLogger(__name__)

ROOT_ENV = "MOV3D_OBJAVERSE_ROOT"
SOURCES = ("github", "thingiverse", "smithsonian", "sketchfab")
# What `mov3d ingest objaverse` reads (mov3d.ingest.objaverse.SUPPORTED) and a single file holds: .gltf is
# left out because its buffers and textures are separate files, which a one-file copy loses.
# the extensions objaverse.xl's GitHub downloader recognises (objaverse/xl/github.py FILE_EXTENSIONS)
KNOWN_TYPES = ("obj", "glb", "gltf", "usdz", "usd", "fbx", "stl", "usda", "dae", "ply", "abc", "blend")
REQUIRED_COLUMNS = ("fileIdentifier", "source", "sha256")

SELECTION_SCHEMA = pa.schema(
    [
        ("fileIdentifier", pa.string()),
        ("source", pa.string()),  # github | thingiverse | smithsonian | sketchfab
        ("license", pa.string()),
        ("fileType", pa.string()),  # lower case, the extension of local_path
        ("sha256", pa.string()),
        ("metadata", pa.string()),  # JSON text
        ("local_path", pa.string()),  # objects/<sha256>.<fileType>, relative to ROOT
        ("schema_version", pa.int32()),
    ]
)


# ---------------------------------------------------------------------------------------------- layout


def resolve_fetch_root(option: str | os.PathLike | None, work: WorkDir) -> Path:
    """The objaverse root: ``--root``, else ``$MOV3D_OBJAVERSE_ROOT``, else ``WORK/sources/objaverse``."""
    value = option or os.environ.get(ROOT_ENV)
    return Path(value).expanduser().resolve() if value else (work.root / "sources" / "objaverse").resolve()


def _objects(root: Path) -> Path:
    return root / "objects"


def _state(root: Path) -> Path:
    return root / ".fetch"


def _on_disk(root: Path) -> dict[str, Path]:
    """sha256 -> file, for the complete objects under ``ROOT/objects``."""
    folder = _objects(root)
    if not folder.is_dir():
        return {}
    return {p.name.split(".", 1)[0]: p for p in folder.iterdir() if not p.name.startswith(".") and p.is_file()}


# ---------------------------------------------------------------------------------------------- annotations


def load_annotations(path: str | os.PathLike | None, cache_dir: str | os.PathLike | None = None):
    """The annotations as a pandas DataFrame: a local table, else ``objaverse.xl.get_annotations()``."""
    import pandas as pd

    if path is None:
        import objaverse.xl as oxl

        log.info("reading Objaverse-XL annotations through objaverse.xl.get_annotations (cached after the first run)")
        df = oxl.get_annotations(download_dir=str(cache_dir or "~/.objaverse"))
    else:
        path = Path(path).expanduser()
        if not path.is_file():
            raise Mov3dError(f"annotations file {path} does not exist")
        suffix = path.suffix.lower()
        if suffix == ".parquet":
            df = pd.read_parquet(path)
        elif suffix == ".csv":
            df = pd.read_csv(path, dtype=str, keep_default_na=False)
        elif suffix == ".json":
            doc = json.loads(path.read_text())
            if isinstance(doc, dict):  # {uid: {...}}
                doc = [{"fileIdentifier": k, **v} for k, v in doc.items()]
            df = pd.DataFrame.from_records(doc)
        else:
            raise Mov3dError(f"annotations must be .parquet, .csv or .json, not {path.name}")
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        raise Mov3dError(f"annotations lack column(s) {', '.join(missing)} (need {', '.join(REQUIRED_COLUMNS)})")
    return df


def _text_column(df, name: str, default: str = ""):
    """Column ``name`` as plain strings, missing values (absent column, None, NaN, NA) as ``default``."""
    import pandas as pd

    if name not in df.columns:
        return pd.Series([default] * len(df), index=df.index, dtype=object)
    col = df[name]
    return col.where(col.notna(), default).astype(str).str.strip()


def _file_types(fid, declared):
    """The extension of each fileIdentifier's last path part when objaverse.xl knows it, else ``declared``."""
    ext = fid.str.extract(r"\.([^./?]+)/?(?:\?.*)?$", expand=False).fillna("").str.lower()
    return ext.where(ext.isin(KNOWN_TYPES), declared.str.lower().str.lstrip("."))


def _metadata_text(value) -> str | None:
    if value is None or (isinstance(value, float) and value != value):
        return None
    if isinstance(value, str):
        return value
    if hasattr(value, "tolist"):  # a numpy array from Parquet
        value = value.tolist()
    try:
        return json.dumps(value, sort_keys=True, default=str)
    except (TypeError, ValueError):
        return str(value)


def _norm_list(values: Iterable[str] | None) -> list[str]:
    return sorted({v.strip().lower() for v in values or () if v and v.strip()})


def read_ids(path: str | os.PathLike) -> set[str]:
    """An id list: one sha256 or fileIdentifier per line (blank lines and ``#`` comments ignored), or another
    build's ``annotations.parquet`` (its sha256 column)."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise Mov3dError(f"--ids file {path} does not exist")
    if path.suffix.lower() == ".parquet":
        import pyarrow.parquet as pq

        return {str(h).lower() for h in pq.read_table(path, columns=["sha256"])["sha256"].to_pylist() if h}
    ids = set()
    for line in path.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            ids.add(line.lower() if len(line) == 64 and all(c in "0123456789abcdefABCDEF" for c in line) else line)
    return ids


@dataclass
class Selection:
    rows: list[dict]  # the selected objects, sorted by (source, fileIdentifier)
    annotations: int = 0  # rows read
    no_sha256: int = 0  # rows without a sha256 (cannot be keyed; dropped)
    filtered: int = 0  # rows removed by the source / licence / file-type filters or the id list
    duplicates: int = 0  # rows whose sha256 another kept row has
    ids_not_found: int = 0  # ids of --ids that match no annotation


def _rank(seed: int, sha256: str) -> str:
    return hashlib.blake2b(f"{seed}:{sha256}".encode(), digest_size=16).hexdigest()


def select_objects(
    df,
    n: int | None = None,
    seed: int = 0,
    sources: Iterable[str] | None = None,
    licenses: Iterable[str] | None = None,
    file_types: Iterable[str] | None = None,
    ids: set[str] | None = None,
) -> Selection:
    """The selection rule of the module docstring, on an annotations DataFrame.

    Filters run column-wise (Objaverse-XL has ~10M rows); Python objects are made only for the rows that pass
    them, and dictionaries only for the selected ones.
    """
    if file_types is None:  # base.toml's [fetch.objaverse] file_types; an empty list keeps every type
        from mov3d.config import base_default

        file_types = base_default("fetch.objaverse.file_types")
    sources, licenses, file_types = _norm_list(sources), _norm_list(licenses), _norm_list(file_types)
    bad = sorted(set(sources) - set(SOURCES))
    if bad:
        raise Mov3dError(f"unknown source(s) {', '.join(bad)}: choose from {', '.join(SOURCES)}")
    sel = Selection(rows=[], annotations=len(df))
    df = df.reset_index(drop=True)
    fid = _text_column(df, "fileIdentifier")
    sha = _text_column(df, "sha256").str.lower()
    src = _text_column(df, "source").str.lower()
    lic = _text_column(df, "license", "unknown").replace("", "unknown")
    ftype = _file_types(fid, _text_column(df, "fileType"))
    keyed = (sha != "") & (fid != "")
    sel.no_sha256 = int((~keyed).sum())
    mask = keyed.copy()
    if sources:
        mask &= src.isin(sources)
    if licenses:
        mask &= lic.str.lower().isin(licenses)
    if file_types:
        mask &= ftype.isin(file_types)
    if ids is not None:
        by_sha, by_fid = mask & sha.isin(ids), mask & fid.isin(ids)
        mask = by_sha | by_fid
        sel.ids_not_found = len(ids - set(sha[by_sha]) - set(fid[by_fid]))
    sel.filtered = int(keyed.sum() - mask.sum())
    # one row per sha256: the smallest fileIdentifier (independent of the row order)
    import pandas as pd

    kept = pd.DataFrame({"sha": sha[mask], "fid": fid[mask]}).sort_values(["sha", "fid"], kind="stable")
    first = kept.drop_duplicates("sha")
    sel.duplicates = len(kept) - len(first)
    chosen = list(zip(first["sha"].tolist(), first.index.tolist()))
    if n is not None and n < len(chosen):
        chosen = sorted(chosen, key=lambda hi: _rank(seed, hi[0]))[:n]
    idx = [i for _, i in chosen]
    meta = df["metadata"].iloc[idx].tolist() if "metadata" in df.columns else [None] * len(idx)
    rows = [{"fileIdentifier": f, "source": so, "license": li, "fileType": ft, "sha256": h,
             "metadata": _metadata_text(m), "local_path": f"objects/{h}.{ft}"}
            for (h, _), f, so, li, ft, m in zip(chosen, fid.iloc[idx].tolist(), src.iloc[idx].tolist(),
                                                lic.iloc[idx].tolist(), ftype.iloc[idx].tolist(), meta)]
    sel.rows = sorted(rows, key=lambda r: (r["source"], r["fileIdentifier"], r["sha256"]))
    return sel


def write_selection(root: Path, rows: list[dict]) -> Path:
    """``ROOT/annotations.parquet`` (byte-identical for an identical selection; rewritten only on change)."""
    path = root / "annotations.parquet"
    write_manifest(path, rows, SELECTION_SCHEMA)
    return path


# ---------------------------------------------------------------------------------------------- callbacks
# They run inside objaverse.xl's worker processes (multiprocessing.Pool): module-level functions bound to a
# small picklable context, writing only through the file system.


@dataclass(frozen=True)
class _Ctx:
    root: str
    token: str  # identifies the batch: a record without it predates the batch
    wanted: dict  # sha256 -> extension, for the objects of this batch
    source: str  # the batch's Objaverse-XL source


def _keep(ctx: _Ctx, local_path: str, sha256: str) -> None:
    root = Path(ctx.root)
    dst = _objects(root) / f"{sha256}.{ctx.wanted[sha256]}"
    if dst.exists():
        return
    tmp = _state(root) / "tmp" / f"{sha256}.{uuid.uuid4().hex}.part"
    try:
        with open(local_path, "rb") as src, open(tmp, "wb") as out:
            shutil.copyfileobj(src, out, 1 << 20)
            out.flush()
            os.fsync(out.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)


def _record(ctx: _Ctx, sha256: str, file_identifier: str, error_type: str, message: str) -> None:
    from mov3d.store.atomic import atomic_write_bytes

    doc = {"sha256": sha256, "fileIdentifier": file_identifier, "error_type": error_type, "message": message,
           "token": ctx.token}
    atomic_write_bytes(_state(Path(ctx.root)) / "failures" / f"{sha256}.json", json.dumps(doc).encode())


def _on_found(ctx: _Ctx, local_path: str, file_identifier: str, sha256: str, metadata: dict) -> None:
    if sha256 in ctx.wanted:
        _keep(ctx, local_path, sha256)


def _on_modified(ctx: _Ctx, local_path: str, file_identifier: str, new_sha256: str, old_sha256: str,
                 metadata: dict) -> None:
    size = os.path.getsize(local_path)
    _record(ctx, old_sha256, file_identifier, "modified",
            f"the downloaded file ({size} bytes) has sha256 {new_sha256}, the annotation says {old_sha256}")


def _on_missing(ctx: _Ctx, file_identifier: str, sha256: str, metadata: dict) -> None:
    if metadata and metadata.get("github_repo"):
        repo = f"{metadata['github_organization']}/{metadata['github_repo']}"
        why = (f"not in github.com/{repo} at the annotated commit, or the repository cannot be cloned "
               "(deleted, renamed or private)")
    elif ctx.source == "sketchfab":
        why = "not in Objaverse 1.0's object-paths list on Hugging Face"
    else:
        why = "the server has no such file (HTTP 404)"
    _record(ctx, sha256, file_identifier, "missing", why)


def _on_new(ctx: _Ctx, local_path: str, file_identifier: str, sha256: str, metadata: dict) -> None:
    if sha256 in ctx.wanted:  # the selected content, at another path of its repository
        _keep(ctx, local_path, sha256)


# ---------------------------------------------------------------------------------------------- download


def _unit(row: dict) -> str:
    """The package's unit of work: a GitHub repository (cloned once), else one object."""
    if row["source"] == "github":
        parts = row["fileIdentifier"].split("/")
        return "github:" + "/".join(parts[3:5]) if len(parts) > 5 else "github:" + row["fileIdentifier"]
    return f"{row['source']}:{row['fileIdentifier']}"


def _batches(rows: list[dict], batch_size: int) -> Iterator[list[list[dict]]]:
    """Batches of whole units, one source per batch, about ``batch_size`` objects each."""
    units: dict[str, list[dict]] = {}
    for r in rows:
        units.setdefault(_unit(r), []).append(r)
    batch: list[list[dict]] = []
    count, source = 0, None
    for key in sorted(units):
        src = key.split(":", 1)[0]
        if batch and (src != source or count >= batch_size):
            yield batch
            batch, count = [], 0
        batch.append(units[key])
        count += len(units[key])
        source = src
    if batch:
        yield batch


@contextlib.contextmanager
def _download_env(root: Path) -> Iterator[None]:
    """Environment for objaverse.xl's git and HTTP calls (and their worker processes); restored on exit."""
    clones = _state(root) / "tmp" / "clones"
    clones.mkdir(parents=True, exist_ok=True)
    env = {"GIT_TERMINAL_PROMPT": "0", "GCM_INTERACTIVE": "never", "GIT_LFS_SKIP_SMUDGE": "1", "TMPDIR": str(clones)}
    n = int(os.environ.get("GIT_CONFIG_COUNT") or 0)
    for i, (k, v) in enumerate((("filter.lfs.process", "git-lfs filter-process"),
                                ("filter.lfs.smudge", "git-lfs smudge -- %f"),
                                ("filter.lfs.clean", "git-lfs clean -- %f"),
                                ("filter.lfs.required", "true"))):
        env[f"GIT_CONFIG_KEY_{n + i}"], env[f"GIT_CONFIG_VALUE_{n + i}"] = k, v
    env["GIT_CONFIG_COUNT"] = str(n + 4)
    saved = {k: os.environ.get(k) for k in env}
    saved_tempdir = tempfile.tempdir
    os.environ.update(env)
    tempfile.tempdir = str(clones)
    import importlib

    from loguru import logger
    from tqdm import tqdm

    logger.disable("objaverse")  # its messages duplicate our failure rows (and go straight to stderr)
    # its per-call progress bars would interleave with ours: each source module's `tqdm` name, silenced
    modules = [importlib.import_module(f"objaverse.xl.{m}") for m in SOURCES]
    bars = [m.tqdm for m in modules]
    for m in modules:
        m.tqdm = functools.partial(tqdm, disable=True)
    try:
        yield
    finally:
        for m, bar in zip(modules, bars):
            m.tqdm = bar
        logger.enable("objaverse")
        tempfile.tempdir = saved_tempdir
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _check_tools(sources: set[str]) -> None:
    if "github" not in sources:
        return
    for cmd, what in ((["git", "--version"], "git"), (["git", "lfs", "version"], "git-lfs")):
        try:
            ok = subprocess.run(cmd, capture_output=True).returncode == 0
        except FileNotFoundError:
            ok = False
        if not ok:
            raise Mov3dError(f"{what} is needed to download GitHub objects: install git and git-lfs "
                             "(apt-get install git git-lfs), or select other sources with --sources")


def _call(rows: list[dict], ctx: _Ctx, root: Path, processes: int) -> None:
    import objaverse.xl as oxl
    import pandas as pd

    df = pd.DataFrame({c: [r[c] for r in rows] for c in ("fileIdentifier", "source", "sha256")})
    source = rows[0]["source"]
    # GitHub: a download_dir is only where the package would keep repositories (it keeps none here); the other
    # sources save a second copy of every file under a download_dir, so they get None.
    download_dir = str(_state(root) / "package") if source == "github" else None
    oxl.download_objects(
        objects=df,
        download_dir=download_dir,
        processes=processes,
        handle_found_object=functools.partial(_on_found, ctx),
        handle_modified_object=functools.partial(_on_modified, ctx),
        handle_missing_object=functools.partial(_on_missing, ctx),
        handle_new_object=functools.partial(_on_new, ctx),
        save_repo_format=None,
    )


def _read_record(root: Path, sha256: str) -> dict | None:
    try:
        return json.loads((_state(root) / "failures" / f"{sha256}.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def _error_of(e: BaseException, unit: str) -> tuple[str, str]:
    if isinstance(e, subprocess.CalledProcessError) and "lfs" in [str(c) for c in e.cmd]:
        return "lfs_failed", f"`git lfs pull` failed in {unit.split(':', 1)[1]} (exit {e.returncode})"
    return "download_error", f"{type(e).__name__}: {e}"[:500]


def _run_batch(batch: list[list[dict]], root: Path, processes: int) -> None:
    rows = [r for unit in batch for r in unit]
    ctx = _Ctx(str(root), uuid.uuid4().hex, {r["sha256"]: r["fileType"] for r in rows}, rows[0]["source"])

    def settled(unit: list[dict]) -> bool:
        return all((_objects(root) / f"{r['sha256']}.{r['fileType']}").exists()
                   or (_read_record(root, r["sha256"]) or {}).get("token") == ctx.token for r in unit)

    try:
        _call(rows, ctx, root, processes)
    except Exception as e:  # noqa: BLE001 - isolate the unit that raised
        log.info("a batch of %d objects raised %s: retrying it one unit at a time", len(rows), type(e).__name__)
        for unit in batch:
            if settled(unit):
                continue
            try:
                _call(unit, ctx, root, 1)
            except Exception as ue:  # noqa: BLE001 - recorded as the unit's failure
                error_type, message = _error_of(ue, _unit(unit[0]))
                for r in unit:
                    if not (_objects(root) / f"{r['sha256']}.{r['fileType']}").exists():
                        _record(ctx, r["sha256"], r["fileIdentifier"], error_type, message)
    for r in rows:
        if not (_objects(root) / f"{r['sha256']}.{r['fileType']}").exists() \
                and (_read_record(root, r["sha256"]) or {}).get("token") != ctx.token:
            _record(ctx, r["sha256"], r["fileIdentifier"], "no_result",
                    "objaverse.xl reported neither the file nor a failure (a request that failed without a status)")


# ---------------------------------------------------------------------------------------------- the command


@dataclass
class FetchSummary:
    root: Path
    selected: int = 0
    already: int = 0  # on disk before this run
    downloaded: int = 0  # written by this run
    skipped_failed: int = 0  # failed before; not retried (retry_failed=False)
    failures: Counter = field(default_factory=Counter)  # error_type -> selected objects not on disk
    bytes_downloaded: int = 0
    bytes_total: int = 0  # of the selected objects on disk
    seconds: float = 0.0  # download time of this run
    not_selected_on_disk: int = 0  # files under objects/ that this selection does not list
    selection: Selection | None = None

    @property
    def objects_per_s(self) -> float:
        return self.downloaded / self.seconds if self.seconds > 0 else 0.0


def fetch_objaverse(
    work: WorkDir,
    root: str | os.PathLike | None = None,
    annotations: str | os.PathLike | None = None,
    n: int | None = None,
    seed: int | None = None,
    sources: Iterable[str] | None = None,
    licenses: Iterable[str] | None = None,
    file_types: Iterable[str] | None = None,
    ids: str | os.PathLike | None = None,
    retry_failed: bool = False,
    processes: int | None = None,
    batch_size: int | None = None,
    cache_dir: str | os.PathLike | None = None,
    progress=None,
) -> FetchSummary:
    """Select (annotations -> ``ROOT/annotations.parquet``), then download what is not on disk yet. ``seed``,
    ``file_types``, ``processes`` and ``batch_size`` default to base.toml's ``[fetch.objaverse]``."""
    from mov3d.config import base_default
    from mov3d.progress import Progress

    seed, file_types, processes, batch_size = (base_default(f"fetch.objaverse.{k}") if v is None else v for k, v in
                                               (("seed", seed), ("file_types", file_types), ("processes", processes),
                                                ("batch_size", batch_size)))
    progress = progress or Progress()
    work.start_log("fetch-objaverse")
    root_path = resolve_fetch_root(root, work)
    df = load_annotations(annotations, cache_dir)
    sel = select_objects(df, n=n, seed=seed, sources=sources, licenses=licenses, file_types=file_types,
                         ids=read_ids(ids) if ids else None)
    del df
    for d in (_objects(root_path), _state(root_path) / "failures"):
        d.mkdir(parents=True, exist_ok=True)
    with _exclusive(root_path):
        return _fetch_locked(work, root_path, sel, retry_failed, processes, batch_size, progress)


@contextlib.contextmanager
def _exclusive(root: Path) -> Iterator[None]:
    """One fetch per root at a time (the second would delete the first's temporary files)."""
    import fcntl

    with open(_state(root) / "lock", "w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise Mov3dError(f"another `mov3d fetch objaverse` is running on {root}") from None
        yield


def _fetch_locked(work: WorkDir, root_path: Path, sel: Selection, retry_failed: bool, processes: int,
                  batch_size: int, progress) -> FetchSummary:
    shutil.rmtree(_state(root_path) / "tmp", ignore_errors=True)  # a killed run's clones and partial copies
    (_state(root_path) / "tmp").mkdir(parents=True)
    write_selection(root_path, sel.rows)
    s = FetchSummary(root=root_path, selected=len(sel.rows), selection=sel)

    have = _on_disk(root_path)
    s.already = sum(r["sha256"] in have for r in sel.rows)
    todo = []
    for r in sel.rows:
        if r["sha256"] in have:
            continue
        if not retry_failed and _read_record(root_path, r["sha256"]) is not None:
            s.skipped_failed += 1
            continue
        todo.append(r)
    _check_tools({r["source"] for r in todo})
    log.info("objaverse: %d selected, %d on disk, %d to download, %d failed before", s.selected, s.already,
             len(todo), s.skipped_failed)

    progress.set_total(len(todo))
    t0 = time.perf_counter()
    if todo:
        with _download_env(root_path):
            for batch in _batches(todo, batch_size):
                _run_batch(batch, root_path, processes)
                progress.update(sum(len(u) for u in batch))
    s.seconds = time.perf_counter() - t0

    have = _on_disk(root_path)
    selected = {r["sha256"] for r in sel.rows}
    s.downloaded = sum(r["sha256"] in have for r in todo)
    s.bytes_downloaded = sum(have[r["sha256"]].stat().st_size for r in todo if r["sha256"] in have)
    s.bytes_total = sum(have[h].stat().st_size for h in selected if h in have)
    s.not_selected_on_disk = len(set(have) - selected)
    _write_failures(work, root_path, sel.rows, have, s.failures)
    shutil.rmtree(_state(root_path) / "tmp", ignore_errors=True)
    return s


def _write_failures(work: WorkDir, root: Path, rows: list[dict], have: dict, counts: Counter) -> None:
    """Failure records of the selected objects still missing -> the ``fetch`` part of failures.parquet."""
    from mov3d.store.failures import merge_failures, write_stage_failures

    out = []
    for r in rows:
        rec_path = _state(root) / "failures" / f"{r['sha256']}.json"
        if r["sha256"] in have:
            rec_path.unlink(missing_ok=True)  # failed once, downloaded since
            continue
        rec = _read_record(root, r["sha256"])
        if rec is None:
            continue
        counts[rec["error_type"]] += 1
        out.append({"path": r["fileIdentifier"], "source": "objaverse", "stage": "fetch",
                    "error_type": rec["error_type"], "message": f"[{r['source']}] {rec['message']}"})
    write_stage_failures(work, "fetch", out)
    merge_failures(work)


def summary_lines(s: FetchSummary, work: WorkDir | None = None, root_given: bool = False) -> list[str]:
    """What ``mov3d fetch objaverse`` prints: the selection, the downloads, what is on disk, what to run next."""
    sel = s.selection
    lines = []
    if sel is not None:
        lines.append(f"annotations: {sel.annotations:,} rows; {sel.filtered:,} filtered out, {sel.duplicates:,} "
                     f"duplicates by sha256, {sel.no_sha256:,} without sha256"
                     + (f"; {sel.ids_not_found:,} ids not found" if sel.ids_not_found else ""))
    missing = s.failures.get("missing", 0)
    modified = s.failures.get("modified", 0)
    other = sum(s.failures.values()) - missing - modified
    lines.append(f"objaverse: {s.selected:,} selected, {s.already:,} already on disk, {s.downloaded:,} downloaded, "
                 f"{missing:,} missing, {modified:,} modified, {other:,} other failures")
    if s.downloaded:
        lines.append(f"downloaded {s.bytes_downloaded / 1e6:.1f} MB in {s.seconds:.1f} s "
                     f"({s.objects_per_s:.2f} objects/s, {s.bytes_downloaded / s.downloaded / 1e3:.1f} KB/object)")
    lines.append(f"on disk: {s.bytes_total / 1e6:.1f} MB under {s.root / 'objects'}; selection: {s.root / 'annotations.parquet'}")
    if s.skipped_failed:
        lines.append(f"{s.skipped_failed:,} objects failed in an earlier run and were not retried (--retry-failed)")
    if s.not_selected_on_disk:
        lines.append(f"warning: {s.not_selected_on_disk:,} files under objects/ are not in this selection "
                     "(ingest reads them too, without annotations)")
    if work is not None:
        if s.failures:
            lines.append(f"{sum(s.failures.values())} failures are listed in {work.failures_manifest}")
        lines.append(f"next: mov3d ingest objaverse --work {work.root}" + (f" --root {s.root}" if root_given else ""))
    return lines

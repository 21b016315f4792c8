"""The ingest stage's public API: resolve roots and parameters from recipe/env/options, then run."""

from __future__ import annotations

import os
from pathlib import Path

from mov3d.errors import Mov3dError
from mov3d.executor import Executor, make_executor
from mov3d.store.hashing import sha256_file
from mov3d.ingest.runner import IngestSummary, run_ingest
from mov3d.progress import Progress
from mov3d.store.layout import WorkDir

ROOT_ENV = {"scannet": "MOV3D_SCANNET_ROOT", "toscene": "MOV3D_TOSCENE_ROOT", "objaverse": "MOV3D_OBJAVERSE_ROOT"}


def resolve_root(source: str, option: str | os.PathLike | None, recipe: dict, work: WorkDir | None = None) -> Path:
    """Dataset root: the ``--root`` option, else ``$MOV3D_<SOURCE>_ROOT``, else the recipe's ``sources.<source>.root``,
    else (objaverse) ``WORK/sources/objaverse`` where ``mov3d fetch objaverse`` put its files."""
    value = option or os.environ.get(ROOT_ENV[source]) or recipe["sources"][source].get("root")
    fetched = work.root / "sources" / source if work is not None and source == "objaverse" else None
    if not value and fetched is not None and fetched.is_dir():
        value = fetched
    if not value:
        hint = f", or run `mov3d fetch {source}` (it fills {fetched})" if fetched is not None else ""
        raise Mov3dError(f"no {source} root: pass --root DIR or set {ROOT_ENV[source]} "
                         f"(or sources.{source}.root in the recipe){hint}")
    path = Path(value).expanduser()
    if not path.is_dir():
        raise Mov3dError(f"{source} root {path} does not exist or is not a folder")
    return path.resolve()


def source_params(source: str, recipe: dict, work: WorkDir, root: Path | None = None) -> dict:
    """The parameters a source's workers see (what the params hash covers), from the resolved recipe.

    Objaverse without an annotations setting uses ``ROOT/annotations.parquet`` when there is one (the
    selection ``mov3d fetch objaverse`` writes)."""
    src = dict(recipe["sources"][source])
    src.pop("root", None)
    params = {"max_points": int(recipe["ingest"]["max_points"]), **src}
    if source == "objaverse":
        params.pop("max_points")
        ann = params.pop("annotations", "")
        if not ann and root is not None and (Path(root) / "annotations.parquet").is_file():
            ann = str(Path(root) / "annotations.parquet")
        if ann:
            from mov3d.ingest.objaverse import build_annotation_index

            ann_path = Path(ann).expanduser().resolve()
            if not ann_path.is_file():
                raise Mov3dError(f"annotations file {ann_path} does not exist")
            digest = sha256_file(ann_path)
            params["annotations_sha256"] = digest
            params["_annotation_index"] = str(build_annotation_index(ann_path, work.state / f"annotations-v2-{digest[:16]}.sqlite"))
        if params["up_axis_override"] not in ("", "x", "y", "z"):
            raise Mov3dError(f"up axis must be x, y or z, not {params['up_axis_override']!r}")
    if source == "toscene" and params["variant"] not in ("auto", "vanilla", "crowd"):
        raise Mov3dError(f"--variant must be vanilla, crowd or auto, not {params['variant']!r}")
    if source == "scannet" and int(params["partitions"]) < 1:
        raise Mov3dError("--partitions must be at least 1")
    return params


def ingest(
    source: str,
    work: WorkDir,
    recipe: dict,
    root: str | os.PathLike | None = None,
    workers: int | None = None,
    limit: int | None = None,
    executor: Executor | None = None,
    progress: Progress | None = None,
    extra_params: dict | None = None,
) -> IngestSummary:
    """Ingest one source into ``work`` as the recipe says (``root``/``workers`` override it)."""
    root_path = resolve_root(source, root, recipe, work)
    params = source_params(source, recipe, work, root_path)
    params.update(extra_params or {})
    executor = executor or make_executor("local", workers or int(recipe["ingest"]["workers"]))
    return run_ingest(source, root_path, work, params, executor=executor, limit=limit, progress=progress)

"""The ``mov3d`` command line. Commands parse options and call library functions; nothing else.

Errors the user can fix are one line (``error: ...``, exit 2); anything unexpected is one line too,
with ``--debug`` showing the traceback.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import time
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console

from mov3d import __version__
from mov3d.errors import Mov3dError

cli = typer.Typer(
    name="mov3d",
    help="Build 3D multiview pretraining datasets (3D-MOV) and train HyperMVP-style models on them.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help texts are plain: "[default: ...]" and "[build]" stay literal
    context_settings={"help_option_names": ["-h", "--help"]},
)
ingest_cli = typer.Typer(help="Turn real 3D sources into the cloud store and its Parquet manifests.",
                         no_args_is_help=True, rich_markup_mode=None)
cli.add_typer(ingest_cli, name="ingest")
train_cli = typer.Typer(help="Pretrain GeoLink on shards; finetune a policy on demonstrations.", no_args_is_help=True,
                        rich_markup_mode=None)
cli.add_typer(train_cli, name="train")
demos_cli = typer.Typer(help="Demonstrations: generate them in Meta-World, or inspect a folder (mov3d's or RLBench's).",
                        no_args_is_help=True, rich_markup_mode=None)
cli.add_typer(demos_cli, name="demos")
fetch_cli = typer.Typer(help="Download a source's files (the only commands that use the network; optional).",
                        no_args_is_help=True, rich_markup_mode=None)
cli.add_typer(fetch_cli, name="fetch")

TasksOpt = Annotated[str, typer.Option("--tasks", help="Comma-separated Meta-World tasks.")]
DEFAULT_TASKS = "reach-v3,button-press-v3,drawer-open-v3,pick-place-v3"

console = Console(highlight=False, soft_wrap=True, markup=False)  # text prints as is: "[build]", "[blank]"
if not console.is_terminal:  # piped: tables as wide as their content, never truncated to 80 columns
    console.width = 1000
err_console = Console(stderr=True, highlight=False, soft_wrap=True, markup=False)
_STATE = {"debug": False}
log = logging.getLogger("mov3d")


def guarded(fn):
    """Turn a command's exceptions into one line: ``error: ...`` (exit 2 for user errors, 1 otherwise).

    ``--debug`` re-raises so the traceback shows. Ctrl-C says how to resume.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except typer.Exit:
            raise
        except KeyboardInterrupt:
            err_console.print("interrupted: rerun the same command to continue where it stopped")
            raise typer.Exit(130) from None
        except Mov3dError as e:
            if _STATE["debug"]:
                raise
            err_console.print(f"error: {e}")
            raise typer.Exit(2) from None
        except Exception as e:  # noqa: BLE001 - the CLI's last line of defence
            if _STATE["debug"]:
                raise
            err_console.print(f"error: {type(e).__name__}: {e} (run with --debug for the traceback)")
            raise typer.Exit(1) from None

    return wrapper

# ------------------------------------------------------------------------------------------ shared options

WorkOpt = Annotated[Optional[Path], typer.Option("--work", help="Work directory [default: $MOV3D_WORK, else ./mov3d-work].", show_default=False)]
ConfigOpt = Annotated[Optional[str], typer.Option("--config", "-c", help="Recipe name (see pipelines/) or path to a .toml [default: 3dmov].", show_default=False)]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", help="Override a recipe key: --set sources.objaverse.points=50000 (repeatable).", show_default=False)]
WorkersOpt = Annotated[Optional[int], typer.Option("--workers", "-j", min=1, help="Worker processes [default: recipe's ingest.workers].", show_default=False)]
LimitOpt = Annotated[Optional[int], typer.Option("--limit", min=0, help="Process at most this many inputs (in sorted order).", show_default=False)]
StrictOpt = Annotated[bool, typer.Option("--strict", help="Exit non-zero if any input failed.")]
ExecOpt = Annotated[str, typer.Option("--executor", help="Where per-item work runs: local (process pool) or ray.")]
RayAddrOpt = Annotated[Optional[str], typer.Option("--ray-address", help="Ray cluster: auto, HOST:PORT, or unset for a local Ray.", show_default=False)]
RebuildOpt = Annotated[bool, typer.Option("--rebuild", help="Redo the stage although its outputs were made with other parameters (recorded in WORK/build.json, or RUN/params.json for a training run); without it such a rerun is refused.")]
ResumeOpt = Annotated[bool, typer.Option("--resume", help="Continue a run made before runs recorded their parameters (a recorded run continues by itself).")]
RunRebuildOpt = Annotated[bool, typer.Option("--rebuild", help="Start the run in --out again from step 0 (needed when its recorded parameters, RUN/params.json, differ).")]
SimOpt = Annotated[str, typer.Option("--sim", help="Simulator (metaworld).")]
RootOpt = Annotated[Optional[Path], typer.Option("--root", help="Dataset root [default: $MOV3D_<SOURCE>_ROOT, else the recipe's sources.<source>.root].", show_default=False)]


@cli.callback()
def main(
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks for errors.")] = False,
    verbose: Annotated[int, typer.Option("--verbose", "-v", count=True, help="More log output (-v info, -vv debug).")] = 0,
    version: Annotated[bool, typer.Option("--version", help="Print the version and exit.", is_eager=True)] = False,
) -> None:
    """mov3d: ingest -> render -> shards -> pretrain -> finetune -> eval -> stats."""
    if version:
        console.print(f"mov3d {__version__}")
        raise typer.Exit()
    _STATE["debug"] = debug
    level = logging.DEBUG if verbose >= 2 else logging.INFO if verbose == 1 else logging.WARNING
    _setup_logging(level)
    from mov3d.progress import show_warnings_once

    show_warnings_once()


def _setup_logging(level: int) -> None:
    """Console logging at ``level``; progress lines (logger mov3d.progress, off a terminal) always show."""
    from rich.logging import RichHandler

    root = logging.getLogger("mov3d")
    root.setLevel(logging.DEBUG)
    for h in list(root.handlers):
        if getattr(h, "_mov3d_console", False):
            root.removeHandler(h)
    h = RichHandler(console=err_console, show_path=False, show_time=False, markup=False)
    h.setLevel(min(level, logging.INFO))
    h.addFilter(lambda r: r.levelno >= level or r.name == "mov3d.progress")
    h._mov3d_console = True
    root.addHandler(h)


def _log_to_work(work, stage: str) -> None:
    """Also write an INFO log with timestamps under WORK/logs/ (times never go into manifests)."""
    work.logs.mkdir(parents=True, exist_ok=True)
    fh = logging.FileHandler(work.logs / f"{stage}-{time.strftime('%Y%m%d-%H%M%S')}.log")
    fh.setLevel(logging.INFO)
    fh.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    logging.getLogger("mov3d").addHandler(fh)


def _bar(desc: str, unit: str = "file", batch: int | None = None, main_rank_only: bool = False):
    """The progress reporter of one long step: a tqdm bar on a terminal, log lines otherwise (under torchrun,
    with ``main_rank_only``, rank 0 alone reports)."""
    import os

    from mov3d.progress import Progress, StepProgress

    if main_rank_only and os.environ.get("RANK", "0") != "0":
        return contextlib.nullcontext(Progress())
    return StepProgress(desc, unit, batch=batch)


def _recipe(config: str | None, overrides: list[str] | None, extra: dict | None = None, work=None,
            stage: str | None = None, default: str | None = None) -> dict:
    """The resolved recipe: ``--config`` (else the command's own ``default``, else the recipe ``work`` was built
    with, else 3dmov) <- the parameters ``work`` recorded for ``stage`` (only without ``--config``) <- ``--set``
    overrides <- the command's own options (``extra``)."""
    from mov3d.config import apply_options, load_recipe

    recorded = None
    if work is not None and config is None:
        from mov3d.store.record import build_record_path, recorded_defaults, work_recipe

        config = default or work_recipe(work)
        recorded = recorded_defaults(build_record_path(work), stage) if stage else None
    return apply_options(load_recipe(config, list(overrides or []), recorded), extra or {})


def _report_ingest(summaries, strict: bool) -> None:
    from mov3d.ingest import summary_lines

    n_fail = 0
    for s in summaries:
        for line in summary_lines(s):
            console.print(line)
        n_fail += s.n_failures
    if n_fail:
        console.print(f"{n_fail} failures are listed in manifests/failures.parquet")
    if strict and n_fail:
        raise typer.Exit(1)


def _executor(kind: str, workers: int | None, address: str | None, default_workers: int):
    from mov3d.executor import make_executor

    if kind not in ("local", "ray"):
        raise Mov3dError(f"--executor {kind}: choose local or ray")
    if kind == "ray":
        return make_executor("ray", workers, address=address)
    return make_executor("local", workers or default_workers)


def _run_ingest(source: str, work: Path | None, config, sets, root, workers, limit, strict, extra: dict,
                executor: str = "local", ray_address: str | None = None, rebuild: bool = False) -> None:
    from mov3d.build import remember_stage
    from mov3d.ingest import ingest, resolve_root
    from mov3d.store import WorkDir

    wd = WorkDir.at(work)
    recipe = _recipe(config, sets, extra, wd, f"ingest.{source}")
    root = resolve_root(source, root, recipe, wd)  # a missing root fails before anything is created
    remember_stage(wd, f"ingest.{source}", recipe, rebuild)
    _log_to_work(wd, f"ingest-{source}")
    ex = _executor(executor, workers, ray_address, int(recipe["ingest"]["workers"]))
    with _bar(f"ingest {source}") as bar:
        summary = ingest(source, wd, recipe, root=root, limit=limit, executor=ex, progress=bar)
    console.print(f"work directory: {wd.root}")
    _report_ingest([summary], strict)


# ------------------------------------------------------------------------------------------ ingest


@ingest_cli.command("scannet")
@guarded
def ingest_scannet(
    root: RootOpt = None,
    work: WorkOpt = None,
    partitions: Annotated[Optional[int], typer.Option("--partitions", min=1, help="Equal-count partitions per scan [default: 4].", show_default=False)] = None,
    config: ConfigOpt = None,
    sets: SetOpt = None,
    workers: WorkersOpt = None,
    limit: LimitOpt = None,
    strict: StrictOpt = False,
    executor: ExecOpt = "local",
    ray_address: RayAddrOpt = None,
    rebuild: RebuildOpt = False,
) -> None:
    """ScanNet v2 scans (sceneSSSS_RR/ with _vh_clean_2.ply + .txt): axis-aligned, cut into partitions."""
    _run_ingest("scannet", work, config, sets, root, workers, limit, strict,
                {"sources.scannet.partitions": partitions}, executor, ray_address, rebuild)


@ingest_cli.command("toscene")
@guarded
def ingest_toscene(
    root: RootOpt = None,
    work: WorkOpt = None,
    variant: Annotated[Optional[str], typer.Option("--variant", help="vanilla, crowd, or auto (from the path) [default: auto].", show_default=False)] = None,
    config: ConfigOpt = None,
    sets: SetOpt = None,
    workers: WorkersOpt = None,
    limit: LimitOpt = None,
    strict: StrictOpt = False,
    executor: ExecOpt = "local",
    ray_address: RayAddrOpt = None,
    rebuild: RebuildOpt = False,
) -> None:
    """TO-Scene tabletop scenes (.npz with coordinates, colours, optional labels)."""
    _run_ingest("toscene", work, config, sets, root, workers, limit, strict, {"sources.toscene.variant": variant},
                executor, ray_address, rebuild)


@ingest_cli.command("objaverse")
@guarded
def ingest_objaverse(
    root: RootOpt = None,
    work: WorkOpt = None,
    annotations: Annotated[Optional[Path], typer.Option("--annotations", help="Objaverse-XL annotations (.parquet or .json).", show_default=False)] = None,
    points: Annotated[Optional[int], typer.Option("--points", min=1, help="Surface samples per object [default: 100000].", show_default=False)] = None,
    license: Annotated[Optional[list[str]], typer.Option("--license", help="Ingest only these licences (repeatable or comma-separated).", show_default=False)] = None,
    up_axis: Annotated[Optional[str], typer.Option("--up-axis", help="Force the up axis (x, y or z) for every file [default: per format].", show_default=False)] = None,
    config: ConfigOpt = None,
    sets: SetOpt = None,
    workers: WorkersOpt = None,
    limit: LimitOpt = None,
    strict: StrictOpt = False,
    executor: ExecOpt = "local",
    ray_address: RayAddrOpt = None,
    rebuild: RebuildOpt = False,
) -> None:
    """A local folder of Objaverse-XL files (glb, gltf, obj+mtl, stl, ply, off) sampled into coloured clouds."""
    licenses = [x.strip() for item in (license or []) for x in item.split(",") if x.strip()] or None
    _run_ingest("objaverse", work, config, sets, root, workers, limit, strict, {
        "sources.objaverse.annotations": str(annotations) if annotations else None,
        "sources.objaverse.points": points,
        "sources.objaverse.licenses": licenses,
        "sources.objaverse.up_axis_override": up_axis,
    }, executor, ray_address, rebuild)


def _csv(values: list[str] | None) -> list[str] | None:
    return [x.strip() for item in (values or []) for x in item.split(",") if x.strip()] or None


@fetch_cli.command("objaverse")
@guarded
def fetch_objaverse_cmd(
    root: Annotated[Optional[Path], typer.Option("--root", help="Objaverse root to fill [default: $MOV3D_OBJAVERSE_ROOT, else WORK/sources/objaverse].", show_default=False)] = None,
    work: WorkOpt = None,
    annotations: Annotated[Optional[Path], typer.Option("--annotations", help="Annotations table (.parquet/.csv/.json with fileIdentifier, source, license, fileType, sha256) [default: objaverse.xl.get_annotations(), cached in ~/.objaverse].", show_default=False)] = None,
    n: Annotated[Optional[int], typer.Option("--n", min=1, help="Select this many objects (a deterministic draw by --seed) [default: all that pass the filters].", show_default=False)] = None,
    seed: Annotated[Optional[int], typer.Option("--seed", help="Seed of the draw; a larger --n keeps a smaller one's objects [default: 0].", show_default=False)] = None,
    sources: Annotated[Optional[list[str]], typer.Option("--sources", help="Only these sources: github, thingiverse, smithsonian, sketchfab (comma-separated) [default: all].", show_default=False)] = None,
    licenses: Annotated[Optional[list[str]], typer.Option("--licenses", help="Only these licences, as the annotations spell them (comma-separated) [default: all].", show_default=False)] = None,
    file_types: Annotated[Optional[list[str]], typer.Option("--file-types", help="Only these file types [default: glb,obj,stl,ply,off: what ingest reads from one file].", show_default=False)] = None,
    ids: Annotated[Optional[Path], typer.Option("--ids", help="Reproduce a given selection: a text file of sha256 or fileIdentifier values (one per line), or another build's annotations.parquet.", show_default=False)] = None,
    retry_failed: Annotated[bool, typer.Option("--retry-failed", help="Try again the objects that failed in an earlier run.")] = False,
    processes: Annotated[Optional[int], typer.Option("--processes", "-j", min=1, help="Download processes (objaverse.xl's pool) [default: 4].", show_default=False)] = None,
    batch_size: Annotated[Optional[int], typer.Option("--batch-size", min=1, help="Objects per objaverse.xl.download_objects call, whole GitHub repositories [default: 64].", show_default=False)] = None,
    strict: StrictOpt = False,
) -> None:
    """Select Objaverse-XL objects from the annotations and download them (resumable) into ROOT/objects/,
    writing the selection as ROOT/annotations.parquet for `mov3d ingest objaverse`."""
    from mov3d.fetch import fetch_objaverse
    from mov3d.fetch.objaverse import summary_lines
    from mov3d.store import WorkDir

    wd = WorkDir.at(work)
    _log_to_work(wd, "fetch-objaverse")
    given = {"seed": seed, "file_types": _csv(file_types), "processes": processes, "batch_size": batch_size}
    with _bar("fetch objaverse", "object") as bar:
        s = fetch_objaverse(wd, root=root, annotations=annotations, n=n, sources=_csv(sources), licenses=_csv(licenses),
                            ids=ids, retry_failed=retry_failed, progress=bar,
                            **{k: v for k, v in given.items() if v is not None})
    for line in summary_lines(s):
        console.print(line)
    if s.failures:
        console.print(f"{sum(s.failures.values())} failures are listed in {wd.failures_manifest}")
    console.print(f"next: mov3d ingest objaverse --work {wd.root}" + (f" --root {s.root}" if root else ""))
    if strict and s.failures:
        raise typer.Exit(1)


@ingest_cli.command("demo")
@guarded
def ingest_demo_cmd(
    work: WorkOpt = None,
    n: Annotated[Optional[int], typer.Option("--n", min=1, help="Objects and tabletops each; rooms = max(1, n//4) x 2 scans [default: 8].", show_default=False)] = None,
    seed: Annotated[Optional[int], typer.Option("--seed", help="Random seed of the procedural data [default: 0].", show_default=False)] = None,
    config: ConfigOpt = None,
    sets: SetOpt = None,
    workers: WorkersOpt = None,
    strict: StrictOpt = False,
    rebuild: RebuildOpt = False,
) -> None:
    """The embedded demo: procedural objects, tabletops and rooms in real formats, ingested (no downloads)."""
    from mov3d.build import remember_stage
    from mov3d.ingest.demo import ingest_demo
    from mov3d.progress import Bars
    from mov3d.store import WorkDir

    wd = WorkDir.at(work)
    recipe = _recipe(config, sets, {"demo.n": n, "demo.seed": seed}, wd, "ingest.demo", default="demo")
    remember_stage(wd, "ingest.demo", recipe, rebuild)
    _log_to_work(wd, "ingest-demo")
    with Bars() as bars:
        summaries = ingest_demo(wd, recipe, workers=workers, progress_factory=lambda src: bars(f"ingest demo/{src}"))
    console.print(f"work directory: {wd.root}")
    _report_ingest(summaries, strict)


# ------------------------------------------------------------------------------------------ render


@cli.command("render")
@guarded
def render_cmd(
    work: WorkOpt = None,
    views: Annotated[Optional[int], typer.Option("--views", min=1, help="Number of views; 5 = the paper's top, front, back, left, right.", show_default=False)] = None,
    view_set: Annotated[Optional[str], typer.Option("--view-set", help="Comma-separated view names, e.g. top,front,back,left,right,top_front_left (docs/cameras.md).", show_default=False)] = None,
    size: Annotated[Optional[int], typer.Option("--size", min=8, max=256, help="Image side in pixels [default: 224].", show_default=False)] = None,
    radius: Annotated[Optional[int], typer.Option("--radius", min=0, help="Splat radius in pixels [default: 1].", show_default=False)] = None,
    val: Annotated[Optional[int], typer.Option("--val", min=0, help="Validation clouds, chosen by a hash of group_id [default: 1000, at most a tenth of the build].", show_default=False)] = None,
    shard_size: Annotated[Optional[int], typer.Option("--shard-size", min=1, help="Samples per shard [default: 1000].", show_default=False)] = None,
    config: ConfigOpt = None,
    sets: SetOpt = None,
    workers: WorkersOpt = None,
    strict: StrictOpt = False,
    executor: ExecOpt = "local",
    ray_address: RayAddrOpt = None,
    rebuild: RebuildOpt = False,
) -> None:
    """Render every cloud into orthographic RGB + depth views and write WebDataset shards. In a work
    directory that was rendered before, the options default to what it was rendered with (WORK/build.json):
    a rerun is a no-op, and other values are refused unless --rebuild."""
    from mov3d.build import remember_stage, render_spec
    from mov3d.render import parse_views
    from mov3d.render.stage import run_render, summary_lines
    from mov3d.store import WorkDir

    wd = WorkDir.at(work)
    if not wd.clouds_manifest.exists():
        raise Mov3dError(f"no clouds manifest in {wd.root}: run `mov3d ingest ...` first (or pass --work)")
    recipe = _recipe(config, sets, {"render.size": size, "render.radius": radius, "render.val": val,
                                    "render.shard_size": shard_size}, wd, "render")
    current = list(recipe["render"]["views"])
    try:
        if view_set:
            names = parse_views(view_set, views)
        elif views is not None and views != len(current):
            names = parse_views(None, views)  # --views 5 alone: the paper's five
        else:
            names = parse_views(current)
    except ValueError as e:
        raise Mov3dError(str(e)) from None
    recipe["render"]["views"] = list(names)
    remember_stage(wd, "render", recipe, rebuild)
    spec, n_val, shard_size = render_spec(recipe)
    _log_to_work(wd, "render")
    ex = _executor(executor, workers, ray_address, int(recipe["render"]["workers"]))
    with _bar("render", "cloud") as bar:
        s = run_render(wd, spec, n_val=n_val, shard_size=shard_size, executor=ex, progress=bar)
    console.print(f"shards in {wd.shards}")
    for line in summary_lines(s):
        console.print(line)
    if strict and s.n_failures:
        raise typer.Exit(1)


# ------------------------------------------------------------------------------------------ train


@train_cli.command("pretrain")
@guarded
def train_pretrain(
    work: WorkOpt = None,
    config: Annotated[Optional[str], typer.Option("--config", "-c", help="Recipe name or .toml path [default: the work directory's pretraining recipe (pretrain_tiny in a `build demo` work dir), else pretrain_geolink].", show_default=False)] = None,
    shards: Annotated[Optional[str], typer.Option("--shards", help="Folder written by `mov3d render`, or a shard URL pattern (pipe:/brace) [default: WORK/shards].", show_default=False)] = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Run folder [default: WORK/runs/pretrain-<recipe>].", show_default=False)] = None,
    sets: SetOpt = None,
    resume: ResumeOpt = False,
    rebuild: RunRebuildOpt = False,
    max_steps: Annotated[Optional[int], typer.Option("--max-steps", min=1, help="Stop early at this global step; the schedule keeps the recipe's length, so a rerun continues it exactly.", show_default=False)] = None,
) -> None:
    """Pretrain the GeoLink encoder (or an ablation) on WebDataset shards; writes checkpoints, TensorBoard logs,
    reconstructions and RUN/encoder.safetensors. Rerun the same command to continue (a finished run: nothing
    to do); other parameters on an existing run are refused unless --rebuild."""
    from mov3d.store import WorkDir
    from mov3d.train.pretrain import run_pretrain
    from mov3d.train.runs import prepare_run, stage_recipe

    wd = WorkDir.at(work)
    name = config or stage_recipe(wd, "pretrain_recipe", "pretrain_geolink")
    recipe = _recipe(name, sets)
    shard_spec = shards or str(wd.shards)
    if not shards and not wd.shards.exists():
        raise Mov3dError(f"no shards at {wd.shards}: run `mov3d render` first, or pass --shards")
    run = out or wd.root / "runs" / f"pretrain-{Path(name).stem.removeprefix('pretrain_')}"
    inputs = {"shards": Path(shard_spec).resolve() if Path(shard_spec).is_dir() else shard_spec}
    resume = prepare_run(run, "pretrain", recipe, inputs, resume=resume, rebuild=rebuild)
    with _bar("pretrain", "step", batch=int(recipe["pretrain"]["batch_size"]), main_rank_only=True) as bar:
        s = run_pretrain(shard_spec, run, recipe, resume=resume, progress=bar, max_steps=max_steps)
    if s.first_loss is None:
        console.print(f"pretrain: the run is complete ({s.steps} steps); nothing to do")
    else:
        console.print(f"pretrain: steps {s.start_step} -> {s.steps}; loss {s.first_loss:.4f} -> {s.last_loss:.4f}; "
                      f"{s.samples_per_s:.1f} samples/s; {s.corrupt} corrupt samples skipped")
    if s.steps < s.schedule_steps:
        console.print(f"pretrain: stopped at step {s.steps} of the schedule's {s.schedule_steps}; rerun to continue it")
    for w in s.warnings:
        console.print(f"warning: {w}")
    console.print(f"run folder: {run}  (TensorBoard: tensorboard --logdir {run / 'tb'})")
    console.print(f"encoder: {s.encoder}")


@train_cli.command("finetune")
@guarded
def train_finetune(
    demos: Annotated[Optional[Path], typer.Option("--demos", help="Demonstrations folder (mov3d demos generate, or RLBench episodes) [default: WORK/demos].", show_default=False)] = None,
    encoder: Annotated[str, typer.Option("--encoder", help="RUN/encoder.safetensors, scratch (random-init GeoLink), or none (RVT alone).")] = "none",
    work: WorkOpt = None,
    config: Annotated[Optional[str], typer.Option("--config", "-c", help="Recipe [default: the work directory's finetuning recipe (finetune_tiny in a `build demo` work dir), else finetune_metaworld].", show_default=False)] = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Run folder [default: WORK/runs/finetune-<encoder>].", show_default=False)] = None,
    sets: SetOpt = None,
    resume: ResumeOpt = False,
    rebuild: RunRebuildOpt = False,
    max_steps: Annotated[Optional[int], typer.Option("--max-steps", min=1, help="Stop after this many steps.", show_default=False)] = None,
) -> None:
    """Train the RVT-style multiview policy (fused with a GeoLink encoder, a random one, or none) on demos.
    Rerun the same command to continue (a finished run: nothing to do)."""
    from mov3d.store import WorkDir
    from mov3d.train.finetune import run_finetune
    from mov3d.train.runs import finetune_complete, prepare_run, stage_recipe

    wd = WorkDir.at(work)
    recipe = _recipe(config or stage_recipe(wd, "finetune_recipe", "finetune_metaworld"), sets)
    if demos is None:
        demos = wd.root / "demos"
        if not demos.is_dir():
            raise Mov3dError(f"no demonstrations at {demos}: run `mov3d demos generate` (it writes there), "
                             f"or pass --demos DIR")
    tag = encoder.split(":")[0] if encoder in ("none", "scratch") or encoder.startswith("scratch:") else "pretrained"
    run = out or wd.root / "runs" / f"finetune-{tag}"
    inputs = {"demos": Path(demos).resolve(), "encoder": Path(encoder).resolve() if tag == "pretrained" else encoder}
    resume = prepare_run(run, "finetune", recipe, inputs, resume=resume, rebuild=rebuild)
    total = min(int(recipe["finetune"]["steps"]), int(max_steps or recipe["finetune"]["steps"]))
    if resume and finetune_complete(run, total):
        console.print(f"finetune: the run is complete ({total} steps); nothing to do")
        console.print(f"policy: {run / 'policy.safetensors'} (+ policy.json)")
        return
    with _bar("finetune", "step", batch=int(recipe["finetune"]["batch_size"])) as bar:
        s = run_finetune(demos, run, recipe, encoder, resume=resume, progress=bar, max_steps=max_steps)
    if s.failures:
        console.print(f"{len(s.failures)} demonstration episode(s) skipped (rows in "
                      f"{run / 'failures.parquet'}), e.g. {s.failures[0]['path']}: {s.failures[0]['error_type']}: "
                      f"{s.failures[0]['message']}", style="yellow")
    if s.losses:
        console.print(f"finetune: steps {s.start_step} -> {s.steps}; loss {s.losses[0][1]:.3f} -> {s.losses[-1][1]:.3f}")
    if s.offline:
        console.print(f"held-out demos: translation error {100 * s.offline['translation_error_m']:.1f} cm, "
                      f"gripper accuracy {100 * s.offline['gripper_accuracy']:.0f}% ({s.offline['samples']} keyframes)")
    console.print(f"policy: {run / 'policy.safetensors'} (+ policy.json)")


@demos_cli.command("generate")
@guarded
def demos_generate(
    out: Annotated[Optional[Path], typer.Option("--out", help="Demonstrations folder to write [default: WORK/demos, where `train finetune` looks].", show_default=False)] = None,
    work: WorkOpt = None,
    sim: SimOpt = "metaworld",
    tasks: TasksOpt = DEFAULT_TASKS,
    episodes: Annotated[int, typer.Option("--episodes", min=1, help="Successful episodes per task.")] = 10,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the episode sequence.")] = 0,
) -> None:
    """Run Meta-World's scripted experts, keep successful episodes, store keyframes (RLBench-like layout)."""
    from mov3d.sim import require_sim
    from mov3d.store import WorkDir

    require_sim(sim)
    from mov3d.sim.generate import generate_demos

    out = out or WorkDir.at(work).root / "demos"
    with _bar("demos", "episode") as bar:
        s = generate_demos(_task_list(tasks), episodes, out, seed=seed, progress=bar)
    for t, n in s.episodes.items():
        console.print(f"{t}: {n} episodes, {s.keyframes[t]:.1f} keyframes each")
    console.print(f"{s.skipped} already present, {s.discarded} unsuccessful expert runs discarded; demos in {out}")


def _task_list(tasks: str) -> list[str]:
    return [t.strip() for t in tasks.split(",") if t.strip()]


@demos_cli.command("scenes")
@guarded
def demos_scenes(
    out: Annotated[Path, typer.Option("--out", help="Folder of TO-Scene-style .npz scenes to write.")],
    sim: SimOpt = "metaworld",
    tasks: Annotated[str, typer.Option("--tasks", help="Comma-separated Meta-World tasks, or all (MT50).")] = "all",
    per_task: Annotated[int, typer.Option("--per-task", min=1, help="Scenes per task.")] = 8,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the scene states.")] = 0,
) -> None:
    """Randomised Meta-World tabletop scenes back-projected from RGB-D (a coloured pretraining corpus; ingest
    them with `mov3d ingest toscene --root OUT --variant vanilla`)."""
    from mov3d.sim import require_sim

    require_sim(sim)
    from mov3d.sim.scenes import write_scenes

    names = None if tasks.strip() == "all" else _task_list(tasks)
    with _bar("scenes", "scene") as bar:
        s = write_scenes(out, names, per_task, seed, progress=bar)
    pts = f", {sum(s.points) // len(s.points):,} points each on average" if s.points else ""
    console.print(f"{s.written} scenes written, {s.skipped} already present{pts}; scenes in {out}")
    for task, msg in s.failures.items():
        console.print(f"{task} skipped: {msg}", style="red")
    if s.failures:
        raise typer.Exit(1)


@demos_cli.command("info")
@guarded
def demos_info(root: Annotated[Path, typer.Argument(help="A demonstrations folder (mov3d's or RLBench's), one task's folder, or one episode folder.")]) -> None:
    """List tasks, episodes and keyframes of a demonstrations folder (reads RLBench pickles safely); an episode
    that does not read is one row naming its folder and the error, and the listing goes on."""
    from mov3d.demos.format import demos_summary
    from mov3d.stats.tables import rich_table

    s = demos_summary(root)
    for t, n, k, ext in s.tasks:
        span = ", ".join(f"{a} {ext[0][i]:.2f}..{ext[1][i]:.2f}" for i, a in enumerate("xyz")) if ext is not None else "-"
        console.print(f"{t}: {n} episodes, {k:.1f} keyframes each; keyframe targets {span} m")
    if s.failures:
        console.print(rich_table("episodes that do not read", ("episode", "error", "message"),
                                 [(f["path"], f["error_type"], f["message"]) for f in s.failures], numeric=()))
    if not s.tasks and not s.failures:
        raise Mov3dError(s.hint)
    if s.failures:
        raise typer.Exit(1)


@cli.command("eval")
@guarded
def eval_cmd(
    policy: Annotated[Optional[str], typer.Option("--policy", help="A finetune run folder, expert, keyframe-expert (the expert's keyframes replayed once through the policy's controller: is the task feasible for it), noop, or open-loop:DEMOS (each task's average demo, executed blind); comma-separated [default: the newest finetune run in WORK/runs].", show_default=False)] = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Folder for results.csv / results.md (and videos) [default: WORK/eval].", show_default=False)] = None,
    work: WorkOpt = None,
    sim: SimOpt = "metaworld",
    tasks: Annotated[Optional[str], typer.Option("--tasks", help=f"Comma-separated Meta-World tasks [default: the tasks the first policy was trained on, else {DEFAULT_TASKS}].", show_default=False)] = None,
    episodes: Annotated[int, typer.Option("--episodes", min=1, help="Seeded episodes per task.")] = 25,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the evaluation episodes (same seed, same episodes).")] = 0,
    blank: Annotated[bool, typer.Option("--blank", help="Feed the policy blank images (control: must fall to no-op).")] = False,
    baselines: Annotated[bool, typer.Option("--baselines/--no-baselines", help="Also evaluate the expert and no-op.")] = True,
    video: Annotated[int, typer.Option("--video", min=0, help="Write videos of the policy views for this many episodes per task.")] = 0,
    perturb: Annotated[str, typer.Option("--perturb", help="COLOSSEUM factors, comma-separated, evaluated one at a time: none, mo_color, mo_texture, mo_size, ro_color, ro_texture, table_color, table_texture, light_color, distractor, background_texture, camera_pose, all (every factor at once).")] = "none",
    textures: Annotated[Optional[Path], typer.Option("--textures", help="A folder of images for the texture factors [default: procedural textures].", show_default=False)] = None,
    first_episode: Annotated[int, typer.Option("--first-episode", help="Index of the first episode (episode e resets with seed 1,000,000 + e; a policy's demonstration layouts are refused).")] = 0,
) -> None:
    """Success rates with 95% Wilson intervals, per task and on average, beside the expert's and no-op's."""
    from mov3d.sim import require_sim
    from mov3d.store import WorkDir
    from mov3d.train.runs import latest_finetune_run, run_tasks

    require_sim(sim)
    import time

    from mov3d.sim.evaluate import evaluate, is_control, write_tables
    from mov3d.sim.perturb import load_user_textures, parse_conditions
    from mov3d.sim.perturb_report import write_perturbation_figure
    from mov3d.sim.results import policy_identity, write_results_json

    conditions = parse_conditions(perturb)
    images = load_user_textures(textures)
    wd = WorkDir.at(work)
    if policy is None:
        latest = latest_finetune_run(wd)
        if latest is None:
            raise Mov3dError(f"no finetune run under {wd.root / 'runs'}: run `mov3d train finetune` first, "
                             f"or pass --policy RUN (or expert, noop)")
        policy = str(latest)
        console.print(f"policy: {latest} (the newest finetune run)")
    out = out or wd.root / "eval"
    specs = [p.strip() for p in policy.split(",") if p.strip()]
    learned = [p for p in specs if not is_control(p)]
    task_list = _task_list(tasks) if tasks else (run_tasks(Path(learned[0])) if learned else []) or _task_list(DEFAULT_TASKS)
    if baselines:
        specs += [b for b in ("expert", "noop") if b not in specs]
    results, timing, figure_policy, idents = {}, {}, None, []
    with _bar("eval", "episode") as bar:
        bar.set_total(len(specs) * len(conditions) * len(task_list) * episodes)
        for spec in specs:
            control = is_control(spec)
            ident = policy_identity(spec, blank and not control)
            label = ident["label"]
            t0, results[label] = time.perf_counter(), []
            for cond in conditions:
                results[label] += evaluate(spec, task_list, episodes, seed, blank=blank and not control,
                                           progress=bar, video=video, video_dir=out / "videos", perturbation=cond,
                                           textures=images, first_episode=first_episode)
            n = sum(r.episodes for r in results[label])
            timing[label] = (time.perf_counter() - t0) / max(n, 1)
            idents.append({**ident, "wall_s_per_episode": round(timing[label], 3)})
            if not control and figure_policy is None:
                figure_policy = spec  # the figure shows the first learned policy's views
    csv_path, md_path = write_tables(results, out)
    write_results_json(out, idents, list(results.values()), seed, first_episode, episodes, task_list)
    console.print(md_path.read_text())  # the console has no markup: labels such as "RUN [blank]" print as they are
    console.print("wall seconds per evaluated episode (task setup included): " + ", ".join(f"{k} {v:.2f} s" for k, v in timing.items()))
    if any(c != "none" for c in conditions):
        fig = write_perturbation_figure(out / "perturbations.png", task_list, conditions, seed, figure_policy, images)
        console.print(f"figure: {fig}")
    console.print(f"tables: {csv_path}, {md_path}")


@cli.command("eval-table")
@guarded
def eval_table_cmd(
    results: Annotated[list[Path], typer.Argument(help="results.csv files (or folders holding one) of `mov3d eval --perturb`.")],
    out: Annotated[Optional[Path], typer.Option("--out", help="Also write the table to this markdown file.", show_default=False)] = None,
) -> None:
    """COLOSSEUM's Fig. 1b: success per condition and perturbation, training seeds (policies named <condition>-s<seed>) pooled;
    then each condition's drop from clean against the first condition's, paired over training seeds (t-interval, minimal detectable difference)."""
    from mov3d.sim.perturb_report import pooled_perturbation_table
    from mov3d.store.atomic import atomic_write_bytes

    paths = [p / "results.csv" if p.is_dir() else p for p in results]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise Mov3dError(f"no results.csv at {', '.join(missing)}: run `mov3d eval --perturb ...` first")
    table = pooled_perturbation_table(paths)
    console.print(table)
    if out is not None:
        atomic_write_bytes(out, table.encode())
        console.print(f"table: {out}")


@cli.command("results")
@guarded
def results_cmd(
    evals: Annotated[list[Path], typer.Argument(help="mov3d eval output folders (each holds results.json).")],
    out: Annotated[Path, typer.Option("--out", help="Folder for results.md, results.csv and paired.csv.")],
) -> None:
    """The experiment's tables from several eval outputs: per-task success with Wilson intervals, per-seed
    averages, paired differences over training seeds (t-interval, p, minimal detectable difference)."""
    from mov3d.sim.results import write_results

    md, conds = write_results(evals, out)
    console.print(md.read_text(), markup=False, highlight=False)
    console.print(f"{len(conds)} conditions; tables: {md}, {out / 'results.csv'}, {out / 'paired.csv'}")


# ------------------------------------------------------------------------------------------ stats


@cli.command("stats")
@guarded
def stats_cmd(
    work: WorkOpt = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Folder for pictures and report.html [default: WORK/stats].", show_default=False)] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print machine-readable JSON instead of tables.")] = False,
    config: Annotated[Optional[str], typer.Option("--config", "-c", help="Recipe whose [targets] the build is compared with [default: the recipe the work directory was built with, else 3dmov].", show_default=False)] = None,
) -> None:
    """What is in a build (manifests and shards only, no re-rendering): clouds per source and variant, points per
    cloud, bbox extents, licences, splits, shards, failures; histograms, a contact sheet, thumbnails and report.html."""
    import json

    from mov3d.stats import summarize
    from mov3d.stats.tables import rich_table
    from mov3d.stats.report import write_report
    from mov3d.store import WorkDir

    wd = WorkDir.at(work)
    if not wd.manifests.exists():
        raise Mov3dError(f"no manifests under {wd.root}: run `mov3d ingest ...` first (or pass --work)")
    targets = _recipe(config, None, work=wd)["targets"]  # the recipe the work dir was built with
    s = summarize(wd)
    paths = write_report(wd, s, out or wd.root / "stats", targets)
    if as_json:
        console.print_json(json.dumps({**s.to_dict(targets), **json.loads(paths["summary"].read_text())}))
        return
    cols = ("source", "variant", "clouds", "points min", "median", "max", "median extent", "target", "missing")
    rows = []
    for row in s.against_targets(targets):
        key = (row["source"], row["variant"])
        pts = s.points.get(key, ("-", "-", "-"))
        ext = f"{s.extent[key]:.2f}" if key in s.extent else "-"
        rows.append((row["source"], row["variant"] or "-", row["clouds"], *pts, ext, row.get("target", ""),
                     row.get("missing", "")))
    rows.append(("total", "", s.total_clouds, "", "", "", "", "", ""))
    console.print(rich_table(f"clouds in {wd.root}", cols, rows, numeric=cols[2:]))
    console.print(rich_table("licences", ("licence", "clouds"), s.licenses.most_common()))
    console.print(rich_table("splits", ("split", "samples"), sorted(s.splits.items())))
    console.print(f"shards: {s.shards['count']} ({s.shards['samples']} samples, {s.shards['bytes'] / 1e6:.1f} MB)")
    if s.failures:
        console.print(rich_table("failures", ("stage", "type", "count", "example"),
                                 [(stage, et, n, s.failure_examples[(stage, et)])
                                  for (stage, et), n in sorted(s.failures.items())], numeric=("count",)))
    else:
        console.print("no failures")
    _print_quality(json.loads(paths["summary"].read_text()))
    console.print(f"report: {paths['report']}")


def _print_quality(doc: dict) -> None:
    """stats: warnings by kind and view holes per source (from summary.json)."""
    from mov3d.stats.tables import rich_table

    if doc.get("warnings"):
        console.print(rich_table("warnings", ("source", "kind", "clouds", "example"),
                                 [(w["source"], w["kind"], w["count"], w["example"]) for w in doc["warnings"]],
                                 numeric=("clouds",)))
    holes = doc.get("holes", {})
    if holes.get("per_source"):
        console.print(rich_table(
            f"view holes (worst view per sample; flagged above {holes['threshold']:.0%})",
            ("source", "samples", "median", "p95", "max", "flagged"),
            [(src, d["samples"], f"{d['median']:.2%}", f"{d['p95']:.2%}", f"{d['max']:.2%}", d["above_threshold"])
             for src, d in holes["per_source"].items()]))
        for f in holes["flagged_samples"][:10]:
            console.print(f"  flagged: {f['sample_id']} {f['view']} {f['hole_fraction']:.2%}")


@cli.command("failures")
@guarded
def failures_cmd(
    work: WorkOpt = None,
    stage: Annotated[Optional[str], typer.Option("--stage", help="Only this stage (ingest, render).", show_default=False)] = None,
) -> None:
    """Every failed input, one tab-separated line each: stage, source, path, error type, reason
    (from manifests/failures.parquet)."""
    from mov3d.stats.quality import iter_failures
    from mov3d.store import WorkDir

    wd = WorkDir.at(work)
    n = 0
    for row in iter_failures(wd, stage):
        typer.echo(f"{row['stage']}\t{row['source']}\t{row['path']}\t{row['error_type']}\t{row['message']}")
        n += 1
    console.print(f"{n} failures" + (f" at stage {stage}" if stage else ""))


@cli.command("verify")
@guarded
def verify_cmd(work: WorkOpt = None) -> None:
    """Re-read every shard: sha256 against shards.parquet, every member decodes, counts match the manifests,
    no sample in two splits. Exits 1 with the list of problems."""
    from mov3d.stats.verify import verify
    from mov3d.store import WorkDir

    wd = WorkDir.at(work)
    counts: dict = {}
    with _bar("verify", "shard") as bar:
        problems = verify(wd, progress=bar, counts=counts)
    if problems:
        for p in problems:
            console.print(f"problem: {p}")
        console.print(f"{len(problems)} problems in {wd.root}")
        raise typer.Exit(1)
    console.print(f"{wd.root}: every shard verified: {counts['shards']} shards, {counts['samples']} samples, "
                  f"{counts['bytes']:,} bytes ({counts['bytes'] / 1e6:.1f} MB)")


@cli.command("licenses")
@guarded
def licenses_cmd(
    work: WorkOpt = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="CSV listing [default: WORK/licenses.csv]; a .md summary is written beside it.", show_default=False)] = None,
) -> None:
    """Licence counts and, per sample, its source, identifier and licence (to publish a build lawfully)."""
    from mov3d.stats.licenses import write_licenses
    from mov3d.store import WorkDir

    wd = WorkDir.at(work)
    counts, csv_path, md_path = write_licenses(wd, out or wd.root / "licenses.csv")
    for (src, lic), n in sorted(counts.items()):
        console.print(f"{src}: {n} × {lic}")
    console.print(f"listing: {csv_path}; summary: {md_path}")


@cli.command("build")
@guarded
def build_cmd(
    recipe: Annotated[str, typer.Argument(help="Recipe name (demo, 3dmov, 3dmov_no_scannet, ...) or .toml path.")],
    work: WorkOpt = None,
    sets: SetOpt = None,
    workers: WorkersOpt = None,
    executor: ExecOpt = "local",
    ray_address: RayAddrOpt = None,
    rebuild: RebuildOpt = False,
) -> None:
    """Run ingest -> render (-> pretrain) as the recipe's [build] table says, resumable stage by stage. The
    work directory remembers the recipe and each stage's parameters (WORK/build.json): later commands there
    default to them, and a stage rerun with other parameters is refused unless --rebuild."""
    from mov3d.build import check_build, run_build
    from mov3d.progress import Bars
    from mov3d.store import WorkDir

    r = _recipe(recipe, sets)
    wd = WorkDir.at(work)
    check_build(r, wd)  # a wrong key or a missing root fails here, before any work
    _log_to_work(wd, "build")
    ex = _executor(executor, workers, ray_address, int(r["ingest"]["workers"]))
    with Bars() as bars:
        rep = run_build(r, wd, progress_factory=bars, executor=ex, rebuild=rebuild,
                        on_stage=lambda s: console.print(f"[build] {s}"))
    from mov3d.ingest import summary_lines as ingest_lines
    from mov3d.render.stage import summary_lines as render_lines

    for stage, res in rep.stages:
        if stage == "ingest":
            for s in res:
                for line in ingest_lines(s):
                    console.print(line)
        elif stage == "render":
            for line in render_lines(res):
                console.print(line)
        else:
            console.print(f"pretrain: {res.steps} steps; encoder {res.encoder}")
    console.print(f"work directory: {wd.root}")


app = cli

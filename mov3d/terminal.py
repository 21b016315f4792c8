"""The CLI's frame: the ``mov3d`` app, its command groups and global options, and where its output goes and how it
looks (``mov3d.cli`` holds the commands; the library never prints, this renders).

- ``console`` (stdout: tables and results, printed as they are: no markup, piped output never wrapped) and
  ``err_console`` (stderr: log records, errors);
- ``guarded``: a command's exceptions as one line (``error: ...``; exit 2 for errors the user can fix, 1 for
  anything unexpected, 130 for Ctrl-C with a hint to rerun); ``--debug`` shows the traceback;
- ``setup_logging``: the ``mov3d`` logger on stderr at the chosen level; progress lines (logger
  ``mov3d.progress``, written off a terminal) always show;
- ``bar``: the renderer of the library's ``mov3d.progress.Progress`` for one long step (``Stages`` renders work
  made of parts); ``show``: a library summary's lines, printed;
- the options several commands share (``WorkOpt``, ``ConfigOpt``, ...), and the small parsers of option values
  (``split``, ``csv_list``) and of recipes/executors (``resolve``, ``stage_executor``) every command calls the same way.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console

from mov3d import __version__
from mov3d.demos import bagfile as _bag  # the import options' defaults: realsense2_camera's topics
from mov3d.errors import Mov3dError
from mov3d.sim import SIMULATORS

console = Console(highlight=False, soft_wrap=True, markup=False)  # text prints as is: "[build]", "[blank]"
if not console.is_terminal:  # piped: tables as wide as their content, never truncated to 80 columns
    console.width = 1000
err_console = Console(stderr=True, highlight=False, soft_wrap=True, markup=False)
STATE = {"debug": False}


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
            if STATE["debug"]:
                raise
            err_console.print(f"error: {e}")
            raise typer.Exit(2) from None
        except Exception as e:  # noqa: BLE001 - the CLI's last line of defence
            if STATE["debug"]:
                raise
            err_console.print(f"error: {type(e).__name__}: {e} (run with --debug for the traceback)")
            raise typer.Exit(1) from None

    return wrapper


def setup_logging(level: int) -> None:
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


def show_info_logs() -> None:
    """Log records from INFO up show whatever ``-v`` says (``-vv`` still adds debug): ``mov3d serve``'s line per
    request is its progress."""
    setup_logging(min(STATE.get("level", logging.WARNING), logging.INFO))


def bar(desc: str, unit: str = "file", batch: int | None = None, main_rank_only: bool = False):
    """The progress reporter of one long step: a tqdm bar on a terminal, log lines otherwise (under torchrun,
    with ``main_rank_only``, rank 0 alone reports)."""
    from mov3d.progress import Progress, StepProgress

    if main_rank_only and os.environ.get("RANK", "0") != "0":
        return contextlib.nullcontext(Progress())
    return StepProgress(desc, unit, batch=batch)


def base_help(key: str, what: str | None = None) -> str:
    """``[default: VALUE]`` of base.toml's ``key`` for an option's help — the one source of the default (read once,
    when the CLI is built; ``what``: text in place of the value, e.g. a list's meaning)."""
    from mov3d.config import base_default

    v = base_default(key)
    shown = what if what is not None else (",".join(map(str, v)) if isinstance(v, list) else v)
    return f"[default: {shown}]"


def sims_help(what: str, purpose: str = "demonstrations") -> str:
    """Each simulator's own default ``tasks`` (for ``purpose``) or ``cameras``, for an option's help: "metaworld
    a,b; robosuite c,d" — from the simulators themselves (``mov3d.sim``), never a copy."""
    from mov3d.sim import default_cameras, default_tasks

    get = (lambda n: default_tasks(n, purpose)) if what == "tasks" else default_cameras
    return "; ".join(f"{n} {','.join(get(n))}" for n in SIMULATORS)


def require_sim_option(name: str) -> str:
    from mov3d.sim import require_sim

    try:
        require_sim(name)
    except Mov3dError as e:
        raise typer.BadParameter(str(e)) from None
    return name


def resolve(config: str | None, overrides: list[str] | None, extra: dict | None = None, work=None,
            stage: str | None = None, default: str | None = None) -> dict:
    from mov3d.build import resolve_recipe

    return resolve_recipe(config, overrides, extra, work, stage, default)


def report_ingest(summaries, strict: bool) -> None:
    from mov3d.ingest import report_lines

    show(report_lines(summaries))
    if strict and any(s.n_failures for s in summaries):
        raise typer.Exit(1)


def stage_executor(kind: str, workers: int | None, address: str | None, recipe: dict, section: str):
    from mov3d import build

    return build.stage_executor(recipe, section, kind, workers, address)


def run_ingest(source: str, work: Path | None, config, sets, root, workers, limit, strict, extra: dict,
                executor: str = "local", ray_address: str | None = None, rebuild: bool = False) -> None:
    """The body every ``mov3d ingest SOURCE`` command shares: the recipe (``extra``: the command's own options as
    dotted keys), the stage run with a progress bar, the summary."""
    from mov3d.build import ingest_stage
    from mov3d.store import WorkDir

    wd = WorkDir.at(work)
    r = resolve(config, sets, extra, wd, f"ingest.{source}")
    with bar(f"ingest {source}") as progress:
        summary = ingest_stage(source, wd, r, root=root, limit=limit, progress=progress, rebuild=rebuild,
                               executor=stage_executor(executor, workers, ray_address, r, "ingest"))
    console.print(f"work directory: {wd.root}")
    report_ingest([summary], strict)


def csv_list(values: list[str] | None) -> list[str] | None:
    return [x.strip() for item in (values or []) for x in item.split(",") if x.strip()] or None


def split(items: str | None) -> list[str] | None:
    """``"a, b,c"`` -> ``["a", "b", "c"]``; None (option not given) stays None."""
    return None if items is None else [t.strip() for t in items.split(",") if t.strip()]


def show(lines) -> None:
    """Print a library summary's lines (text as it is, rich tables drawn)."""
    for line in lines:
        console.print(line)


def print_json(doc) -> None:
    """Print ``doc`` as indented JSON on stdout, nothing else (for ``--json`` and ``mov3d predict``)."""
    import json

    typer.echo(json.dumps(doc, indent=1))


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
SimOpt = Annotated[str, typer.Option("--sim", help=f"Simulator: {', '.join(SIMULATORS)} (docs/simulators.md).", callback=lambda v: require_sim_option(v))]
SimOrPolicyOpt = Annotated[Optional[str], typer.Option("--sim", help=f"Simulator: {', '.join(SIMULATORS)} (docs/simulators.md) [default: the one the first learned policy was trained in, else metaworld].", show_default=False, callback=lambda v: v if v is None else require_sim_option(v))]
RootOpt = Annotated[Optional[Path], typer.Option("--root", help="Dataset root [default: $MOV3D_<SOURCE>_ROOT, else the recipe's sources.<source>.root].", show_default=False)]

# what `mov3d demos import` and `mov3d predict` read from a recording: None = mov3d.demos.ros.ImportOptions's default
ColorTopicOpt = Annotated[Optional[str], typer.Option("--color-topic", help=f"Colour images: sensor_msgs/Image (rgb8, bgr8) or CompressedImage (JPEG/PNG) [default: {_bag.COLOR_TOPIC}].", show_default=False)]
DepthTopicOpt = Annotated[Optional[str], typer.Option("--depth-topic", help=f"Depth aligned to colour: 16UC1 (mm) or 32FC1 (m); 0 or NaN = no reading [default: {_bag.DEPTH_TOPIC}].", show_default=False)]
InfoTopicOpt = Annotated[Optional[str], typer.Option("--info-topic", help=f"sensor_msgs/CameraInfo of the colour camera (K; its frame_id is the optical frame) [default: {_bag.INFO_TOPIC}].", show_default=False)]
BaseFrameOpt = Annotated[Optional[str], typer.Option("--base-frame", help="The robot's base frame, the episode's world frame [default: base_link].", show_default=False)]
CalibrationOpt = Annotated[Optional[Path], typer.Option("--calibration", help="A hand-eye calibration placing the camera, for a recording without a tf chain to it: a 4x4 text matrix (base to optical frame), JSON/YAML translation + rotation x y z w, easy_handeye's YAML or easy_handeye2's .calib (docs/robot.md, 'The calibration file').", show_default=False)]
DepthScaleOpt = Annotated[Optional[float], typer.Option("--depth-scale", help="Metres per depth unit [default: 0.001 for 16UC1, 1 for 32FC1].", show_default=False)]
KeyframesOpt = Annotated[Optional[str], typer.Option("--keyframes", help=f"The keyframe rule: pause (gripper changes, pauses, the last step) or via (also via-points where the path bends, and the gripper acting where the arm rests; docs/robot.md) {base_help('demonstrations.keyframes')}.", show_default=False)]
MaxSkewOpt = Annotated[Optional[float], typer.Option("--max-skew", help="Seconds a colour and a depth frame's header stamps may differ to be paired [default: 0.02].", show_default=False)]


def import_options(**given):
    """``mov3d demos import`` / ``mov3d predict`` options as the library's ``ImportOptions`` (an option not given
    keeps the library's default: one place for each)."""
    from mov3d.demos.ros import ImportOptions

    return ImportOptions(**{k: v for k, v in given.items() if v is not None})

cli = typer.Typer(name="mov3d", help="Build 3D multiview pretraining datasets (3D-MOV) and train HyperMVP-style "
                  "models on them.", no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                  rich_markup_mode=None,  # help texts are plain: "[default: ...]" and "[build]" stay literal
                  context_settings={"help_option_names": ["-h", "--help"]})


def _group(name: str, help: str) -> typer.Typer:
    sub = typer.Typer(help=help, no_args_is_help=True, rich_markup_mode=None)
    cli.add_typer(sub, name=name)
    return sub


ingest_cli = _group("ingest", "Turn real 3D sources into the cloud store and its Parquet manifests.")
train_cli = _group("train", "Pretrain GeoLink on shards; finetune a policy on demonstrations.")
demos_cli = _group("demos", "Demonstrations: generate them in a simulator, import a robot's recordings or a LeRobotDataset, inspect a folder (mov3d's or RLBench's).")
fetch_cli = _group("fetch", "Download a source's files (the only commands that use the network; optional).")

def _print_version(given: bool) -> None:
    """``--version``: eager, so it answers before click asks for a command."""
    if given:
        console.print(f"mov3d {__version__}")
        raise typer.Exit()


@cli.callback()
def main(
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks for errors.")] = False,
    verbose: Annotated[int, typer.Option("--verbose", "-v", count=True, help="More log output (-v info, -vv debug).")] = 0,
    version: Annotated[bool, typer.Option("--version", help="Print the version and exit.", is_eager=True,
                                          callback=lambda v: _print_version(v))] = False,
) -> None:
    """mov3d: ingest -> render -> shards -> pretrain -> finetune -> eval -> stats."""
    STATE["debug"] = debug
    level = logging.DEBUG if verbose >= 2 else logging.INFO if verbose == 1 else logging.WARNING
    STATE["level"] = level
    setup_logging(level)
    from mov3d.progress import show_warnings_once

    show_warnings_once()

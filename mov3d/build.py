"""``mov3d build RECIPE``: ingest -> render (-> pretrain) as a recipe says, resumable stage by stage.

The recipe's ``[build]`` table names the stages and the sources; every root and key is checked before any
work starts (a wrong key or a missing root fails at once with its name). Each stage is itself resumable and a
no-op when current, so ``build`` run twice does nothing the second time.

The work directory remembers what built it (``WORK/build.json``, mov3d.store.record): the recipe, and per stage
the keys that decide its outputs (``stage_params``). A stage run again with other parameters on outputs that
exist is refused unless ``rebuild`` (the CLI's ``--rebuild``); ``mov3d render`` / ``ingest`` run with no
options take the recorded values, so a rerun as typed is a no-op.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from mov3d.errors import ConfigError, Mov3dError
from mov3d.progress import stage_of
from mov3d.store.layout import WorkDir
from mov3d.store.record import build_record_path, check_and_record, flatten

log = logging.getLogger(__name__)
STAGES = ("ingest", "render", "pretrain")


@dataclass
class BuildReport:
    stages: list = field(default_factory=list)  # (stage, summary object)


# the render keys that decide the shards' bytes and layout (render.workers does not)
RENDER_KEYS = ("views", "size", "radius", "max_radius", "hole_target", "margin", "background", "png_level", "val",
               "shard_size")


def stage_params(stage: str, recipe: dict) -> dict:
    """The dotted recipe keys of ``stage`` (``render``, ``ingest.<source>``, ``ingest.demo``) that its outputs
    depend on: what ``build.json`` records and a rerun is compared with."""
    if stage == "render":
        return {f"render.{k}": recipe["render"][k] for k in RENDER_KEYS}
    if stage == "ingest.demo":
        sections = ("demo", "ingest.max_points", "sources")
    else:
        sections = (f"sources.{stage.removeprefix('ingest.')}", "ingest.max_points")
    out = flatten(recipe, sections)
    return {k: v for k, v in out.items() if not k.endswith(".root")}


def _has_outputs(work: WorkDir, stage: str) -> bool:
    if stage == "render":
        return (work.manifests / "shards.parquet").exists()
    if not work.clouds_manifest.exists():
        return False
    import pyarrow.parquet as pq

    sources = set(pq.read_table(work.clouds_manifest, columns=["source"]).column("source").to_pylist())
    return bool(sources) if stage == "ingest.demo" else stage.removeprefix("ingest.") in sources


def remember_stage(work: WorkDir, stage: str, recipe: dict, rebuild: bool = False, is_build: bool = False) -> bool:
    """Check ``recipe``'s parameters of ``stage`` against what built ``work`` and record them (see
    mov3d.store.record.check_and_record); raises ParamsChanged when they differ on existing outputs."""
    what = f"the shards in {work.root}" if stage == "render" else f"the {stage.removeprefix('ingest.')} clouds in {work.root}"
    return check_and_record(build_record_path(work), stage, stage_params(stage, recipe),
                            has_outputs=_has_outputs(work, stage), rebuild=rebuild, what=what,
                            recipe=recipe.get("recipe", {}).get("name"),
                            extra={"recipe": recipe["recipe"]["name"]} if is_build else None)


def resolve_recipe(config: str | None, overrides: list[str] | None = None, options: dict | None = None, work=None,
                   stage: str | None = None, default: str | None = None) -> dict:
    """The recipe a command runs with: ``--config`` (else the command's own ``default``, else the recipe ``work``
    was built with, else 3dmov) <- the parameters ``work`` recorded for ``stage`` (only without ``--config``) <-
    ``--set`` overrides <- the command's own options (``options``: dotted keys, None = not given)."""
    from mov3d.config import apply_options, load_recipe
    from mov3d.store.record import recorded_defaults, work_recipe

    recorded = None
    if work is not None and config is None:
        config = default or work_recipe(work)
        recorded = recorded_defaults(build_record_path(work), stage) if stage else None
    return apply_options(load_recipe(config, list(overrides or []), recorded), options or {})


def stage_executor(recipe: dict, section: str, kind: str = "local", workers: int | None = None,
                   address: str | None = None):
    """The executor of a stage's per-item work: ``kind`` local (``workers``, default the recipe's
    ``<section>.workers``) or ray (``address``)."""
    from mov3d.executor import make_executor

    if kind not in ("local", "ray"):
        raise Mov3dError(f"--executor {kind}: choose local or ray")
    if kind == "ray":
        return make_executor("ray", workers, address=address)
    return make_executor(kind, workers or int(recipe[section]["workers"]))


def ingest_stage(source: str, work: WorkDir, recipe: dict, root=None, limit: int | None = None, executor=None,
                 progress=None, rebuild: bool = False):
    """``mov3d ingest SOURCE``: the root resolved (a missing one fails before anything is created), the stage's
    parameters checked against ``WORK/build.json`` and recorded, then ``mov3d.ingest.ingest``."""
    from mov3d.ingest import ingest, resolve_root

    root = resolve_root(source, root, recipe, work)
    remember_stage(work, f"ingest.{source}", recipe, rebuild)
    work.start_log(f"ingest-{source}")
    return ingest(source, work, recipe, root=root, limit=limit, executor=executor or stage_executor(recipe, "ingest"),
                  progress=progress)


def procedural_stage(work: WorkDir, recipe: dict, workers: int | None = None, progress=None, rebuild: bool = False):
    """``mov3d ingest demo``: the procedural sources written and ingested (``progress``: a stage per source)."""
    from mov3d.ingest.procedural import ingest_procedural

    remember_stage(work, "ingest.demo", recipe, rebuild)
    work.start_log("ingest-demo")
    return ingest_procedural(work, recipe, workers=workers, progress=progress)


def render_stage(work: WorkDir, recipe: dict, views: int | None = None, view_set: str | None = None, executor=None,
                 progress=None, rebuild: bool = False):
    """``mov3d render``: the view set (``view_set`` names, else ``--views 5`` = the paper's five, else the
    recipe's), the stage's parameters checked and recorded, then every cloud rendered into shards."""
    from mov3d.render import parse_views
    from mov3d.render.stage import run_render

    if not work.clouds_manifest.exists():
        raise Mov3dError(f"no clouds manifest in {work.root}: run `mov3d ingest ...` first (or pass --work)")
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
    remember_stage(work, "render", recipe, rebuild)
    spec, n_val, shard_size = render_spec(recipe)
    work.start_log("render")
    return run_render(work, spec, n_val=n_val, shard_size=shard_size,
                      executor=executor or stage_executor(recipe, "render"), progress=progress)


def render_spec(recipe: dict):
    """(RenderSpec, n_val, shard_size) from the recipe's [render] table."""
    from mov3d.render.stage import RenderSpec

    r = recipe["render"]
    try:
        spec = RenderSpec.from_recipe(r)
    except ValueError as e:  # an unknown view name
        raise Mov3dError(str(e)) from None
    return spec, int(r["val"]), int(r["shard_size"])


def check_build(recipe: dict, work: WorkDir | None = None) -> None:
    """Fail before any work: unknown stages/sources, missing roots (option, env var or recipe)."""
    from mov3d.ingest.api import resolve_root

    b = recipe["build"]
    bad = [s for s in b["stages"] if s not in STAGES]
    if bad:
        raise ConfigError(f"build.stages: unknown stage(s) {', '.join(bad)}; known: {', '.join(STAGES)}")
    bad = [s for s in b["sources"] if s not in ("objaverse", "scannet", "toscene")]
    if bad:
        raise ConfigError(f"build.sources: unknown source(s) {', '.join(bad)}")
    if "ingest" in b["stages"] and not b["demo"]:
        for s in b["sources"]:
            resolve_root(s, None, recipe, work)
    if "pretrain" in b["stages"]:
        from mov3d.config import load_recipe

        load_recipe(b["pretrain_recipe"])


def run_build(recipe: dict, work: WorkDir, progress=None, executor=None, rebuild: bool = False) -> BuildReport:
    """Run the stages; ``executor`` (local or Ray) runs ingest's and render's per-item work (default: local).
    Every stage's parameters are checked against ``WORK/build.json`` before any work (``rebuild``: redo).
    ``progress`` (``mov3d.progress.Progress``) gets one ``stage(name)`` per part: ``ingest <source>`` (the
    procedural data: ``ingest demo/<source>``), ``render``, ``pretrain``."""
    check_build(recipe, work)  # a wrong key or a missing root fails here, before any work
    work.start_log("build")
    b = recipe["build"]
    if "ingest" in b["stages"]:
        for st in (["ingest.demo"] if b["demo"] else [f"ingest.{s}" for s in b["sources"]]):
            remember_stage(work, st, recipe, rebuild, is_build=True)
    if "render" in b["stages"]:
        remember_stage(work, "render", recipe, rebuild, is_build=True)
    rep = BuildReport()
    if "ingest" in b["stages"]:
        if b["demo"]:
            from mov3d.ingest.procedural import ingest_procedural

            rep.stages.append(("ingest", ingest_procedural(work, recipe, progress=progress, executor=executor)))
        else:
            from mov3d.ingest.api import ingest

            for s in b["sources"]:
                rep.stages.append(("ingest", [ingest(s, work, recipe, progress=stage_of(progress, f"ingest {s}"),
                                                     executor=executor)]))
    if "render" in b["stages"]:
        from mov3d.executor import make_executor
        from mov3d.render.stage import run_render

        spec, n_val, shard_size = render_spec(recipe)
        ex = executor or make_executor("local", int(recipe["render"]["workers"]))
        rep.stages.append(("render", run_render(work, spec, n_val=n_val, shard_size=shard_size, executor=ex,
                                                progress=stage_of(progress, "render"))))
    if "pretrain" in b["stages"]:
        from mov3d.config import load_recipe
        from mov3d.train.pretrain import run_pretrain
        from mov3d.train.runs import prepare_run, pretrain_run_dir

        name = b["pretrain_recipe"]
        run = pretrain_run_dir(work, name)
        pt_recipe = load_recipe(name)
        resume = prepare_run(run, "pretrain", pt_recipe, {"shards": work.shards.resolve()}, resume=True, rebuild=rebuild)
        rep.stages.append(("pretrain", run_pretrain(str(work.shards), run, pt_recipe, resume=resume,
                                                    progress=stage_of(progress, "pretrain"))))
    if not rep.stages:
        raise Mov3dError("build.stages is empty: nothing to do")
    return rep


def report_lines(rep: BuildReport) -> list[str]:
    """The summary lines of a build, stage by stage (what ``mov3d build`` prints at the end)."""
    from mov3d.ingest import summary_lines as ingest_lines
    from mov3d.render.stage import summary_lines as render_lines

    lines: list[str] = []
    for stage, res in rep.stages:
        if stage == "ingest":
            lines += [line for s in res for line in ingest_lines(s)]
        elif stage == "render":
            lines += render_lines(res)
        else:
            lines.append(f"pretrain: {res.steps} steps; encoder {res.encoder}")
    return lines

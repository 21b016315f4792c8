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


def run_build(recipe: dict, work: WorkDir, progress_factory=None, on_stage=None, executor=None,
              rebuild: bool = False) -> BuildReport:
    """Run the stages; ``executor`` (local or Ray) runs ingest's and render's per-item work (default: local).
    Every stage's parameters are checked against ``WORK/build.json`` before any work (``rebuild``: redo)."""
    check_build(recipe, work)
    b = recipe["build"]
    if "ingest" in b["stages"]:
        for st in (["ingest.demo"] if b["demo"] else [f"ingest.{s}" for s in b["sources"]]):
            remember_stage(work, st, recipe, rebuild, is_build=True)
    if "render" in b["stages"]:
        remember_stage(work, "render", recipe, rebuild, is_build=True)
    rep = BuildReport()
    bar = progress_factory or (lambda name: None)
    if "ingest" in b["stages"]:
        if b["demo"]:
            from mov3d.ingest.demo import ingest_demo

            if on_stage:
                on_stage("ingest (demo data)")
            rep.stages.append(("ingest", ingest_demo(work, recipe, progress_factory=progress_factory, executor=executor)))
        else:
            from mov3d.ingest.api import ingest

            for s in b["sources"]:
                if on_stage:
                    on_stage(f"ingest {s}")
                rep.stages.append(("ingest", [ingest(s, work, recipe, progress=bar(f"ingest {s}"), executor=executor)]))
    if "render" in b["stages"]:
        from mov3d.executor import make_executor
        from mov3d.render.stage import run_render

        if on_stage:
            on_stage("render")
        spec, n_val, shard_size = render_spec(recipe)
        ex = executor or make_executor("local", int(recipe["render"]["workers"]))
        rep.stages.append(("render", run_render(work, spec, n_val=n_val, shard_size=shard_size, executor=ex,
                                                progress=bar("render"))))
    if "pretrain" in b["stages"]:
        from mov3d.config import load_recipe
        from mov3d.train.pretrain import run_pretrain
        from mov3d.train.runs import prepare_run

        if on_stage:
            on_stage("pretrain")
        name = b["pretrain_recipe"]
        run = work.root / "runs" / f"pretrain-{Path(name).stem.removeprefix('pretrain_')}"
        pt_recipe = load_recipe(name)
        resume = prepare_run(run, "pretrain", pt_recipe, {"shards": work.shards.resolve()}, resume=True, rebuild=rebuild)
        rep.stages.append(("pretrain", run_pretrain(str(work.shards), run, pt_recipe, resume=resume,
                                                    progress=bar("pretrain"))))
    if not rep.stages:
        raise Mov3dError("build.stages is empty: nothing to do")
    return rep

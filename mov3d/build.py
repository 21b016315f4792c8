"""``mov3d build RECIPE``: ingest -> render (-> pretrain) as a recipe says, resumable stage by stage.

The recipe's ``[build]`` table names the stages and the sources; every root and key is checked before any
work starts (a wrong key or a missing root fails at once with its name). Each stage is itself resumable and a
no-op when current, so ``build`` run twice does nothing the second time.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from mov3d.errors import ConfigError, Mov3dError
from mov3d.store.layout import WorkDir

log = logging.getLogger(__name__)
STAGES = ("ingest", "render", "pretrain")


@dataclass
class BuildReport:
    stages: list = field(default_factory=list)  # (stage, summary object)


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


def run_build(recipe: dict, work: WorkDir, progress_factory=None, on_stage=None, executor=None) -> BuildReport:
    """Run the stages; ``executor`` (local or Ray) runs ingest's and render's per-item work (default: local)."""
    check_build(recipe, work)
    b = recipe["build"]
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
        from mov3d.render.stage import RenderSpec, run_render

        if on_stage:
            on_stage("render")
        r = recipe["render"]
        spec = RenderSpec.from_recipe(r)
        rep.stages.append(("render", run_render(work, spec, n_val=int(r["val"]), shard_size=int(r["shard_size"]),
                                                executor=executor or make_executor("local", int(r["workers"])),
                                                progress=bar("render"))))
    if "pretrain" in b["stages"]:
        from mov3d.config import load_recipe
        from mov3d.train.pretrain import run_pretrain

        if on_stage:
            on_stage("pretrain")
        name = b["pretrain_recipe"]
        run = work.root / "runs" / f"pretrain-{Path(name).stem.removeprefix('pretrain_')}"
        resume = (run / "checkpoints" / "last.pt").exists()
        rep.stages.append(("pretrain", run_pretrain(str(work.shards), run, load_recipe(name), resume=resume,
                                                    progress=bar("pretrain"))))
    if not rep.stages:
        raise Mov3dError("build.stages is empty: nothing to do")
    return rep

"""``mov3d eval``: success rates with 95 % Wilson intervals, for the policies named, the expert and no-op.

``run_evaluation`` is the whole command: every ``--policy`` (run folders or controls; ``mov3d.sim.policies``), then
the baselines, on the tasks of one simulator (``--sim``) under every perturbation setting, each through
``mov3d.sim.evaluate.evaluate`` (the episode drivers); then the outputs: results.csv / results.md
(``eval_tables.write_tables``), the per-episode outcomes in results.json (``outcomes.write_results_json``, with the
weights' sha256 of every learned policy) and, with perturbation settings, perturbations.png
(``perturbation_figure``).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from mov3d.analysis.eval_tables import write_tables
from mov3d.analysis.outcomes import evaluation_provenance, policy_identity, write_results_json
from mov3d.sim.evaluate import evaluate
from mov3d.sim.perturb import CLEAN
from mov3d.sim.policies import parse_policy

BASELINES = ("expert", "noop")  # the controls `--baselines` adds


def newest_policy(work) -> Path | None:
    """The newest finetune run (by its policy.json) under ``WORK/runs`` (``work``: a ``WorkDir``), or None."""
    from mov3d.policy.io import META
    from mov3d.store.record import latest_run

    return latest_run(Path(work.root) / "runs", "finetune", META)


def act_cost(policy, served, episodes: int) -> dict:
    """What acting cost a learned policy over an evaluation (``mov3d.policy.kinds.ActTiming``): the mean wall ms of
    one decision (a keyframe policy: per keyframe; a dense one: per control step) and the decisions per episode;
    nothing for a control, or for decisions made elsewhere (``--server``)."""
    if policy is None or served is not None or not policy.timing.calls:
        return {}
    t = policy.timing
    return {"act_ms_per_call": round(1000 * t.seconds / t.calls, 2),
            "act_calls_per_episode": round(t.calls / max(episodes, 1), 2)}


def horizon_steps(sim: str, tasks: list[str]) -> dict:
    """Per task, the control steps an episode may take (``max_steps``: the keyframe runner's budget, and the dense
    runner's horizon)."""
    from mov3d.sim import make_task

    out = {}
    for t in tasks:
        env = make_task(sim, t, 0, cameras=(), size=8)
        try:
            out[t] = int(env.max_steps)
        finally:
            env.close()
    return out


def trained_tasks(run: Path) -> list[str]:
    """The tasks a finetune run folder was trained on (its metrics.json), or ``[]``."""
    if str(run).startswith("lerobot:"):
        from mov3d.policy.lerobot import load

        return list(load(Path(str(run).split(":", 1)[1])).tasks)
    try:
        return list(json.loads((Path(run) / "metrics.json").read_text()).get("tasks", []))
    except (FileNotFoundError, NotADirectoryError, json.JSONDecodeError):
        return []


@dataclass
class EvaluationSummary:
    out: Path  # the output folder
    csv: Path  # out/results.csv
    md: Path  # out/results.md
    results_json: Path  # out/results.json
    markdown: str  # results.md's text
    seconds_per_episode: dict = field(default_factory=dict)  # label -> wall seconds per evaluated episode
    figure: Path | None = None  # out/perturbations.png (with a perturbation setting besides none)
    newest: Path | None = None  # the policy evaluated when none was given: the newest finetune run

    def lines(self) -> list[str]:
        """What ``mov3d eval`` prints: the policy it chose, the tables, seconds per episode, the files."""
        out = [f"policy: {self.newest} (the newest finetune run)"] if self.newest is not None else []
        out += [self.markdown, "wall seconds per evaluated episode (each task built once, in the first policy's): "
                + ", ".join(f"{k} {v:.2f} s" for k, v in self.seconds_per_episode.items())]
        out += [f"figure: {self.figure}"] if self.figure is not None else []
        return out + [f"tables: {self.csv}, {self.md}"]


def run_evaluation(policies: list[str] | None = None, out: Path | None = None, work: Path | None = None,
                   tasks: list[str] | None = None, episodes: int | None = None, seed: int | None = None,
                   blank: bool = False, baselines: bool | None = None, video: int = 0,
                   settings: list[str] | str | None = None, textures: Path | None = None, first_episode: int = 0,
                   camera: str | None = None, sim: str | None = None, fixed_rotation: bool = False,
                   progress=None, server: str | None = None) -> EvaluationSummary:
    """``mov3d eval``: every policy of ``policies`` (run folders or controls; None: the newest finetune run in
    ``WORK/runs``), then the baselines (expert, no-op) unless ``baselines`` is false, each on ``tasks`` under
    every perturbation setting of ``settings`` (default: ``none``), with the user's ``textures`` folder for the
    texture factors. Writes ``out`` (default ``WORK/eval``): results.csv / results.md (``write_tables``),
    results.json (``write_results_json``, with each policy's wall seconds per episode), videos of the first
    ``video`` episodes per task, and perturbations.png (the first learned policy's views) when a setting
    other than ``none`` ran. ``camera``: every learned policy acts through ``mov3d.policy.load(RUN).act`` on that
    one camera (``evaluate``); results.json records ``camera`` and ``via: act`` with the policy. ``server`` (with
    ``camera``): through the ``mov3d serve`` at that URL instead, checked to serve the policy's weights
    (``mov3d.policy.serve.served_policy``); results.json records ``via: server`` and the server. ``sim``: the
    simulator (``mov3d.sim.SIMULATORS``; None: the learned policies' own, ``resolve_sim``). ``fixed_rotation``: every keyframe's orientation replaced by the
    episode's start orientation, recorded as ``"fixed_rotation": true`` on each policy entry it changes
    (``PolicySpec.keyframed``; refused when it changes none).

    None for ``tasks``, ``episodes``, ``seed``, ``baselines``: the recipe's ``eval.*`` (base.toml); ``tasks``
    without one are the tasks the first learned policy was trained on, else the simulator's default tasks
    (Meta-World: ``eval.tasks``)."""
    from mov3d.analysis.perturbation_figure import write_perturbation_figure
    from mov3d.config import base_default
    from mov3d.errors import Mov3dError
    from mov3d.sim import default_tasks, resolve_sim
    from mov3d.sim.perturb import load_user_textures
    from mov3d.store import WorkDir
    from mov3d.train.provenance import git_commit

    commit = git_commit()  # the code this evaluation runs: HEAD can move while it does
    if isinstance(settings, str):  # ``--perturb none,mo_color,...`` as typed
        from mov3d.sim.perturb import parse_settings

        settings = parse_settings(settings)
    settings = list(settings or [CLEAN])
    if server is not None and camera is None:
        raise Mov3dError("--server needs --camera NAME: the server acts on one camera's frames, as a driver gives them")
    episodes = base_default("eval.episodes") if episodes is None else episodes
    seed = base_default("eval.seed") if seed is None else seed
    baselines = base_default("eval.baselines") if baselines is None else baselines
    images = load_user_textures(textures)
    wd = WorkDir.at(work)
    newest = None
    if policies is None:
        newest = newest_policy(wd)
        if newest is None:
            raise Mov3dError(f"no finetune run under {wd.root / 'runs'}: run `mov3d train finetune` first, "
                             f"or pass --policy RUN (or expert, noop)")
        policies = [str(newest)]
    out = Path(out) if out is not None else wd.root / "eval"
    specs = [parse_policy(p) for p in policies]  # parsed once: every later step reads the PolicySpec
    sim = resolve_sim(sim, [s.text for s in specs if not s.control])  # the policies' own, unless --sim says
    learned = [s for s in specs if not s.control]
    if tasks is None:
        tasks = (trained_tasks(learned[0].text if learned[0].kind == "lerobot" else learned[0].run) if learned
                 else []) or default_tasks(sim, "eval")
    if fixed_rotation and not any(s.keyframed for s in specs):
        raise Mov3dError(f"--fixed-rotation: {', '.join(s.text for s in specs)} act without keyframe targets (the "
                         f"closed-loop expert, the no-op, a dense policy): nothing to hold at the start orientation; "
                         f"it changes keyframe-expert, open-loop:DEMOS and learned keyframe policies")
    if baselines:
        specs += [parse_policy(b) for b in BASELINES if b not in [s.text for s in specs]]
    results, timing, figure_policy, idents = {}, {}, None, []
    if progress is not None:
        progress.set_total(len(specs) * len(settings) * len(tasks) * episodes)
    envs: dict = {}  # every (task, setting, cameras) built once, for every policy (evaluate's envs)
    try:
        for spec in specs:
            fixed = fixed_rotation and spec.keyframed  # recorded only where it changes something
            ident = policy_identity(spec, blank and not spec.control, fixed)
            if camera is not None and not spec.control:
                ident = {**ident, "camera": camera, "via": "act"}  # the label stays the run's: seeds pool by it
            served = None
            if server is not None and not spec.control:  # eval --server: the decisions go through a running server
                from mov3d.policy.serve import server_identity, served_policy

                served = served_policy(server, spec.run)
                ident = {**ident, "via": "server", "server": server_identity(served)}
            label = ident["label"]
            t0, results[label] = time.perf_counter(), []
            policy = None
            if not spec.control:
                from mov3d.sim.evaluate import load_spec

                policy = load_spec(spec)  # once for every setting
                if spec.kind == "lerobot":
                    given = [o for o, v in (("--camera", camera), ("--blank", blank), ("--server", server)) if v]
                    if given:
                        raise Mov3dError(f"{', '.join(given)}: a lerobot policy acts every step on its own cameras "
                                         f"({', '.join(policy.cameras)}); these options change keyframe policies only")
                    ident = {**ident, "horizon_steps": horizon_steps(sim, tasks)}
            for setting in settings:
                results[label] += evaluate(spec, tasks, episodes, seed, blank=blank and not spec.control,
                                           progress=progress, video=video, video_dir=out / "videos", perturbation=setting,
                                           textures=images, first_episode=first_episode,
                                           camera=None if spec.control else camera, sim=sim,
                                           fixed_rotation=fixed, policy=policy, served=served,
                                           envs=envs)
            if served is not None:
                served.close()
            if hasattr(policy, "close"):
                policy.close()
            n = sum(r.episodes for r in results[label])
            timing[label] = (time.perf_counter() - t0) / max(n, 1)
            idents.append({**ident, "wall_s_per_episode": round(timing[label], 3), **act_cost(policy, served, n)})
            if not spec.control and figure_policy is None:
                figure_policy = spec.run  # the figure shows the first learned policy's views
    finally:
        for env in envs.values():
            env.close()
    csv_path, md_path = write_tables(results, out)
    budget = {"max_decisions": int(base_default("eval.max_decisions")), "max_steps": horizon_steps(sim, tasks)}
    json_path = write_results_json(out, idents, list(results.values()), seed, first_episode, episodes, tasks, sim,
                                   evaluation_provenance(sim, budget, commit))
    figure = None
    if any(s != CLEAN for s in settings):
        figure = write_perturbation_figure(out / "perturbations.png", tasks, settings, seed, figure_policy, images,
                                           sim=sim)
    return EvaluationSummary(out, csv_path, md_path, json_path, md_path.read_text(), timing, figure, newest)

"""``mov3d eval``: success rates in Meta-World, with 95% Wilson intervals, for a policy, the expert and no-op.

This module runs episodes: the episode runners (the expert, the keyframe expert, the no-op, the blind
open-loop average demonstration, a learned policy), ``evaluate`` (one policy on the tasks under one
perturbation setting) and ``run_evaluation`` (the whole command: the policies, the baselines, every setting,
the timings, then the tables of ``mov3d.sim.tables``, the outcomes of ``mov3d.sim.outcomes`` and the figure of
``mov3d.sim.figure``).

A learned policy acts keyframe by keyframe: observe the cameras -> merged cloud -> policy views -> predicted
next target (3D point + gripper open/close) -> a proportional controller drives the end effector there
(until within ``reach_tol`` or ``max_moves`` steps; a grasp is approached from above) and then opens or
closes the gripper in place -> observe again, for at most ``eval.max_decisions`` (25) keyframes within the
episode's step budget. It sees rendered images and the task id only. Success is Meta-World's
``info["success"]`` at any step. Episodes are seeded (episode ``e`` of seed ``s`` is the same for every
policy), and disjoint from the demonstration seeds.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mov3d.sim.metaworld import DEMO_SEEDS, EVAL_SEEDS
from mov3d.sim.outcomes import FIXED_POLICIES, TaskResult, is_control, policy_identity, write_results_json
from mov3d.sim.perturb import CLEAN
from mov3d.sim.tables import write_tables

EVAL_SEED_OFFSET = EVAL_SEEDS[0]  # evaluation episode e resets with seed 1,000,000 + e; demos use [0, 1,000,000)
BASELINES = ("expert", "noop")  # the controls `--baselines` adds


def run_expert(sim, episode: int) -> bool:
    obs = sim.reset(EVAL_SEED_OFFSET + episode)
    pol = sim.expert()
    for _ in range(sim.max_steps):
        obs, ok = sim.step(np.clip(pol.get_action(obs), -1, 1))
        if ok:
            return True
    return False


def run_keyframe_expert(sim, episode: int, rule: str | None = None, **control) -> bool:
    """The demonstrated keyframes of this episode, executed once: the scripted expert runs in this scene, its
    keyframes are found on its trajectory as ``demos generate`` finds them (``rollout_expert`` ->
    ``keyframe_indices``) and replayed from the same reset through ``execute_keyframe``, the controller a learned
    policy's predictions go through. Where this fails, the task's motion lies between keyframes and the controller,
    not the policy, decides the outcome. Not a bound: a learned policy re-decides after each keyframe and may retry.
    ``rule``: a named keyframe rule (``mov3d.demos.keyframes.KEYFRAME_RULES``; None: ``pause``, the demos')."""
    from mov3d.demos.keyframes import keyframe_indices, rule_options
    from mov3d.sim.generate import rollout_expert

    _, ee, grip_open, success = rollout_expert(sim, EVAL_SEED_OFFSET + episode)
    if success is None:
        return False
    plan = [(ee[k], -1.0 if grip_open[k] > 0.5 else 1.0) for k in keyframe_indices(ee, grip_open, **rule_options(rule))]
    sim.reset(EVAL_SEED_OFFSET + episode)
    return execute_plan(sim, plan, **control)


def run_noop(sim, episode: int) -> bool:
    sim.reset(EVAL_SEED_OFFSET + episode)
    return actuate(sim, 0.0, sim.max_steps, sim.max_steps)[1]  # a zero action for the whole episode


def drive(sim, target: np.ndarray, grip: float, budget: int, gain: float, tol: float, max_moves: int) -> tuple[int, bool]:
    """Proportional control of the end effector to ``target`` with the gripper command held at ``grip``
    (+1 close, -1 open); stops within ``tol`` metres, after ``max_moves`` steps or at ``budget``.
    Returns (steps taken, success seen)."""
    n = 0
    while n < min(max_moves, budget):
        err = target - sim.ee_pos
        if np.linalg.norm(err) < tol:
            break
        _, ok = sim.step(np.r_[np.clip(gain * err, -1, 1), grip])
        n += 1
        if ok:
            return n, True
    return n, False


def actuate(sim, grip: float, steps: int, budget: int) -> tuple[int, bool]:
    """Hold the end effector still for ``steps`` steps while the gripper opens or closes."""
    n = 0
    while n < min(steps, budget):
        _, ok = sim.step(np.r_[0.0, 0.0, 0.0, grip])
        n += 1
        if ok:
            return n, True
    return n, False


def execute_keyframe(sim, target: np.ndarray, new_grip: float, grip: float, budget: int, gain: float = 10.0,
                     reach_tol: float = 0.005, max_moves: int = 60, grip_steps: int = 25,
                     approach_height: float = 0.06) -> tuple[int, bool]:
    """One keyframe as RLBench executes it: when the gripper is to close on something below, first to
    ``approach_height`` above the target; then to the target with the gripper as it was (``grip``); then open
    or close it in place (``new_grip``; +1 close, -1 open). Returns (steps taken, success seen)."""
    waypoints = [target]
    if new_grip > grip and target[2] < sim.ee_pos[2] - approach_height:  # a grasp below: come from above
        waypoints.insert(0, target + np.array([0.0, 0.0, approach_height]))
    steps = 0
    for w in waypoints:
        n, ok = drive(sim, w, grip, budget - steps, gain, reach_tol, max_moves)
        steps += n
        if ok:
            return steps, True
    if new_grip != grip:
        n, ok = actuate(sim, new_grip, grip_steps, budget - steps)
        steps += n
        if ok:
            return steps, True
    return steps, False


def run_policy(sim, episode: int, policy, task_index: int, blank: bool = False, max_decisions: int | None = None,
               frames_out: list | None = None, **control) -> bool:
    """One episode keyframe by keyframe: observe -> ``Policy.act_on_cloud`` (the deployment path on the
    simulator's cloud; ``policy`` a Policy or a MultiviewPolicy) -> ``execute_keyframe``; at most
    ``max_decisions`` keyframes (None: the recipe's ``eval.max_decisions``, PerAct/RVT's episode length, 25)
    within the episode's step budget."""
    from mov3d.policy.deploy import Policy, from_model
    from mov3d.policy.views import frames_to_cloud
    from mov3d.sim.metaworld import camera_dicts

    deployed = policy if isinstance(policy, Policy) else from_model(policy)

    def decide():
        xyz, rgb = frames_to_cloud(camera_dicts(sim.observe()), deployed.bounds)
        a = deployed.act_on_cloud(xyz, rgb, task_index, blank=blank, views_out=frames_out)
        return np.asarray(a.position, np.float64), -1.0 if a.gripper_open else 1.0

    return run_decisions(sim, episode, decide, max_decisions, **control)


def run_deployed(sim, episode: int, policy, task: str, max_decisions: int | None = None, **control) -> bool:
    """``run_policy`` through the deployment path a robot uses: each decision is ``policy.act(rgb, depth,
    intrinsics, camera_to_base, task)`` (``mov3d.policy.load``) on the simulator's first camera, given as a
    camera driver gives it (ROS intrinsics, the optical frame's pose in the base frame = Meta-World's world,
    depth in metres with 0 where there is no reading)."""
    from mov3d.demos.transforms import camera_to_ros
    from mov3d.sim.metaworld import CAMERA_FAR, CAMERA_NEAR

    def decide():
        f = sim.observe()[0]
        K, camera_to_base = camera_to_ros(f.intrinsics, f.extrinsics)
        depth = np.where((f.depth > CAMERA_NEAR) & (f.depth < CAMERA_FAR), f.depth, 0.0).astype(np.float32)
        a = policy.act(f.rgb, depth, K, camera_to_base, task=task)
        return np.asarray(a.position, np.float64), -1.0 if a.gripper_open else 1.0

    return run_decisions(sim, episode, decide, max_decisions, **control)


def run_decisions(sim, episode: int, decide, max_decisions: int | None = None, **control) -> bool:
    """The episode loop every learned policy runs: reset, then at most ``max_decisions`` times ``decide()`` ->
    (target [3] m, +1 close / -1 open) -> ``execute_keyframe``, within the step budget; True at the first
    success. None for ``max_decisions``: the recipe's ``eval.max_decisions``."""
    from mov3d.config import base_default

    if max_decisions is None:
        max_decisions = base_default("eval.max_decisions")
    sim.reset(EVAL_SEED_OFFSET + episode)
    steps, grip = 0, -1.0  # Meta-World: +1 closes the gripper; episodes start open
    for _ in range(max_decisions):
        if steps >= sim.max_steps:
            break
        target, new_grip = decide()
        n, ok = execute_keyframe(sim, target, new_grip, grip, sim.max_steps - steps, **control)
        steps, grip = steps + n, new_grip
        if ok:
            return True
    return False


def mean_keyframe_plan(demos: Path, task: str) -> list[tuple[np.ndarray, float]]:
    """The task's average demonstration: per keyframe index, the mean gripper position over the episodes with
    the most common keyframe count and the majority gripper state -> [(position, +1 close / -1 open)]."""
    from collections import Counter

    from mov3d.demos.format import iter_episodes
    from mov3d.errors import Mov3dError

    eps = list(iter_episodes(demos, [task]))
    if not eps:
        raise Mov3dError(f"open-loop: no {task} episodes under {demos}")
    k = Counter(len(ep.keyframes) for ep in eps).most_common(1)[0][0]
    eps = [ep for ep in eps if len(ep.keyframes) == k]
    plan = []
    for i in range(k):
        frames = [ep.frames[ep.keyframes[i]] for ep in eps]
        pos = np.mean([np.asarray(f.gripper_pose[:3], np.float64) for f in frames], axis=0)
        opened = np.mean([float(f.gripper_open) for f in frames]) > 0.5
        plan.append((pos, -1.0 if opened else 1.0))
    return plan


def run_open_loop(sim, episode: int, plan: list[tuple[np.ndarray, float]], **control) -> bool:
    """A blind baseline: the task's average demonstration keyframes, executed without looking. Whatever it
    achieves is achievable with no observation at all (e.g. a button whose placement varies little)."""
    sim.reset(EVAL_SEED_OFFSET + episode)
    return execute_plan(sim, plan, **control)


def execute_plan(sim, plan: list[tuple[np.ndarray, float]], **control) -> bool:
    """Execute keyframes [(position, +1 close / -1 open)] in order from the current state (the gripper starts
    open), each through ``execute_keyframe`` within the episode's step budget; True at the first success."""
    steps, grip = 0, -1.0
    for target, new_grip in plan:
        n, ok = execute_keyframe(sim, target, new_grip, grip, sim.max_steps - steps, **control)
        steps, grip = steps + n, new_grip
        if ok:
            return True
    return False


def check_disjoint(demo_seeds: dict, tasks: list[str], seed: int, first_episode: int, episodes: int, what: str) -> None:
    """Refuse an evaluation whose episodes include a layout ``what`` was trained on: ``demo_seeds`` maps a task
    to its demonstrations' [seed, episode seed] pairs; evaluation episode e is (seed, 1,000,000 + e)."""
    from mov3d.errors import Mov3dError

    lo = EVAL_SEED_OFFSET + first_episode
    evals = set(range(lo, lo + episodes))
    for task in tasks:
        used = {int(e) for s, e in demo_seeds.get(task) or [] if s is not None and int(s) == int(seed)}
        clash = sorted(used & evals)
        if clash:
            raise Mov3dError(
                f"{task}: evaluation episodes {first_episode}..{first_episode + episodes - 1} of --seed {seed} are the "
                f"episode seeds {lo:,}..{lo + episodes - 1:,}, and {len(clash)} of them (first {clash[0]:,}) are "
                f"layouts that {what}; evaluate on unseen layouts (demonstrations use seeds "
                f"[{DEMO_SEEDS[0]:,}, {DEMO_SEEDS[1]:,}), evaluation [{EVAL_SEEDS[0]:,}, {EVAL_SEEDS[1]:,}): --first-episode 0)")


def evaluate(policy_spec: str, tasks: list[str], episodes: int, seed: int, blank: bool = False, progress=None,
             video: int = 0, video_dir: Path | None = None, perturbation: str = "none",
             textures: list | None = None, first_episode: int = 0, camera: str | None = None,
             served=None) -> list[TaskResult]:
    """Success per task for ``policy_spec``: a policy run folder, ``expert``, ``keyframe-expert[:RULE]`` (the
    expert's keyframes, by the named keyframe rule, replayed once through the policy's controller), ``noop`` or ``open-loop:DEMOS`` (the average
    demonstration of each task in DEMOS, executed blind). ``perturbation``:
    ``none`` or one setting of ``mov3d.sim.perturb`` (a factor or ``all``), drawn per episode; a task it does
    not apply to gets a result with ``applicable=False`` and no episodes. Episodes ``first_episode`` ..
    ``first_episode + episodes - 1`` (reset seeds 1,000,000 + e); a policy (or DEMOS) whose demonstrations
    include one of those layouts is refused. ``camera``: a learned policy acts through ``mov3d.policy.load(RUN).act``
    on that one Meta-World camera (``run_deployed``: the deployment path, evaluated where success is counted);
    ``served``: a ``mov3d.client.PolicyClient`` whose ``act`` replaces the policy's there (``eval --server``)."""
    from mov3d.demos.format import demo_seeds
    from mov3d.sim.metaworld import DEFAULT_CAMERAS, MetaWorldTask
    from mov3d.sim.perturb import Perturbation

    policy, name = None, policy_spec
    open_loop = policy_spec.startswith("open-loop:")
    if open_loop:
        demos = Path(policy_spec.split(":", 1)[1])
        check_disjoint(demo_seeds(demos, tasks), tasks, seed, first_episode, episodes,
                       f"the demonstrations in {demos} contain")
    elif not is_control(policy_spec):
        from mov3d.policy import load

        policy = load(Path(policy_spec))  # the deployment object: run_policy and run_deployed both act through it
        check_disjoint(policy.meta.get("demos", {}).get("seeds", {}), tasks, seed, first_episode, episodes,
                       f"the policy {policy_spec} was trained on")
        name = str(policy_spec) + (" (blank images)" if blank else "")
    deployed = camera is not None and policy is not None
    if deployed:
        from mov3d.errors import Mov3dError

        if blank:
            raise Mov3dError("--blank and --camera together: the blank-image control runs on the policy's own path")
        name = f"{policy_spec} (act, camera {camera})"
    results = []
    for task in tasks:
        pert = None if perturbation == CLEAN else Perturbation(perturbation, textures)
        sim = MetaWorldTask(task, seed, cameras=(camera,) if deployed else DEFAULT_CAMERAS, perturbation=pert)
        r = TaskResult(task, name, perturbation=perturbation)
        if pert is not None and not pert.applicable:
            r.applicable = False
            sim.close()
            results.append(r)
            if progress is not None:
                progress.update(episodes)
            continue
        plan = mean_keyframe_plan(demos, task) if open_loop else None
        for e in range(first_episode, first_episode + episodes):
            if open_loop:
                ok = run_open_loop(sim, e, plan)
            elif policy_spec == "expert":
                ok = run_expert(sim, e)
            elif policy_spec.split(":")[0] == "keyframe-expert":
                ok = run_keyframe_expert(sim, e, policy_spec.partition(":")[2] or None)
            elif policy_spec == "noop":
                ok = run_noop(sim, e)
            else:
                if task not in policy.cfg.tasks:
                    from mov3d.errors import Mov3dError

                    raise Mov3dError(f"the policy was not trained on {task} (tasks: {', '.join(policy.cfg.tasks)})")
                frames = [] if e - first_episode < video and not deployed else None
                ok = (run_deployed(sim, e, policy if served is None else served, task) if deployed else
                      run_policy(sim, e, policy, list(policy.cfg.tasks).index(task), blank=blank, frames_out=frames))
                if frames and video_dir is not None:
                    tag = "" if perturbation == CLEAN else f"-{perturbation}"
                    write_video(video_dir / f"{task}{tag}-episode{e}.mp4", frames)
            r.successes += int(ok)
            r.episodes += 1
            r.outcomes.append(int(ok))
            r.grasped.append(int(sim.grasped))  # the grasp stage (held and lifted; 0 where nothing lifts)
            if progress is not None:
                progress.update(1)
        sim.close()
        results.append(r)
    return results


def write_video(path: Path, frames: list[np.ndarray], fps: int = 2) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    for f in frames:
        vw.write(f[:, :, ::-1])
    vw.release()


# ------------------------------------------------------------------------------------------ mov3d eval


def newest_policy(work) -> Path | None:
    """The newest finetune run (by its policy.json) under ``WORK/runs`` (``work``: a ``WorkDir``), or None."""
    from mov3d.policy.io import META
    from mov3d.store.record import latest_run

    return latest_run(Path(work.root) / "runs", "finetune", META)


def trained_tasks(run: Path) -> list[str]:
    """The tasks a finetune run folder was trained on (its metrics.json), or ``[]``."""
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
        out += [self.markdown, "wall seconds per evaluated episode (task setup included): "
                + ", ".join(f"{k} {v:.2f} s" for k, v in self.seconds_per_episode.items())]
        out += [f"figure: {self.figure}"] if self.figure is not None else []
        return out + [f"tables: {self.csv}, {self.md}"]


def run_evaluation(policies: list[str] | None = None, out: Path | None = None, work: Path | None = None,
                   tasks: list[str] | None = None, episodes: int | None = None, seed: int | None = None,
                   blank: bool = False, baselines: bool | None = None, video: int = 0,
                   settings: list[str] | str | None = None, textures: Path | None = None, first_episode: int = 0,
                   camera: str | None = None, progress=None, server: str | None = None) -> EvaluationSummary:
    """``mov3d eval``: every policy of ``policies`` (run folders or controls; None: the newest finetune run in
    ``WORK/runs``), then the baselines (expert, no-op) unless ``baselines`` is false, each on ``tasks`` under
    every perturbation setting of ``settings`` (default: ``none``), with the user's ``textures`` folder for the
    texture factors. Writes ``out`` (default ``WORK/eval``): results.csv / results.md (``write_tables``),
    results.json (``write_results_json``, with each policy's wall seconds per episode), videos of the first
    ``video`` episodes per task, and perturbations.png (the first learned policy's views) when a setting
    other than ``none`` ran. ``camera``: every learned policy acts through ``mov3d.policy.load(RUN).act`` on that
    one camera (``evaluate``); results.json records ``camera`` and ``via: act`` with the policy. ``server`` (with
    ``camera``): through the ``mov3d serve`` at that URL instead, checked to serve the policy's weights
    (``mov3d.policy.serve.served_policy``); results.json records ``via: server`` and the server.

    None for ``tasks``, ``episodes``, ``seed``, ``baselines``: the recipe's ``eval.*`` (base.toml); ``tasks``
    without one are the tasks the first learned policy was trained on, else ``eval.tasks``."""
    from mov3d.config import base_default
    from mov3d.errors import Mov3dError
    from mov3d.sim.figure import write_perturbation_figure
    from mov3d.sim.perturb import load_user_textures
    from mov3d.store import WorkDir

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
    specs = list(policies)
    learned = [p for p in specs if not is_control(p)]
    if tasks is None:
        tasks = (trained_tasks(Path(learned[0])) if learned else []) or base_default("eval.tasks")
    if baselines:
        specs += [b for b in BASELINES if b not in specs]
    results, timing, figure_policy, idents = {}, {}, None, []
    if progress is not None:
        progress.set_total(len(specs) * len(settings) * len(tasks) * episodes)
    for spec in specs:
        control = is_control(spec)
        ident = policy_identity(spec, blank and not control)
        if camera is not None and not control:
            ident = {**ident, "camera": camera, "via": "act"}  # the label stays the run's: seeds pool by it
        served = None
        if server is not None and not control:  # eval --server: the decisions go through a running server
            from mov3d.policy.serve import server_identity, served_policy

            served = served_policy(server, spec)
            ident = {**ident, "via": "server", "server": server_identity(served)}
        label = ident["label"]
        t0, results[label] = time.perf_counter(), []
        for setting in settings:
            results[label] += evaluate(spec, tasks, episodes, seed, blank=blank and not control, progress=progress,
                                       video=video, video_dir=out / "videos", perturbation=setting,
                                       textures=images, first_episode=first_episode,
                                       camera=None if control else camera, served=served)
        if served is not None:
            served.close()
        n = sum(r.episodes for r in results[label])
        timing[label] = (time.perf_counter() - t0) / max(n, 1)
        idents.append({**ident, "wall_s_per_episode": round(timing[label], 3)})
        if not control and figure_policy is None:
            figure_policy = spec  # the figure shows the first learned policy's views
    csv_path, md_path = write_tables(results, out)
    json_path = write_results_json(out, idents, list(results.values()), seed, first_episode, episodes, tasks)
    figure = None
    if any(s != CLEAN for s in settings):
        figure = write_perturbation_figure(out / "perturbations.png", tasks, settings, seed, figure_policy, images)
    return EvaluationSummary(out, csv_path, md_path, json_path, md_path.read_text(), timing, figure, newest)

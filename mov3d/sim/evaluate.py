"""One policy evaluated on a simulator's tasks under one perturbation setting: success per task, episode by episode.

``evaluate`` builds each task through the registry (``mov3d.sim.make_task``), runs the episodes of a parsed
``--policy`` (``mov3d.sim.policies``) and returns a ``TaskResult`` per task with every episode's outcome and grasp
stage. Episodes are seeded (episode ``e`` of sim seed ``s`` is the same scene for every policy; reset seed
1,000,000 + e), and disjoint from the demonstration seeds: a policy (or ``open-loop:DEMOS``) whose
demonstrations include one of the evaluated layouts is refused (``check_disjoint``). The whole ``mov3d eval``
command — the baselines, every setting, the tables — is ``mov3d.analysis.evaluation.run_evaluation``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mov3d.errors import Mov3dError
from mov3d.sim.base import DEMO_SEEDS, EVAL_SEEDS
from mov3d.sim.episodes import EVAL_SEED_OFFSET
from mov3d.sim.perturb import CLEAN
from mov3d.sim.policies import PolicySpec, mean_keyframe_plan, parse_policy


@dataclass
class TaskResult:
    task: str
    policy: str
    successes: int = 0
    episodes: int = 0
    outcomes: list = field(default_factory=list)  # 1 / 0 per episode, in episode order
    perturbation: str = CLEAN  # the setting: none, a factor of mov3d.sim.perturb, or all
    applicable: bool = True  # False: the factor has nothing to change in this task (reported as n/a)
    grasped: list = field(default_factory=list)  # 1 / 0 per episode: the grasp stage reached (tasks that report it)
    goal_offsets: list = field(default_factory=list)  # [3] per episode: obj_pos - goal_pos at its end (m, 0.1 mm)

    @property
    def rate(self) -> float:
        return self.successes / self.episodes if self.episodes else 0.0


def check_disjoint(demo_seeds: dict, tasks: list[str], seed: int, first_episode: int, episodes: int, what: str) -> None:
    """Refuse an evaluation whose episodes include a layout ``what`` was trained on: ``demo_seeds`` maps a task
    to its demonstrations' [seed, episode seed] pairs; evaluation episode e is (seed, 1,000,000 + e)."""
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


def evaluate(policy_spec: str | PolicySpec, tasks: list[str], episodes: int, seed: int, blank: bool = False,
             progress=None, video: int = 0, video_dir: Path | None = None, perturbation: str = "none",
             textures: list | None = None, first_episode: int = 0, camera: str | None = None,
             sim: str = "metaworld", fixed_rotation: bool = False, policy=None, served=None,
             envs: dict | None = None) -> list[TaskResult]:
    """Success per task for ``policy_spec`` (``mov3d.sim.policies.parse_policy``) on simulator ``sim``.
    ``perturbation``: ``none`` or one setting of ``mov3d.sim.perturb`` (a factor or ``all``), drawn per episode;
    a task it does not apply to gets a result with ``applicable=False`` and no episodes. Episodes
    ``first_episode`` .. ``first_episode + episodes - 1`` (reset seeds 1,000,000 + e); a policy (or DEMOS) whose
    demonstrations include one of those layouts is refused. ``camera``: a learned policy acts through
    ``mov3d.policy.load(RUN).act`` on that one camera (the deployment path, evaluated where success is counted).
    ``fixed_rotation``: every keyframe's orientation replaced by the episode's start orientation. ``policy``: the
    learned policy already loaded (None: ``mov3d.policy.load`` of the run folder). ``served``: a
    ``mov3d.client.PolicyClient`` whose ``act`` replaces the policy's on the camera (``eval --server``). ``envs``: a
    dict the built tasks are kept in, keyed by (task, setting, cameras), and reused from (the caller closes them: a
    task is built once per evaluation, whatever the number of policies; every episode resets it completely)."""
    from mov3d.demos.format import demo_seeds
    from mov3d.sim import default_cameras, make_task
    from mov3d.sim.perturb import Perturbation

    spec = policy_spec if isinstance(policy_spec, PolicySpec) else parse_policy(policy_spec)
    name = spec.name
    if spec.kind == "open-loop":
        check_disjoint(demo_seeds(spec.demos, tasks), tasks, seed, first_episode, episodes,
                       f"the demonstrations in {spec.demos} contain")
    elif not spec.control:
        if policy is None:
            policy = load_spec(spec)  # the deployment object: both decision paths act through it
        check_disjoint(policy.meta.get("demos", {}).get("seeds", {}), tasks, seed, first_episode, episodes,
                       f"the policy {spec.text} was trained on")
        name = spec.text + (" (blank images)" if blank else "")
    deployed = camera is not None and not spec.control
    if deployed:
        if blank:
            raise Mov3dError("--blank and --camera together: the blank-image control runs on the policy's own path")
        name = f"{spec.text} (act, camera {camera})"
    results = []
    for task in tasks:
        if not spec.control and task not in policy.tasks:
            raise Mov3dError(f"the policy was not trained on {task} (tasks: {', '.join(policy.tasks)})")
        if deployed:
            cameras = (camera,)
        elif spec.kind == "lerobot":
            cameras = tuple(policy.cameras)  # a dense policy sees its own cameras (a subset of the simulator's)
        else:
            cameras = default_cameras(sim)
        key = (task, perturbation, cameras)
        if envs is not None and key in envs:
            env = envs[key]
        else:
            pert = None if perturbation == CLEAN else Perturbation(perturbation, textures)
            env = make_task(sim, task, seed, cameras=cameras, perturbation=pert)
            if envs is not None:
                envs[key] = env
        pert = env.perturbation  # the simulator's bound setting (None: clean)
        try:
            r = TaskResult(task, name, perturbation=perturbation)
            if pert is not None and not pert.applicable:
                r.applicable = False
                results.append(r)
                if progress is not None:
                    progress.update(episodes)
                continue
            plan = mean_keyframe_plan(spec.demos, task) if spec.kind == "open-loop" else None
            for e in range(first_episode, first_episode + episodes):
                frames = [] if e - first_episode < video and not deployed and not spec.control else None
                actor = served if deployed and served is not None else policy
                run = spec.runner(env, task, actor, plan, camera=camera if deployed else None, blank=blank,
                                  fixed_rotation=fixed_rotation, frames_out=frames)
                ok = run(e)
                if frames and video_dir is not None:
                    tag = "" if perturbation == CLEAN else f"-{perturbation}"
                    write_video(video_dir / f"{task}{tag}-episode{e}.mp4", frames)
                r.successes += int(ok)
                r.episodes += 1
                r.outcomes.append(int(ok))
                r.grasped.append(int(env.grasped))  # the grasp stage (held and lifted; 0 where nothing lifts)
                r.goal_offsets.append(goal_offset(env))
                if progress is not None:
                    progress.update(1)
            results.append(r)
        finally:
            if envs is None:
                env.close()
    return results


def load_spec(spec: PolicySpec):
    """The learned policy a ``--policy`` entry names, ready to act: ``mov3d.policy.load(RUN)`` for mov3d's runs,
    ``mov3d.policy.lerobot.load(RUN)`` for ``lerobot:RUN``."""
    if spec.kind == "lerobot":
        from mov3d.policy.lerobot import load as load_lerobot

        return load_lerobot(spec.run, dict(spec.overrides))
    from mov3d.policy import load

    return load(spec.run)


def goal_offset(env) -> list[float]:
    """Where an episode ended: the task object's position minus the task's goal (``obj_pos - goal_pos``, [3] m,
    rounded to 0.1 mm so results.json is byte-stable): a failure's stage reads off it (the nut beside the peg, on
    its top, or never carried)."""
    return [round(float(x), 4) for x in np.asarray(env.obj_pos, np.float64) - np.asarray(env.goal_pos, np.float64)]


def write_video(path: Path, frames: list[np.ndarray], fps: int = 2) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    for f in frames:
        vw.write(f[:, :, ::-1])
    vw.release()

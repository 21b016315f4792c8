"""``mov3d demos generate``: Meta-World experts -> successful episodes -> keyframes -> RLBench-like folders.

Per episode: run the task's scripted expert (``metaworld.policies``) from the seeded reset until success
(unsuccessful episodes are discarded and another seed is tried); find keyframes on the recorded trajectory
(gripper changes, end-effector pauses, the success step: ``mov3d.demos.keyframes``); replay the same actions
from the same reset and render the cameras only at the initial state and at each keyframe. Stored per
frame: every camera's RGB-D and parameters, the gripper pose (position; Meta-World's Sawyer keeps a fixed
orientation, stored as the identity quaternion) and gripper state, and the task. An episode folder that
already has its ``meta.json`` is complete and skipped, so the command is resumable.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mov3d.demos.format import Episode, Frame, write_episode
from mov3d.demos.keyframes import keyframe_indices

log = logging.getLogger(__name__)

SETTLE_STEPS = 20  # expert steps recorded past the first success (the last keyframe)
MAX_ATTEMPTS = 20  # expert rollouts tried per episode before a task is given up
SEEDS_PER_EPISODE = 1000  # episode k tries the seeds 1000 k + attempt
DESCRIPTIONS = {
    "reach-v3": "reach the magenta goal", "button-press-v3": "press the button",
    "drawer-open-v3": "open the drawer", "pick-place-v3": "put the puck on the magenta goal",
}


def episode_dir(out: Path, task: str, n: int) -> Path:
    return Path(out) / task / "all_variations" / "episodes" / f"episode{n}"


def frame_from(sim, step: int, gripper_open: float) -> Frame:
    from mov3d.sim.metaworld import camera_dicts

    cams = camera_dicts(sim.observe())
    pose = np.r_[sim.ee_pos, [0.0, 0.0, 0.0, 1.0]]
    return Frame(cams, pose, gripper_open, step)


def rollout_expert(sim, episode: int, settle: int = SETTLE_STEPS) -> tuple[list, np.ndarray, np.ndarray, int | None]:
    """(actions, ee positions after each step, gripper open after each step, first success step or None).

    The expert runs ``settle`` steps past its first success (within the step budget): Meta-World declares
    success at a threshold (reach: 5 cm from the goal), so the first success pose lies on the boundary of the
    success region, and a keyframe there is a target a controller misses by a hair; the settled pose is inside."""
    obs = sim.reset(episode)
    policy = sim.expert()
    actions, ee, grip, success = [], [], [], None
    for t in range(sim.max_steps):
        a = np.clip(policy.get_action(obs), -1, 1)
        obs, ok = sim.step(a)
        actions.append(a)
        ee.append(sim.ee_pos)
        grip.append(1.0 if a[3] <= 0 else 0.0)  # Meta-World: action[3] > 0 closes the gripper
        if ok and success is None:
            success = t
        if success is not None and t >= success + settle:
            break
    return actions, np.array(ee), np.array(grip), success


@dataclass
class GenerateSummary:
    episodes: dict = field(default_factory=dict)  # task -> kept
    skipped: int = 0
    discarded: int = 0
    keyframes: dict = field(default_factory=dict)  # task -> mean keyframes per episode

    def lines(self, out: Path) -> list[str]:
        """What ``mov3d demos generate`` prints: episodes and keyframes per task, what was skipped."""
        return ([f"{t}: {n} episodes, {self.keyframes[t]:.1f} keyframes each" for t, n in self.episodes.items()]
                + [f"{self.skipped} already present, {self.discarded} unsuccessful expert runs discarded; demos in {out}"])


def generate_demos(tasks: list[str] | None, episodes: int | None, out: Path, seed: int | None = None, cameras=None,
                   size: int = 224, progress=None) -> GenerateSummary:
    """``episodes`` successful expert episodes of every task in ``tasks`` under ``out`` (resumable: complete
    episode folders are kept). None for ``tasks``, ``episodes``, ``seed``: the recipe's ``demonstrations.*``."""
    from mov3d.config import base_default
    from mov3d.sim.metaworld import DEFAULT_CAMERAS, DEMO_SEEDS, MetaWorldTask

    tasks = base_default("demonstrations.tasks") if tasks is None else tasks
    episodes = base_default("demonstrations.episodes") if episodes is None else episodes
    seed = base_default("demonstrations.seed") if seed is None else seed

    if episodes > (DEMO_SEEDS[1] - DEMO_SEEDS[0]) // SEEDS_PER_EPISODE:
        from mov3d.errors import Mov3dError

        raise Mov3dError(f"--episodes {episodes}: at most {(DEMO_SEEDS[1] - DEMO_SEEDS[0]) // SEEDS_PER_EPISODE} per task "
                         f"(demonstration seeds stay in [{DEMO_SEEDS[0]:,}, {DEMO_SEEDS[1]:,}), disjoint from evaluation's)")
    s = GenerateSummary()
    if progress is not None:
        progress.set_total(len(tasks) * episodes)
    for task in tasks:
        sim = MetaWorldTask(task, seed, cameras or DEFAULT_CAMERAS, size)
        kept, nkeys = 0, []
        while kept < episodes:
            folder = episode_dir(out, task, kept)
            if (folder / "meta.json").exists():
                kept += 1
                s.skipped += 1
                if progress is not None:
                    progress.update(1)
                continue
            # deterministic and resumable: episode k tries seeds 1000 k, 1000 k + 1, ... and keeps the first success
            for attempt in range(MAX_ATTEMPTS):
                episode_seed = DEMO_SEEDS[0] + SEEDS_PER_EPISODE * kept + attempt
                actions, ee, grip, success = rollout_expert(sim, episode_seed)
                if success is not None:
                    break
                s.discarded += 1
            else:
                log.warning("%s: the expert failed %d times for episode %d; stopping at %d episodes", task,
                            MAX_ATTEMPTS, kept, kept)
                break
            keys = keyframe_indices(ee, grip)  # gripper changes, pauses, the settled last step
            sim.reset(episode_seed)
            frames = [frame_from(sim, -1, 1.0)]
            for t, a in enumerate(actions):
                sim.step(a)
                if t in keys:
                    frames.append(frame_from(sim, t, grip[t]))
            write_episode(folder, Episode(task, frames, list(range(1, len(frames))), DESCRIPTIONS.get(task, task),
                                          {"seed": seed, "episode_seed": episode_seed, "success_step": success,
                                           "keyframe_steps": keys, "sim": "metaworld"}))
            nkeys.append(len(keys))
            kept += 1
            if progress is not None:
                progress.update(1)
        sim.close()
        s.episodes[task] = kept
        s.keyframes[task] = float(np.mean(nkeys)) if nkeys else 0.0
    return s

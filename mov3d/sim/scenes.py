"""Randomised Meta-World tabletop scenes back-projected from RGB-D: an in-domain, coloured pretraining corpus.

``mov3d demos scenes --out DIR`` writes, for every Meta-World task (default: all 50 of MT50) and
``per_task`` scenes each, one TO-Scene-style ``.npz`` (``xyz`` float32 metres, ``color`` uint8) under
``DIR/<task>/scene_KKK.npz``, which ``mov3d ingest toscene --root DIR --variant vanilla`` ingests like any
TO-Scene release. A scene is:

1. episode ``SCENE_SEED_OFFSET + k`` of the task (its own object and goal placement; disjoint from the
   demonstration and evaluation seeds);
2. the task's scripted expert run for a random number of steps (``default_rng([seed, crc32(task), k])``),
   so the arm, gripper and objects are caught mid-task: approaching, grasping, carrying, done;
3. the fixed RGB-D cameras (``corner``, ``corner2``, ``topview``) back-projected into one world cloud and
   cropped to the table workspace — the same path the policy's observations take
   (``sim.base.policy_cloud``), with the MuJoCo materials' colours and the magenta goal marker.

Any simulator of ``mov3d.sim`` works the same way (``--sim``; its default cameras and workspace); ``--tasks all`` is
every task of the simulator (Meta-World's MT50).

Deterministic (same arguments, same bytes: fixed npz timestamps) and resumable (existing files are kept).
"""

from __future__ import annotations

import logging
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mov3d.sim.base import SCENE_SEEDS, policy_cloud
from mov3d.store.atomic import atomic_write_bytes, npz_bytes

log = logging.getLogger(__name__)

SCENE_SEED_OFFSET = SCENE_SEEDS[0]  # 2,000,000: demos use seeds < 1e6 (1000 k + attempt), evaluation 1e6 + e
MAX_EXPERT_STEPS = 150  # the random stopping step is drawn from [0, MAX_EXPERT_STEPS]


@dataclass
class ScenesSummary:
    written: int = 0
    skipped: int = 0
    points: list = field(default_factory=list)
    failures: dict = field(default_factory=dict)  # task -> error message

    def lines(self, out: Path) -> list[str]:
        """What ``mov3d demos scenes`` prints: the counts, then one line per task that failed."""
        pts = f", {sum(self.points) // len(self.points):,} points each on average" if self.points else ""
        return ([f"{self.written} scenes written, {self.skipped} already present{pts}; scenes in {out}"]
                + [f"{task} skipped: {msg}" for task, msg in self.failures.items()])


def scene_path(out: Path, task: str, k: int) -> Path:
    return Path(out) / task / f"scene_{k:03d}.npz"


def capture_scene(sim, k: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Scene ``k`` of an open task: (xyz [N, 3] float32, color [N, 3] uint8)."""
    rng = np.random.default_rng([seed, zlib.crc32(sim.name.encode()), k])  # per task, whatever the task list
    sim.reset(SCENE_SEED_OFFSET + k)
    expert = sim.expert()
    for _ in range(int(rng.integers(0, MAX_EXPERT_STEPS + 1))):
        sim.step(expert.action())
    xyz, rgb = policy_cloud(sim)
    return xyz.astype(np.float32), rgb.astype(np.uint8)


def write_scenes(out: Path, tasks: list[str] | None = None, per_task: int = 8, seed: int = 0,
                 progress=None, sim: str = "metaworld") -> ScenesSummary:
    """``per_task`` scenes of every task in ``tasks`` of simulator ``sim`` (default: all of Meta-World's MT50, the
    simulator's default tasks otherwise) as ``out/<task>/scene_KKK.npz``."""
    from mov3d.sim import make_task, simulator_class

    names = list(tasks) if tasks else simulator_class(sim).all_tasks()
    s = ScenesSummary()
    if progress is not None:
        progress.set_total(len(names) * per_task)
    for task in names:
        todo = [k for k in range(per_task) if not scene_path(out, task, k).exists()]
        s.skipped += per_task - len(todo)
        if progress is not None and len(todo) < per_task:
            progress.update(per_task - len(todo))
        if not todo:
            continue
        try:
            env = make_task(sim, task, seed)
        except Exception as e:  # one broken task must not stop the corpus
            s.failures[task] = f"{type(e).__name__}: {e}"
            log.warning("%s: skipped (%s)", task, s.failures[task])
            if progress is not None:
                progress.update(len(todo))
            continue
        try:
            for k in todo:
                xyz, rgb = capture_scene(env, k, seed)
                atomic_write_bytes(scene_path(out, task, k), npz_bytes(xyz=xyz, color=rgb))
                s.written += 1
                s.points.append(len(xyz))
                if progress is not None:
                    progress.update(1)
        finally:
            env.close()
    return s

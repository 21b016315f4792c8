"""The ``lerobot`` policy kind: a policy LeRobot trained (``lerobot-train``: ACT, Diffusion Policy, ...) acting in
mov3d's simulators, every control step (``mov3d eval --policy lerobot:RUN``; docs/results.md "Beside LeRobot's
policies").

LeRobot's Python and torch conflict with mov3d's venv, so the policy runs in LeRobot's own interpreter
(``$MOV3D_LEROBOT_PYTHON``, else the repo's ``.venv-lerobot/bin/python`` that ``make lerobot`` builds), in a
subprocess speaking the framed JSON + .npy messages of ``lerobot_worker.py`` over its stdin and stdout — the
boundary: mov3d sends the observation the policy was trained on and gets the simulator action back.

``RUN`` is a ``lerobot-train`` output folder (its last checkpoint), one of its ``checkpoints/<step>``, or a
``pretrained_model`` folder. What the policy was trained on is read from its ``train_config.json``: the dataset
(``dataset.root``), whose ``meta/info.json`` names the cameras, their size and the state's elements, and whose
``meta/mov3d.json`` (mov3d's export) names the simulator's tasks and the episode seeds trained on (so an
evaluation on those layouts is refused, as for mov3d's runs). ``observation(frames, state)`` makes the observation
from a simulator's camera frames the way the export did (``mov3d.demos.lerobot.layout.resize_rgb``: rendered, then
resized by area) and ``observation.state`` as the export wrote it (``mov3d.sim.base.robot_state``).

``RUN/mov3d-train.json`` (written by ``mov3d train lerobot``) records the training seed, the CPU seconds of every
sitting and the learning curve; the evaluation copies them into results.json beside the weights' sha256.
"""

from __future__ import annotations

import json
import logging
import os
import struct
import subprocess
from pathlib import Path

import numpy as np

from mov3d.errors import Mov3dError
from mov3d.policy.kinds import ActTiming

log = logging.getLogger(__name__)

KIND = "lerobot"
WORKER = Path(__file__).with_name("lerobot_worker.py")
TRAIN_RECORD = "mov3d-train.json"
WEIGHTS = "model.safetensors"


def lerobot_python() -> str:
    """The interpreter LeRobot runs in: ``$MOV3D_LEROBOT_PYTHON``, else ``.venv-lerobot/bin/python`` of this
    checkout (``make lerobot``), else one clear line saying how to get one."""
    env = os.environ.get("MOV3D_LEROBOT_PYTHON")
    if env:
        return env
    here = Path(__file__).resolve().parents[2] / ".venv-lerobot" / "bin" / "python"
    if here.exists():
        return str(here)
    raise Mov3dError("a lerobot policy runs in LeRobot's own Python: `make lerobot` (builds .venv-lerobot), or set "
                     "MOV3D_LEROBOT_PYTHON to a Python >= 3.12 with lerobot 0.6.1")


def pretrained_dir(run: Path) -> Path:
    """The ``pretrained_model`` folder of ``run`` (module docstring); one line when there is none."""
    run = Path(run)
    for cand in (run, run / "pretrained_model", run / "checkpoints" / "last" / "pretrained_model"):
        if (cand / "config.json").exists() and (cand / WEIGHTS).exists():
            return cand
    steps = sorted((run / "checkpoints").glob("[0-9]*/pretrained_model")) if (run / "checkpoints").exists() else []
    if steps:
        return steps[-1]
    raise Mov3dError(f"no LeRobot policy at {run} (expected {WEIGHTS} + config.json, a lerobot-train output folder "
                     f"or one of its checkpoints)")


def run_of(pretrained: Path) -> Path:
    """The lerobot-train output folder a ``pretrained_model`` folder belongs to (itself when it is not in one)."""
    p = Path(pretrained)
    if p.name == "pretrained_model" and p.parent.parent.name == "checkpoints":
        return p.parent.parent.parent
    return p.parent if p.name == "pretrained_model" else p


class LeRobotPolicy:
    """A LeRobot policy behind the worker (module docstring). ``control = "dense"``: one simulator action per
    control step; ``cameras``: the simulator cameras it sees, at ``size`` pixels; ``tasks``: mov3d's task names of
    the episodes it was trained on; ``meta``: the training record (``demos.seeds`` for the disjointness check)."""

    control = "dense"

    def __init__(self, run: Path, overrides: dict | None = None):
        self.overrides = dict(overrides or {})  # config fields set before the policy loads (how it samples)
        self.pretrained = pretrained_dir(run)
        self.run = run_of(self.pretrained)
        self.config = json.loads((self.pretrained / "config.json").read_text())
        self.type = self.config.get("type")
        train_cfg = self.pretrained / "train_config.json"
        tc = json.loads(train_cfg.read_text()) if train_cfg.exists() else {}
        root = (tc.get("dataset") or {}).get("root")
        if not root or not (Path(root) / "meta" / "info.json").exists():
            raise Mov3dError(f"{self.pretrained}: its train_config.json does not name a dataset on this machine "
                             f"(dataset.root = {root!r}); the observation it was trained on is read from there")
        self.dataset = Path(root)
        info = json.loads((self.dataset / "meta" / "info.json").read_text())
        side_path = self.dataset / "meta" / "mov3d.json"
        side = json.loads(side_path.read_text()) if side_path.exists() else {}
        from mov3d.demos.lerobot.layout import IMAGES_PREFIX, STATE, state_names

        inputs = self.config.get("input_features") or {}
        self.image_keys = [k for k in inputs if k.startswith(IMAGES_PREFIX)]
        self.cameras = tuple(k[len(IMAGES_PREFIX):] for k in self.image_keys)
        shapes = {tuple(inputs[k]["shape"][-2:]) for k in self.image_keys}
        if len(shapes) != 1 or len(next(iter(shapes))) != 2 or len(set(next(iter(shapes)))) != 1:
            raise Mov3dError(f"{self.pretrained}: its cameras are not one square size ({sorted(shapes)})")
        self.size = int(next(iter(shapes))[0])
        names = info["features"].get(STATE, {}).get("names") or []
        joints = len(names) - len(state_names(0))
        if STATE in inputs and names != state_names(joints):
            raise Mov3dError(f"{self.dataset}: observation.state is not mov3d's ({', '.join(names[:8])} ...): the "
                             f"simulator cannot give this policy its state")
        self.uses_state = STATE in inputs
        self.sim = side.get("sim")
        self.tasks = tuple(dict.fromkeys(e["task"] for e in side.get("episodes", [])))
        seeds: dict = {}
        for e in side.get("episodes", []):
            seeds.setdefault(e["task"], []).append([e.get("seed"), e.get("episode_seed")])
        self._texts = task_texts(self.dataset, side)
        record_path = self.run / TRAIN_RECORD
        self.record = json.loads(record_path.read_text()) if record_path.exists() else {}
        self.meta = {"kind": KIND, "demos": {"seeds": seeds, "path": str(self.dataset)}, "lerobot_policy": self.type,
                     "train": self.record}
        self._proc = None
        self.timing = ActTiming()  # act_dense's calls and seconds (mov3d eval's act_ms_per_call)
        self.n_action_steps = None

    def __repr__(self) -> str:
        return f"LeRobotPolicy({self.type}, cameras={self.cameras}, size={self.size}, run={self.run})"

    @property
    def weights(self) -> Path:
        return self.pretrained / WEIGHTS

    def task_text(self, task: str) -> str:
        """The LeRobot task string of mov3d's ``task`` (what its episodes carry; the name itself if unknown)."""
        return self._texts.get(task, task)

    # -- the worker -------------------------------------------------------------------------------------------
    def _start(self) -> None:
        if self._proc is not None:
            return
        py = lerobot_python()
        env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
        self._proc = subprocess.Popen([py, str(WORKER)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        reply, _ = self._call({"op": "load", "path": str(self.pretrained),
                               "threads": int(env["OMP_NUM_THREADS"]), "overrides": self.overrides})
        self.n_action_steps = reply.get("n_action_steps")

    def _call(self, header: dict, arrays: dict | None = None) -> tuple[dict, dict]:
        from mov3d.policy.lerobot_worker import read_message, write_message  # the same framing both sides

        try:
            write_message(self._proc.stdin, header, arrays)
            reply, out = read_message(self._proc.stdout)
        except (BrokenPipeError, OSError, struct.error) as e:
            raise Mov3dError(f"the LeRobot worker ({lerobot_python()}) stopped: {type(e).__name__}: {e}") from None
        if reply is None:
            raise Mov3dError(f"the LeRobot worker ({lerobot_python()}) exited (code {self._proc.poll()}); its "
                             f"messages are above")
        if not reply.get("ok"):
            raise Mov3dError(f"LeRobot policy {self.pretrained}: {reply.get('error')}")
        return reply, out

    def worker_cpu_s(self) -> float:
        """The worker's CPU seconds so far (its start, the interpreter and lerobot's import included)."""
        self._start()
        return float(self._call({"op": "cpu"})[0]["cpu_s"])

    def close(self) -> None:
        if self._proc is not None:
            try:
                self._call({"op": "close"})
            except Exception:  # noqa: BLE001 - closing: the process is ended below either way
                pass
            self._proc.stdin.close()
            self._proc.wait(timeout=30)
            self._proc = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass

    # -- acting -----------------------------------------------------------------------------------------------
    def reset(self) -> None:
        """A new episode: the policy's action queue emptied."""
        self._start()
        self._call({"op": "reset"})

    def observation(self, frames, state: np.ndarray) -> dict:
        """The simulator's camera frames (``CameraFrame``s; the policy's cameras, any others ignored) and the robot
        state (``sim.base.robot_state``) -> the arrays the policy was trained on."""
        from mov3d.demos.lerobot.layout import STATE, resize_rgb

        by_name = {f.name: f for f in frames}
        missing = [c for c in self.cameras if c not in by_name]
        if missing:
            raise Mov3dError(f"the LeRobot policy sees cameras {', '.join(self.cameras)}; the simulator renders "
                             f"{', '.join(by_name)}")
        obs = {k: resize_rgb(by_name[c].rgb, self.size) for k, c in zip(self.image_keys, self.cameras)}
        if self.uses_state:
            obs[STATE] = np.asarray(state, np.float32)
        return obs

    def act_dense(self, frames, state: np.ndarray, task: str) -> np.ndarray:
        """One control step: the observation -> the simulator action [A] (LeRobot's ``select_action``)."""
        self._start()  # the worker's start is not counted: it happens once
        with self.timing.timed():
            _, out = self._call({"op": "act", "task": self.task_text(task)}, self.observation(frames, state))
        return np.asarray(out["action"], np.float64)


def task_texts(dataset: Path, sidecar: dict) -> dict:
    """mov3d task -> the LeRobot task string of its episodes (the episode index's ``tasks`` by the sidecar's
    episode entries)."""
    import pyarrow.parquet as pq

    by_episode = {}
    for f in sorted((Path(dataset) / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
        for row in pq.read_table(f, columns=["episode_index", "tasks"]).to_pylist():
            by_episode[int(row["episode_index"])] = (row["tasks"] or [""])[0]
    return {e["task"]: by_episode[int(e["episode_index"])] for e in sidecar.get("episodes", [])
            if int(e["episode_index"]) in by_episode}


def load(run: Path, overrides: dict | None = None) -> LeRobotPolicy:
    """The LeRobot policy of ``run``; ``overrides``: config fields set before it loads (``lerobot:RUN:F=V``)."""
    return LeRobotPolicy(Path(run), overrides)

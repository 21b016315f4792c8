"""A trained policy on a robot: one call per control step, a camera driver's arrays in, the next keyframe out.

    policy = mov3d.policy.load("RUN")               # the run folder, or RUN/policy.safetensors
    action = policy.act(rgb, depth, K, T_base_optical, task="pick-bear")
    action.position, action.quaternion, action.gripper_open      # base frame; x y z w; bool

Inputs, as ROS camera drivers give them (docs/deploy.md; frames after ROS REP 103/105):

- ``rgb`` (H, W, 3) uint8, RGB order; ``depth`` (H, W) float metres, aligned to the colour image (0 or NaN =
  no reading, as are inf, negative values and readings beyond frames_to_cloud's 10 m; a driver's 16UC1
  millimetres: ``depth_mm * 0.001``);
- ``intrinsics``: camera_info ``K`` (3 x 3, or its 9 row-major values), ROS's pixel convention (a pixel's
  centre at integer coordinates);
- ``camera_to_base``: the 4 x 4 pose ``T_base_optical`` of the camera's *optical* frame (x right, y down, z
  forward) in the robot's base frame: ``p_base = T @ p_optical``;
- several cameras: a list (or tuple) of each, in the same order.

``act`` is the simulator's path too (``mov3d.sim.policies.cloud_decision`` calls ``act_on_cloud``), after one
conversion:

1. ``geometry.camera_from_ros`` -> mov3d camera dicts; ``views.frames_to_cloud`` -> the coloured cloud in the
   base frame, cropped to the policy's workspace ``bounds``;
2. the policy's orthographic views (``inputs.cloud_views`` with the run's ``ViewSettings``: the [render]
   settings of the recipe the policy was trained with, recorded in policy.json);
3. the policy kind's ``act_on_cloud`` (``mov3d.policy.kinds``): for ``rvt``, the network under ``torch.no_grad``
   in eval mode, position = ``rvt.predict_point`` (the point inside ``bounds`` whose projections score highest over
   the views), gripper open = class 1 of the gripper head, orientation = the centre of each Euler axis' highest
   class (``rotation.bins_to_quat``), identity (0, 0, 0, 1) when the policy predicts none.

Deterministic: the same inputs give the identical Action (no sampling, no dropout in eval mode; the same
threads and device). Nothing here imports the trainer, the simulator or a recipe file.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch

from mov3d_client.action import Action, check_frames  # what act takes and gives, shared with `mov3d serve`'s client
from mov3d.geometry import camera_from_ros
from mov3d.errors import Mov3dError
from mov3d.policy.inputs import ViewSettings
from mov3d.policy.kinds import ActTiming
from mov3d.policy.views import RENDER_KEYS, frames_to_cloud

log = logging.getLogger(__name__)


class Policy:
    """A multiview policy ready to act (module docstring). ``tasks``: the task names it was trained on, in the
    order of its task table; ``bounds``: its workspace (x0, y0, z0, x1, y1, z1) m in the base frame; ``views``:
    the virtual views it renders."""

    control = "keyframe"  # one decision per keyframe, driven through the simulator's controller

    def __init__(self, model, render: dict | None = None, device: str | torch.device = "cpu"):
        """``model``: a policy kind's model (``mov3d.policy.kinds``); ``render``: the recipe [render] table the policy
        was trained with (``RENDER_KEYS``); None: base.toml's."""
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.cfg = model.cfg
        self.tasks = tuple(self.cfg.tasks)
        self.bounds = tuple(float(v) for v in self.cfg.bounds)
        self.views = tuple(self.cfg.views)
        self.settings = ViewSettings.of_config(self.cfg, render)
        self.meta = getattr(model, "meta", {})
        self.timing = ActTiming()  # act_on_cloud's calls and seconds (mov3d eval's act_ms_per_call)

    def __repr__(self) -> str:
        return f"Policy({self.model.kind}, tasks={self.tasks}, views={self.views}, bounds={self.bounds}, device={self.device})"

    # ------------------------------------------------------------------------------------------- inputs

    def task_index(self, task: str | None) -> int:
        """The task's row in the policy's task table; None is allowed when it has one task (or none)."""
        if task is None:
            if len(self.tasks) <= 1:
                return 0
            raise Mov3dError(f"this policy was trained on {len(self.tasks)} tasks; name one with task=...: "
                             f"{', '.join(self.tasks)}")
        if task not in self.tasks:
            raise Mov3dError(f"unknown task {task!r}; this policy knows: {', '.join(self.tasks) or '(none)'}")
        return self.tasks.index(task)

    def cameras(self, rgb, depth, intrinsics, camera_to_base) -> dict[str, dict]:
        """ROS-convention camera arrays (one camera, or lists of them) -> mov3d camera dicts ``camera0``, ...
        (``geometry.camera_from_ros``; depth float64 metres with NaN and inf set to 0: no reading)."""
        try:
            frames = check_frames(rgb, depth, intrinsics, camera_to_base)  # the checks the client makes, one home
        except ValueError as e:
            raise Mov3dError(str(e)) from None
        out = {}
        for i, (c, d, K, T) in enumerate(frames):
            K_m, E_m = camera_from_ros(K, T)
            out[f"camera{i}"] = {"rgb": c, "depth": np.where(np.isfinite(d), d, 0.0).astype(np.float64),
                                 "intrinsics": K_m, "extrinsics": E_m}
        return out

    def cloud(self, rgb, depth, intrinsics, camera_to_base) -> tuple[np.ndarray, np.ndarray]:
        """The cameras' coloured cloud in the base frame, cropped to ``bounds``: (xyz (N, 3) float32 m,
        rgb (N, 3) uint8); pixels without a reading are dropped."""
        return frames_to_cloud(self.cameras(rgb, depth, intrinsics, camera_to_base), self.bounds)

    # ------------------------------------------------------------------------------------------- acting

    def act(self, rgb, depth, intrinsics, camera_to_base, task: str | None = None) -> Action:
        """One control step: the cameras' images and calibration -> the next keyframe (module docstring)."""
        ti = self.task_index(task)
        xyz, colours = self.cloud(rgb, depth, intrinsics, camera_to_base)
        return self.act_on_cloud(xyz, colours, ti)

    def act_on_cloud(self, xyz: np.ndarray, rgb: np.ndarray, task: str | int | None = None, blank: bool = False,
                     views_out: list | None = None) -> Action:
        """The next keyframe from a base-frame cloud (N, 3) m with colours (N, 3) uint8 (points outside
        ``bounds`` are dropped); ``task`` a name or a task-table row. The evaluation's options: ``blank`` renders
        empty views (the blank-image control); ``views_out`` gets the rendered views side by side (S, V*S, 3)."""
        ti = task if isinstance(task, int) else self.task_index(task)
        if len(xyz) == 0 and not blank:
            log.warning("no depth reading lies inside the policy's bounds %s: check camera_to_base "
                        "(T_base_optical) and policy.bounds; acting on empty views", self.bounds)
        with self.timing.timed():
            return self.model.act_on_cloud(xyz, rgb, ti, self.settings, blank=blank, views_out=views_out)

    def info(self) -> dict:
        """What a client is told of the policy: its tasks, workspace, views, and its kind's own (``model.info``)."""
        return {"tasks": list(self.tasks), "bounds": list(self.bounds), "views": list(self.views), **self.model.info()}


def load(run: str | Path, device: str | torch.device = "cpu") -> Policy:
    """A trained policy ready to act: ``run`` is the run folder or its ``policy.safetensors``
    (``mov3d.policy.io.load_policy``; nothing is unpickled). Its views are rendered with the [render] settings
    recorded in its policy.json (base.toml's for a policy.json without them)."""
    from mov3d.policy.io import load_policy

    return from_model(load_policy(Path(run)), device)


def from_model(model, device: str | torch.device = "cpu") -> Policy:
    """A loaded (or just trained) model as a ``Policy``, rendering with the [render] settings its policy.json
    records (``model.meta["recipe"]["render"]``; base.toml's when it records none)."""
    render = ((getattr(model, "meta", None) or {}).get("recipe") or {}).get("render") or {}
    return Policy(model, render if all(k in render for k in RENDER_KEYS) else None, device)

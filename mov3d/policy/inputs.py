"""Frames -> a keyframe policy's input, in one place, with the settings the policy's run recorded.

    cameras (RGB-D, calibrated)  --frames_to_cloud-->  one world cloud cropped to the workspace ``bounds``
                                 --render_policy_views-->  the policy's ``views`` at ``size`` px (scene mode)

``ViewSettings`` holds what decides the input: the workspace bounds, the views, their size and the recipe's
[render] settings (``views.RENDER_KEYS``; None: base.toml's). ``ViewSettings.of_policy`` reads them from a loaded
policy (its config and the recipe its policy.json recorded), ``of_recipe`` from a recipe — so the simulator's
runners, the training batches, the perturbation figure, the visibility measure and the probe all give a policy
(or an encoder) the views it was trained on. ``cloud_views`` renders a cloud; ``frames_views`` starts from the
cameras.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mov3d.policy.views import RENDER_KEYS, frames_to_cloud, render_policy_views


@dataclass(frozen=True)
class ViewSettings:
    bounds: tuple  # (x0, y0, z0, x1, y1, z1) m
    views: tuple  # the views' names (docs/cameras.md)
    size: int  # px
    render: tuple | None = None  # ((key, value), ...) of the recipe's [render] RENDER_KEYS; None: base.toml's

    @classmethod
    def of_config(cls, cfg, render: dict | None = None) -> ViewSettings:
        """A policy config's bounds, views and image size, with ``render`` (a [render] table) or base.toml's."""
        r = tuple((k, render[k]) for k in RENDER_KEYS) if render and all(k in render for k in RENDER_KEYS) else None
        return cls(tuple(float(v) for v in cfg.bounds), tuple(cfg.views), int(cfg.img_size), r)

    @classmethod
    def of_policy(cls, model) -> ViewSettings:
        """A loaded policy's (``model.cfg`` and the [render] table its policy.json's recipe recorded)."""
        render = ((getattr(model, "meta", None) or {}).get("recipe") or {}).get("render") or None
        return cls.of_config(model.cfg, render)

    @classmethod
    def of_recipe(cls, recipe: dict, bounds=None) -> ViewSettings:
        """A recipe's [policy] views and size and its [render] table; ``bounds``: another workspace (None: the
        recipe's ``policy.bounds``)."""
        p = recipe["policy"]
        r = recipe.get("render") or {}
        return cls(tuple(float(v) for v in (bounds if bounds is not None else p["bounds"])), tuple(p["views"]),
                   int(p["img_size"]), tuple((k, r[k]) for k in RENDER_KEYS) if all(k in r for k in RENDER_KEYS)
                   else None)

    def with_bounds(self, bounds) -> ViewSettings:
        return ViewSettings(tuple(float(v) for v in bounds), self.views, self.size, self.render)


def cloud_views(xyz: np.ndarray, rgb: np.ndarray, s: ViewSettings, blank: bool = False):
    """A world cloud (points outside ``s.bounds`` are dropped by the renderer's crop) -> (rgb uint8 [V, S, S, 3],
    depth uint16 [V, S, S], the views' cameras). ``blank``: empty views with the same cameras."""
    return render_policy_views(xyz, rgb, s.bounds, s.views, s.size, blank=blank,
                               render=dict(s.render) if s.render is not None else None)


def frames_views(cameras: dict, s: ViewSettings, blank: bool = False):
    """Per-camera dicts (rgb, depth m, intrinsics, extrinsics cam -> world, near, far) -> the policy's views
    (``cloud_views`` of their cloud cropped to ``s.bounds``)."""
    xyz, rgb = frames_to_cloud(cameras, s.bounds)
    return cloud_views(xyz, rgb, s, blank)


@dataclass
class Sample:
    """One training sample of a keyframe policy: the cloud of an episode frame (cropped to the workspace) and the
    next keyframe's target — what ``mov3d.train.finetune.load_samples`` reads from demonstrations and a kind's
    ``make_batch`` turns into its input."""

    task: int
    xyz: np.ndarray  # [N, 3] float32 m
    rgb: np.ndarray  # [N, 3] uint8
    target: np.ndarray  # [3]
    gripper_open: float
    quaternion: np.ndarray | None = None  # [4] x y z w, the target orientation (rotation training only)
    keyframe: int = 0  # which of its episode's keyframes the target is (0: the first)

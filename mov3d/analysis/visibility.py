"""How much of the policy's own input a perturbation changes: the clean and the perturbed scene of the same
episode, observed as the policy observes them, compared pixel by pixel.

Episode e of task T (sim seed s): ``make_task(sim, T, s)`` and ``make_task(sim, T, s, perturbation=Perturbation(f))``,
both reset with ``EVAL_SEEDS[0] + e`` (``mov3d eval``'s reset of evaluation episode e), then each observed as a
learned policy observes its first keyframe (``mov3d.sim.policies.cloud_decision``,
``mov3d.analysis.perturbation_figure``): ``sim.base.policy_cloud`` (the cameras' merged cloud, cropped to the
policy's workspace) -> the policy's views (``mov3d.policy.inputs.cloud_views`` with its run's ``ViewSettings``). For a set of (task, episode) renders

    policy fraction = #{(render, view, u, v): RGB or depth differs} / #(render, view, u, v)

over the policy's views, and the same over the cameras' frames (RGB or depth of ``sim.observe()``); plus how many
renders' cropped clouds differ. A factor whose changes the cameras see but whose cropped cloud stays identical
changes only what lies outside the policy's workspace bounds. Textures: the procedural ones (an evaluation run
without ``--textures``). Deterministic: the layouts and the factors' draws are seeded, the renderer is MuJoCo's.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)


@dataclass
class PolicyInput:
    """What a policy is given at an episode's first observation."""

    cameras: dict  # camera name -> rgb [H, W, 3] uint8, depth [H, W] m, intrinsics, extrinsics (camera_dicts)
    xyz: np.ndarray  # [N, 3] the merged cloud cropped to the workspace bounds
    rgb: np.ndarray  # [N, 3]
    views_rgb: np.ndarray  # [V, S, S, 3] uint8
    views_depth: np.ndarray  # [V, S, S]


@dataclass
class ViewChange:
    """Pixel counts of clean vs perturbed renders of one setting (summed over the tasks it applies to)."""

    setting: str
    tasks: list = field(default_factory=list)  # the tasks compared (those the setting applies to)
    episodes: list = field(default_factory=list)  # the episode indices compared per task
    policy_changed: int = 0  # pixels of the policy's views that differ (RGB or depth)
    policy_pixels: int = 0  # renders x views x S x S
    camera_changed: int = 0  # pixels of the cameras' frames that differ (RGB or depth)
    camera_pixels: int = 0
    cloud_changed: int = 0  # renders whose cropped cloud differs
    renders: int = 0  # (task, episode) pairs compared

    @property
    def policy_fraction(self) -> float:
        return self.policy_changed / self.policy_pixels if self.policy_pixels else float("nan")

    @property
    def camera_fraction(self) -> float:
        return self.camera_changed / self.camera_pixels if self.camera_pixels else float("nan")

    def add(self, other: "ViewChange") -> None:
        """Add another task's counts (same setting)."""
        self.tasks += [t for t in other.tasks if t not in self.tasks]
        self.episodes = self.episodes or list(other.episodes)
        for k in ("policy_changed", "policy_pixels", "camera_changed", "camera_pixels", "cloud_changed", "renders"):
            setattr(self, k, getattr(self, k) + getattr(other, k))


def policy_input(sim, episode: int, settings) -> PolicyInput:
    """Reset ``sim`` to evaluation episode ``episode`` and observe it as a learned policy does (``settings``: the
    policy's ``mov3d.policy.inputs.ViewSettings``)."""
    from mov3d.policy.inputs import cloud_views
    from mov3d.sim.base import EVAL_SEEDS, camera_dicts, policy_cloud

    sim.reset(EVAL_SEEDS[0] + episode)  # evaluation episode e: the reset seed 1,000,000 + e (mov3d eval)
    frames = sim.observe()
    cams = camera_dicts(frames, sim.near, sim.far)
    xyz, rgb = policy_cloud(sim, settings.bounds, frames)
    views_rgb, views_depth, _ = cloud_views(xyz, rgb, settings)
    return PolicyInput(cams, xyz, rgb, views_rgb, views_depth)


def compare_inputs(setting: str, task: str, episode: int, clean: PolicyInput, pert: PolicyInput) -> ViewChange:
    """The pixel counts of one clean / perturbed pair of the same episode: a pixel differs if any RGB channel or
    the depth differs."""
    views = (clean.views_rgb != pert.views_rgb).any(axis=-1) | (clean.views_depth != pert.views_depth)  # [V, S, S]
    cam_changed = cam_pixels = 0
    for name, c in clean.cameras.items():
        p = pert.cameras[name]
        cam_changed += int(((c["rgb"] != p["rgb"]).any(axis=-1) | (c["depth"] != p["depth"])).sum())
        cam_pixels += int(c["depth"].size)
    same_cloud = (clean.xyz.shape == pert.xyz.shape and np.array_equal(clean.xyz, pert.xyz)
                  and np.array_equal(clean.rgb, pert.rgb))
    return ViewChange(setting, [task], [episode], int(views.sum()), int(views.size), cam_changed, cam_pixels,
                      int(not same_cloud), 1)


def clean_inputs(task: str, episodes: list[int], seed: int, settings,
                 sim_name: str = "metaworld") -> dict[int, PolicyInput]:
    """The clean scene's policy input per episode (the simulator's own model: no perturbation)."""
    from mov3d.sim import make_task

    sim = make_task(sim_name, task, seed)
    try:
        return {e: policy_input(sim, e, settings) for e in episodes}
    finally:
        sim.close()


def view_change(task: str, setting: str, episodes: list[int], seed: int, settings,
                clean: dict[int, PolicyInput] | None = None, sim_name: str = "metaworld") -> ViewChange:
    """Clean vs ``setting`` (a factor or ``all``) on ``episodes`` of ``task``; ``clean``: the clean inputs when
    already rendered (``clean_inputs``). A setting with nothing to change in the task: no renders (n/a)."""
    from mov3d.sim import make_task
    from mov3d.sim.perturb import Perturbation

    pert = Perturbation(setting)
    sim = make_task(sim_name, task, seed, perturbation=pert)
    try:
        if not sim.perturbation.applicable:
            return ViewChange(setting)
        clean = clean if clean is not None else clean_inputs(task, episodes, seed, settings, sim_name)
        out = ViewChange(setting)
        for e in episodes:
            out.add(compare_inputs(setting, task, e, clean[e], policy_input(sim, e, settings)))
        return out
    finally:
        sim.close()


def changed_pixel_fraction(task: str, factor: str, episodes: list[int], seed: int, settings) -> float:
    """The fraction of the policy's view pixels (RGB or depth) that ``factor`` changes on ``episodes`` of
    ``task`` (NaN where the factor has nothing to change in the task)."""
    return view_change(task, factor, episodes, seed, settings).policy_fraction


def settings_view_changes(tasks: list[str], settings: list[str], episodes: list[int], seed: int,
                          view_settings) -> dict[str, ViewChange]:
    """Per setting, the counts summed over the tasks it applies to (each task's clean inputs rendered once), in the
    views of ``view_settings`` (the evaluated policies' ``ViewSettings``)."""
    out = {s: ViewChange(s, episodes=list(episodes)) for s in settings}
    for task in tasks:
        clean = clean_inputs(task, episodes, seed, view_settings)
        for s in settings:
            vc = view_change(task, s, episodes, seed, view_settings, clean)
            out[s].add(vc)
            log.info("%s %s: %d / %d policy pixels changed", task, s, vc.policy_changed, vc.policy_pixels)
    return out


def pct(changed: int, total: int) -> str:
    """A changed-pixel share as text: one decimal, and never "0.0 %" for a change that exists."""
    if not total:
        return "n/a"
    x = 100 * changed / total
    return "<0.1 %" if 0 < x < 0.05 else f"{x:.1f} %"


def invisible_reason(vc: ViewChange) -> str | None:
    """Why the policy sees none of the setting's change, from the counts; None where its views do change (or
    nothing was compared)."""
    if not vc.renders or vc.policy_changed:
        return None
    said = f"{pct(0, vc.policy_pixels)} of the policy's pixels change"
    if vc.camera_changed == 0:
        return f"{said}; the cameras' images do not change either"
    if vc.cloud_changed == 0:
        return (f"{said}, while {pct(vc.camera_changed, vc.camera_pixels)} of the cameras' pixels do: every change "
                "lies outside the policy's cropped workspace (the cropped cloud is identical)")
    return f"{said}: the cropped cloud changes in {vc.cloud_changed} of {vc.renders} renders, its rendered views do not"

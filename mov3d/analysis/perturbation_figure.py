"""perturbations.png: what a policy sees of one episode per task, clean and under each perturbation setting.

Each cell is the policy's input views: the cameras' merged cloud (``mov3d.sim.base.policy_cloud``)
re-rendered into the views of the policy's config (``render_policy_views``), exactly as an evaluated episode's
first observation. Rows = settings (clean first), columns = tasks x views; a factor with nothing to change in a
task is a grey ``n/a`` block.
"""

from __future__ import annotations

import io
from pathlib import Path

from mov3d.store.atomic import atomic_write_bytes


def write_perturbation_figure(path: Path, tasks: list[str], settings: list[str], seed: int, policy=None,
                              textures: list | None = None, episode: int = 0, view_px: int = 112,
                              sim: str = "metaworld") -> Path:
    """perturbations.png: for episode ``episode`` of each task (columns), the policy's input views (the merged
    cloud re-rendered into the views of ``policy``'s run — a run folder; None: the default
    ``PolicyConfig``'s views over each simulator's workspace) in the clean scene (first row) and under each perturbation setting (rows), on simulator
    ``sim``."""
    from PIL import Image, ImageDraw

    from mov3d.policy.inputs import ViewSettings, cloud_views
    from mov3d.policy.rvt import PolicyConfig
    from mov3d.sim import make_task
    from mov3d.sim.base import EVAL_SEEDS, policy_cloud
    from mov3d.sim.perturb import CLEAN, Perturbation

    if policy is not None:
        from mov3d.policy.io import load_policy

        vs = ViewSettings.of_policy(load_policy(Path(policy)))  # the run's views and its recorded [render]
    else:
        vs = None  # the default policy's views, over each simulator's own workspace
    rows = [CLEAN] + [s for s in settings if s != CLEAN]
    default = ViewSettings.of_config(PolicyConfig())
    label_w, head_h, nv = 150, 20, len((vs or default).views)
    canvas = Image.new("RGB", (label_w + len(tasks) * nv * view_px, head_h + len(rows) * view_px), "white")
    draw = ImageDraw.Draw(canvas)
    for j, task in enumerate(tasks):
        draw.text((label_w + j * nv * view_px + 4, 4), task, fill="black")
        for i, setting in enumerate(rows):
            y, x = head_h + i * view_px, label_w + j * nv * view_px
            if j == 0:
                draw.text((4, y + view_px // 2), setting, fill="black")
            pert = None if setting == CLEAN else Perturbation(setting, textures)
            env = make_task(sim, task, seed, perturbation=pert)
            try:
                if env.perturbation is not None and not env.perturbation.applicable:
                    draw.rectangle([x, y, x + nv * view_px - 1, y + view_px - 1], fill=(200, 200, 200))
                    draw.text((x + nv * view_px // 2 - 8, y + view_px // 2), "n/a", fill="black")
                    continue
                env.reset(EVAL_SEEDS[0] + episode)  # evaluation episode e: the reset seed 1,000,000 + e
                task_vs = vs if vs is not None else default.with_bounds(env.default_bounds())
                xyz, rgb = policy_cloud(env, task_vs.bounds)
                views, _, _ = cloud_views(xyz, rgb, task_vs)  # [V, S, S, 3]
            finally:
                env.close()
            for v in range(nv):
                im = Image.fromarray(views[v]).resize((view_px, view_px), Image.BILINEAR)
                canvas.paste(im, (x + v * view_px, y))
    buf = io.BytesIO()
    canvas.save(buf, format="PNG")
    atomic_write_bytes(path, buf.getvalue())
    return path

"""Reporting evaluations under perturbation: perturbations.png, COLOSSEUM's Fig. 1b tables.

- ``write_perturbation_figure``: the policy's input views of one episode per task, clean and under each factor;
- ``perturbation_summary``: one evaluation's policies x conditions (in results.md);
- ``pooled_perturbation_table``: several evaluations' results.csv, training seeds pooled per condition
  (``mov3d eval-table``; docs/results.md).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

from mov3d.sim.evaluate import EVAL_SEED_OFFSET, TaskResult, wilson
from mov3d.store.atomic import atomic_write_bytes


def write_perturbation_figure(path: Path, tasks: list[str], conditions: list[str], seed: int, policy=None,
                              textures: list | None = None, episode: int = 0, view_px: int = 112) -> Path:
    """perturbations.png: for episode ``episode`` of each task (columns), the policy's input views (the merged
    cloud re-rendered into the views of ``policy``'s config — a run folder; None: the default
    ``PolicyConfig``) in the clean scene (first row) and under each condition (rows)."""
    from PIL import Image, ImageDraw

    from mov3d.policy.rvt import PolicyConfig
    from mov3d.policy.views import frames_to_cloud, render_policy_views
    from mov3d.sim.metaworld import MetaWorldTask, camera_dicts
    from mov3d.sim.perturb import CLEAN, Perturbation

    if policy is not None:
        from mov3d.policy.io import load_policy

        cfg = load_policy(Path(policy)).cfg
    else:
        cfg = PolicyConfig()
    conds = [CLEAN] + [c for c in conditions if c != CLEAN]
    label_w, head_h, nv = 150, 20, len(cfg.views)
    canvas = Image.new("RGB", (label_w + len(tasks) * nv * view_px, head_h + len(conds) * view_px), "white")
    draw = ImageDraw.Draw(canvas)
    for j, task in enumerate(tasks):
        draw.text((label_w + j * nv * view_px + 4, 4), task, fill="black")
        for i, cond in enumerate(conds):
            y, x = head_h + i * view_px, label_w + j * nv * view_px
            if j == 0:
                draw.text((4, y + view_px // 2), cond, fill="black")
            pert = None if cond == CLEAN else Perturbation(cond, textures)
            sim = MetaWorldTask(task, seed, perturbation=pert)
            if pert is not None and not pert.applicable:
                draw.rectangle([x, y, x + nv * view_px - 1, y + view_px - 1], fill=(200, 200, 200))
                draw.text((x + nv * view_px // 2 - 8, y + view_px // 2), "n/a", fill="black")
                sim.close()
                continue
            sim.reset(EVAL_SEED_OFFSET + episode)
            xyz, rgb = frames_to_cloud(camera_dicts(sim.observe()), cfg.bounds)
            views, _, _ = render_policy_views(xyz, rgb, cfg.bounds, cfg.views, cfg.img_size)
            sim.close()
            for v in range(nv):
                im = Image.fromarray(views[v]).resize((view_px, view_px), Image.BILINEAR)
                canvas.paste(im, (x + v * view_px, y))
    buf = io.BytesIO()
    canvas.save(buf, format="PNG")
    atomic_write_bytes(path, buf.getvalue())
    return path


def perturbation_summary(results_by_policy: dict[str, list[TaskResult]], conds: list[str]) -> str:
    """COLOSSEUM's Fig. 1b as a table: per policy and condition, the success pooled over the tasks the condition
    applies to, [95% Wilson interval], and its change (points) from the clean setting on the same tasks."""
    head = "| policy | " + " | ".join(conds) + " |"
    lines = ["Success under each perturbation (pooled over the tasks it applies to; in parentheses: change from "
             "`none` on the same tasks, in points):", "", head, "|---|" + "---|" * len(conds)]
    for pol, results in results_by_policy.items():
        clean = {r.task: r for r in results if r.perturbation == "none"}
        cells = []
        for cond in conds:
            rs = [r for r in results if r.perturbation == cond and r.applicable]
            k, n = sum(r.successes for r in rs), sum(r.episodes for r in rs)
            if not n:
                cells.append("n/a" if any(r.perturbation == cond for r in results) else "–")
                continue
            lo, hi = wilson(k, n)
            c = f"{100 * k / n:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}]"
            base = [clean[r.task] for r in rs if r.task in clean]
            if cond != "none" and len(base) == len(rs):
                kb, nb = sum(b.successes for b in base), sum(b.episodes for b in base)
                c += f" ({100 * (k / n - kb / nb):+.0f})"
            cells.append(c)
        lines.append(f"| {pol} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def pooled_perturbation_table(csv_paths: list[Path]) -> str:
    """COLOSSEUM's Fig. 1b from several ``mov3d eval`` results.csv files: policies named ``<condition>-s<seed>``
    (one per training seed) pooled into their condition. Rows = conditions, columns = perturbations; a cell is
    the success over every seed's episodes of the tasks the factor applies to [95% Wilson interval], then the
    change from ``none`` in points (pooled) and, in parentheses, the range of that change over the training
    seeds (each seed against its own clean episodes on the same tasks): seed-to-seed spread, which episode
    intervals do not show."""
    from mov3d.sim.results import SEED_SUFFIX

    rows = []
    for p in csv_paths:
        with open(p, newline="") as f:
            rows += [r for r in csv.DictReader(f) if r["task"] != "average" and r["rate"] != "n/a"]
    if not rows:
        from mov3d.errors import Mov3dError

        raise Mov3dError(f"no evaluated episodes in {', '.join(map(str, csv_paths))}")
    group = lambda pol: SEED_SUFFIX.sub("", pol)  # noqa: E731
    conds = list(dict.fromkeys(r["perturbation"] for r in rows))
    conds = (["none"] if "none" in conds else []) + [c for c in conds if c != "none"]
    cell = {}  # (policy, perturbation, task) -> (successes, episodes)
    for r in rows:
        k = (r["policy"], r["perturbation"], r["task"])
        s, n = cell.get(k, (0, 0))
        cell[k] = (s + int(r["successes"]), n + int(r["episodes"]))
    groups = list(dict.fromkeys(group(r["policy"]) for r in rows))
    drops: dict[tuple[str, str], dict[str, float]] = {}  # (condition, factor) -> {training seed: drop, points}
    lines = ["| condition | seeds | " + " | ".join(conds) + " |", "|---|---|" + "---|" * len(conds)]
    for g in groups:
        pols = sorted({r["policy"] for r in rows if group(r["policy"]) == g})
        cells = []
        for c in conds:
            keys = [k for k in cell if k[1] == c and k[0] in pols]
            if not keys:
                cells.append("–")
                continue
            k_, n_ = sum(cell[k][0] for k in keys), sum(cell[k][1] for k in keys)
            lo, hi = wilson(k_, n_)
            text = f"{100 * k_ / n_:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}]"
            base = [(p, "none", t) for p, _, t in keys]
            if c != "none" and all(b in cell for b in base):
                kb, nb = sum(cell[b][0] for b in base), sum(cell[b][1] for b in base)
                for p in pols:
                    mine = [k for k in keys if k[0] == p]
                    if mine:
                        a = sum(cell[k][0] for k in mine) / sum(cell[k][1] for k in mine)
                        b = sum(cell[(p, "none", k[2])][0] for k in mine) / sum(cell[(p, "none", k[2])][1] for k in mine)
                        drops.setdefault((g, c), {})[_seed(p)] = 100 * (a - b)
                text += f" {100 * (k_ / n_ - kb / nb):+.0f}"
                per_seed = list(drops.get((g, c), {}).values())
                if len(per_seed) > 1:
                    text += f" ({min(per_seed):+.0f}…{max(per_seed):+.0f})"
            cells.append(text)
        lines.append(f"| {g} | {len(pols)} | " + " | ".join(cells) + " |")
    lines += ["", "Success pooled over the training seeds and the tasks each factor applies to [95% Wilson interval]; "
              "then the change from `none` on the same tasks in points, and in parentheses its range over the "
              "training seeds (each seed against its own clean episodes)."]
    lines += paired_drop_table(groups, [c for c in conds if c != "none"], drops)
    timing = episode_seconds(csv_paths)
    if timing:
        lines += ["", "Wall seconds per evaluated episode (task setup included), mean over the evaluations of each "
                  "perturbation set: " + "; ".join(f"{k} {v:.2f} s" for k, v in timing.items()) + "."]
    return "\n".join(lines) + "\n"


def _seed(policy: str) -> str:
    """The training seed of a policy named ``<condition>-s<seed>`` (the whole name where there is none)."""
    from mov3d.sim.results import SEED_SUFFIX

    m = SEED_SUFFIX.search(policy)
    return m.group(1) if m else policy


def paired_drop_table(groups: list[str], factors: list[str], drops: dict[tuple[str, str], dict[str, float]]) -> list[str]:
    """Does a condition lose less under a factor than the reference (the first condition)? Per factor, the
    paired difference over the shared training seeds s of the drops from clean, d_s = drop(A)_s - drop(ref)_s
    (points; > 0: A loses less), its mean [95 % t-interval] and the minimal detectable difference at 80 %
    power from the observed SD of d_s (``mov3d.sim.results.paired``). Empty with one condition or < 2 seeds."""
    import numpy as np

    from mov3d.sim.results import paired

    if len(groups) < 2:
        return []
    ref = groups[0]
    pts = lambda x: f"{round(x):+d}"  # noqa: E731  (an int: never "-0")
    out = []
    for g in groups[1:]:
        cells = []
        for c in factors:
            a, b = drops.get((g, c), {}), drops.get((ref, c), {})
            shared = sorted(set(a) & set(b))
            if len(shared) < 2:
                cells.append("–")
                continue
            r = paired(np.array([a[s] for s in shared]), np.array([b[s] for s in shared]))
            cells.append(f"{pts(r['mean'])} [{pts(r['ci_low'])}, {pts(r['ci_high'])}] (MDD {r['mdd']:.0f})")
        out.append(f"| {g} − {ref} | " + " | ".join(cells) + " |")
    if not out:
        return []
    return ["", f"Drop from clean, each condition against {ref}, paired over the shared training seeds (points; > 0: "
            "it loses less): mean [95% t-interval] (MDD: the smallest true difference a paired t-test detects with "
            "80% power at the observed seed-to-seed SD).", "",
            "| conditions | " + " | ".join(factors) + " |", "|---|" + "---|" * len(factors)] + out


def episode_seconds(csv_paths: list[Path]) -> dict[str, float]:
    """Mean wall seconds per evaluated episode per perturbation set (``none``, ``all``, ``none,all``, or "N
    factors" for the factors an evaluation ran together; eval records one time per policy over its whole set),
    from the results.json beside each results.csv (where it records them)."""
    import json

    got: dict[str, list[float]] = {}
    for p in csv_paths:
        meta = Path(p).with_name("results.json")
        if not meta.is_file():
            continue
        doc = json.loads(meta.read_text())
        conds = list(dict.fromkeys(q.get("perturbation", "none") for q in doc.get("policies", [])))
        key = ",".join(conds) if len(conds) <= 2 else f"{len(conds)} factors"
        for q in doc.get("policies", []):
            if q.get("wall_s_per_episode") is not None and q.get("perturbation", "none") == conds[0]:
                got.setdefault(key, []).append(float(q["wall_s_per_episode"]))
    return {k: sum(v) / len(v) for k, v in got.items()}

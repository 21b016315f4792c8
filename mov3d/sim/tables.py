"""Every table of the simulator's evaluations, as markdown and CSV text; the numbers come from ``mov3d.sim.stats``.

One evaluation (``mov3d eval --out EVAL``):

- ``write_tables``: ``EVAL/results.csv`` and ``EVAL/results.md``, success per policy, perturbation setting and
  task with 95 % Wilson intervals; with several settings, ``perturbation_summary`` (COLOSSEUM's Fig. 1b:
  policies x settings) below it.

Several evaluations:

- ``write_results`` (``mov3d results EVAL...``): ``results.md``, ``results.csv``, ``paired.csv`` from the
  outputs' results.json (``mov3d.sim.outcomes.read_evals``), grouped by condition (the encoder variant):

  1. per condition and task: successes pooled over training seeds, k / n, with a 95 % Wilson interval (it
     covers episode noise only), and the mean and SD over seeds of the per-seed rates;
  2. per condition and training seed: the success rate averaged over tasks;
  3. for each pair of conditions with >= 2 training seeds in common: the paired difference d_s = A_s - B_s of
     the per-seed averages (points), its mean, SD, 95 % t-interval mean ± t(0.975, n-1) SD / sqrt(n), the
     two-sided paired t-test's p, and the minimal detectable difference at 80 % power given n pairs and the
     observed SD, with the seeds that the observed mean difference would need for 80 % power
     (``mov3d.sim.stats.paired``).

- ``pooled_perturbation_table`` (``mov3d eval-table``): several outputs' per-episode outcomes (results.json),
  training seeds pooled per condition, rows = perturbation settings, columns = conditions; every drop pairs a
  perturbation episode with the clean outcome of the same policy, task and episode
  (``mov3d.sim.outcomes.pair_with_clean``); a setting that changes no outcome is checked against the pixels it
  changes in the policy's views (``--pixels``: ``mov3d.sim.visibility``); then each condition's drop against the
  first condition's (``paired_drop_table``) and the seconds per episode (``episode_seconds``).

A success-rate cell is written by ``rate_cell`` alone: ``56% [53, 59]``.
"""

from __future__ import annotations

import csv
import io
import json
import math
from itertools import combinations
from pathlib import Path

import numpy as np

from mov3d.errors import Mov3dError
from mov3d.sim.outcomes import (BLANK, Condition, EpisodeOutcomes, TaskResult, clean_counterpart, condition_of, grasp_stage,
                                pair_by_episode, pair_with_clean, read_evals, read_outcomes, seed_average, task_set, train_seed_of)
from mov3d.sim.perturb import CLEAN
from mov3d.sim.stats import paired, wilson
from mov3d.sim.visibility import ViewChange, invisible_reason, pct
from mov3d.store.atomic import atomic_write_bytes


def _seeds(n: int) -> str:
    return f"{n} seed" if n == 1 else f"{n} seeds"


def rate_cell(rate: float, lo: float, hi: float) -> str:
    """A success-rate cell, ``"56% [53, 59]"``: a rate and its 95 % interval, all three in points (0-100),
    each rounded to a whole point (Python's round half to even).

    The callers compute the points as they always have, and must keep doing so for the cells to stay as
    published: results.md of one evaluation formats the CSV's rounded rates (``100 * round(k / n, 4)``), the
    ``mov3d results`` table the float rate (``100 * (k / n)``), the perturbation tables the counts
    (``100 * k / n``). The three differ at an exact half point (23 / 40 = 57.5 %: 57, 57, 58)."""
    return f"{rate:.0f}% [{lo:.0f}, {hi:.0f}]"


def _pct(x: float) -> str:
    return f"{100 * x:.0f}%"


def _p(p: float, digits: int) -> str:
    """A p-value, or "n/a" where the paired t-test is undefined (every seed's difference the same, not zero)."""
    return f"{p:.{digits}f}" if math.isfinite(p) else "n/a"


def _csv(rows: list[dict]) -> bytes:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue().encode()


# ------------------------------------------------------------------------------------------ one evaluation


def write_tables(results_by_policy: dict[str, list[TaskResult]], out: Path) -> tuple[Path, Path]:
    """results.csv and results.md: per policy and perturbation setting, success per task and on average with
    95 % Wilson intervals (a factor that does not apply to a task: ``n/a``, left out of the average). With
    more than one setting, results.md also gets the summary of COLOSSEUM's Fig. 1b: rows = policies,
    columns = settings, cells = average success [interval] and its change from the clean setting over the
    same tasks."""
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for pol, results in results_by_policy.items():
        for setting in dict.fromkeys(r.perturbation for r in results):
            rs = [r for r in results if r.perturbation == setting]
            for r in rs:
                if not r.applicable:
                    rows.append({"policy": pol, "perturbation": setting, "task": r.task, "successes": "",
                                 "episodes": 0, "rate": "n/a", "ci95_low": "", "ci95_high": ""})
                    continue
                lo, hi = wilson(r.successes, r.episodes)
                rows.append({"policy": pol, "perturbation": setting, "task": r.task, "successes": r.successes,
                             "episodes": r.episodes, "rate": round(r.rate, 4), "ci95_low": round(lo, 4),
                             "ci95_high": round(hi, 4)})
            k, n = sum(r.successes for r in rs if r.applicable), sum(r.episodes for r in rs if r.applicable)
            lo, hi = wilson(k, n)
            rows.append({"policy": pol, "perturbation": setting, "task": "average", "successes": k, "episodes": n,
                         "rate": round(k / n if n else 0, 4) if n else "n/a", "ci95_low": round(lo, 4) if n else "",
                         "ci95_high": round(hi, 4) if n else ""})
    atomic_write_bytes(out / "results.csv", _csv(rows))

    def cell(row):  # the CSV's rounded values: results.md reads as results.csv does
        if row["rate"] == "n/a":
            return "n/a"
        return rate_cell(100 * row["rate"], 100 * row["ci95_low"], 100 * row["ci95_high"])

    tasks = list(dict.fromkeys(r.task for rs in results_by_policy.values() for r in rs)) + ["average"]
    settings = list(dict.fromkeys(r["perturbation"] for r in rows))
    lines = ["| policy | perturbation | " + " | ".join(tasks) + " |", "|---|---|" + "---|" * len(tasks)]
    for pol in results_by_policy:
        for setting in settings:
            got = {x["task"]: x for x in rows if x["policy"] == pol and x["perturbation"] == setting}
            if got:
                lines.append(f"| {pol} | {setting} | " + " | ".join(cell(got[t]) if t in got else "–" for t in tasks)
                             + " |")
    n_ep = max(r.episodes for rs in results_by_policy.values() for r in rs)
    lines.append("")
    lines.append(f"Success rate per task over {n_ep} seeded episodes, [95% Wilson interval]; n/a: the factor has "
                 f"nothing to change in that task (left out of the average). With {n_ep} episodes an interval spans "
                 f"roughly ±{100 * 1.96 * math.sqrt(0.25 / max(n_ep, 1)):.0f} points.")
    if len(settings) > 1:
        lines += ["", perturbation_summary(results_by_policy, settings)]
    atomic_write_bytes(out / "results.md", ("\n".join(lines) + "\n").encode())
    return out / "results.csv", out / "results.md"


def perturbation_summary(results_by_policy: dict[str, list[TaskResult]], settings: list[str]) -> str:
    """COLOSSEUM's Fig. 1b as a table: per policy and perturbation setting, the success pooled over the tasks
    the setting applies to, [95% Wilson interval], and its change (points) from the clean setting on the
    same tasks."""
    head = "| policy | " + " | ".join(settings) + " |"
    lines = ["Success under each perturbation (pooled over the tasks it applies to; in parentheses: change from "
             "`none` on the same tasks, in points):", "", head, "|---|" + "---|" * len(settings)]
    for pol, results in results_by_policy.items():
        clean = {r.task: r for r in results if r.perturbation == CLEAN}
        cells = []
        for setting in settings:
            rs = [r for r in results if r.perturbation == setting and r.applicable]
            k, n = sum(r.successes for r in rs), sum(r.episodes for r in rs)
            if not n:
                cells.append("n/a" if any(r.perturbation == setting for r in results) else "–")
                continue
            lo, hi = wilson(k, n)
            c = rate_cell(100 * k / n, 100 * lo, 100 * hi)
            base = [clean[r.task] for r in rs if r.task in clean]
            if setting != CLEAN and len(base) == len(rs):
                kb, nb = sum(b.successes for b in base), sum(b.episodes for b in base)
                c += f" ({100 * (k / n - kb / nb):+.0f})"
            cells.append(c)
        lines.append(f"| {pol} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------ mov3d results


def tables(ref: dict, conds: dict[str, Condition]) -> tuple[str, list[dict], list[dict]]:
    """(results.md text, per condition x seed x task rows, paired rows)."""
    tasks = list(ref["tasks"])
    rows, lines = [], []
    lines += [f"Evaluation: {ref['episodes']} seeded episodes per task (--seed {ref['seed']}, episodes "
              f"{ref['first_episode']}..{ref['first_episode'] + ref['episodes'] - 1}), the same for every policy.", "",
              "### Success per task, pooled over training seeds [95 % Wilson interval]; mean ± SD over seeds", "",
              "| condition | seeds | " + " | ".join(tasks) + " | average |", "|---|---|" + "---|" * (len(tasks) + 1)]
    for name, c in conds.items():
        cells, have = [], task_set(c)
        for t in tasks + ["average"]:
            ts = [x for x in tasks if x in have] if t == "average" else [t]
            if not set(ts) <= have or not ts:
                cells.append("n/a")  # a perturbation factor with nothing to change in this task
                continue
            k = sum(c.seeds[s][x][0] for s in c.seeds for x in ts)
            n = sum(c.seeds[s][x][1] for s in c.seeds for x in ts)
            lo, hi = wilson(k, n)
            per_seed = [seed_average(c.seeds[s], ts) for s in c.seeds]
            spread = f" ({_pct(np.mean(per_seed))} ± {100 * np.std(per_seed, ddof=1):.0f})" if len(per_seed) > 1 else ""
            cells.append(rate_cell(100 * (k / n), 100 * lo, 100 * hi) + spread)  # 100 * (k / n): see rate_cell
        seeds = ", ".join("–" if s is None else str(s) for s in c.seeds)
        lines.append(f"| {name} | {seeds} | " + " | ".join(cells) + " |")
        for s in c.seeds:
            for t in sorted(have, key=tasks.index):
                k, n = c.seeds[s][t]
                lo, hi = wilson(k, n)
                rows.append({"condition": name, "train_seed": "" if s is None else s, "task": t, "successes": k,
                             "episodes": n, "rate": round(k / n, 4), "ci95_low": round(lo, 4), "ci95_high": round(hi, 4)})
    learned = {n: c for n, c in conds.items() if None not in c.seeds}
    if learned:
        all_seeds = sorted({s for c in learned.values() for s in c.seeds})
        lines += ["", "### Per training seed: success averaged over tasks", "",
                  "| condition | " + " | ".join(f"seed {s}" for s in all_seeds) + " | mean | SD |",
                  "|---|" + "---|" * (len(all_seeds) + 2)]
        for name, c in learned.items():
            avg = {s: seed_average(c.seeds[s], tasks) for s in c.seeds}
            sd = f"{100 * np.std(list(avg.values()), ddof=1):.1f}" if len(avg) > 1 else "–"
            lines.append(f"| {name} | " + " | ".join(_pct(avg[s]) if s in avg else "–" for s in all_seeds)
                         + f" | {100 * np.mean(list(avg.values())):.1f}% | {sd} |")
    costs = [(n, c) for n, c in conds.items() if c.finetune_cpu_s or c.eval_s]
    if costs:
        lines += ["", "### Cost", "", "| condition | CPU-s per finetune, mean (min–max) | wall s per evaluated episode |",
                  "|---|---|---|"]
        for name, c in costs:
            ft = list(c.finetune_cpu_s.values())
            ft_text = f"{np.mean(ft):.0f} ({min(ft):.0f}–{max(ft):.0f})" if ft else "–"
            ev = f"{np.mean(c.eval_s):.2f}" if c.eval_s else "–"
            lines.append(f"| {name} | {ft_text} | {ev} |")
    prs = []
    for (na, a), (nb, b) in combinations(learned.items(), 2):
        if (na.endswith(BLANK) or nb.endswith(BLANK)) and na.removesuffix(BLANK) != nb.removesuffix(BLANK):
            continue  # a blank-image control is compared with its own condition only
        if a.setting != b.setting:
            continue  # conditions are compared under one setting; a drop from clean is eval-table's, by episode
        common = sorted(set(a.seeds) & set(b.seeds))
        if len(common) < 2 or task_set(a) != task_set(b):
            continue
        shared = [x for x in tasks if x in task_set(a)]
        for t in shared + ["average"]:
            ts = shared if t == "average" else [t]
            r = paired(np.array([seed_average(a.seeds[s], ts) for s in common]),
                       np.array([seed_average(b.seeds[s], ts) for s in common]))
            prs.append({"a": na, "b": nb, "task": t, **{k: (round(v, 6) if isinstance(v, float) else v)
                                                        for k, v in r.items()}})
    if prs:
        lines += ["", "### Paired differences over training seeds (A − B, success averaged over tasks, points)", "",
                  "| A | B | seeds | mean difference [95 % t-interval] | SD | p (paired t) | "
                  "detectable at 80 % power | seeds for the observed difference |", "|---|---|---|---|---|---|---|---|"]
        for r in (x for x in prs if x["task"] == "average"):
            need = "–" if r["seeds_needed"] is None else str(r["seeds_needed"])
            lines.append(f"| {r['a']} | {r['b']} | {r['n']} | {100 * r['mean']:+.1f} [{100 * r['ci_low']:+.1f}, "
                         f"{100 * r['ci_high']:+.1f}] | {100 * r['sd']:.1f} | {_p(r['p'], 3)} | ±{100 * r['mdd']:.1f} | {need} |")
        lines += ["", "Per task (mean difference, p):", "", "| A | B | " + " | ".join(tasks) + " |",
                  "|---|---|" + "---|" * len(tasks)]
        for (na, nb) in dict.fromkeys((x["a"], x["b"]) for x in prs):
            cells = [next((f"{round(100 * x['mean'], 1) + 0.0:+.1f} (p {_p(x['p'], 2)})" for x in prs
                           if x["a"] == na and x["b"] == nb and x["task"] == t), "n/a") for t in tasks]
            lines.append(f"| {na} | {nb} | " + " | ".join(cells) + " |")
    lines += ["", f"With {ref['episodes']} episodes a single task's interval spans roughly "
              f"±{100 * 1.96 * math.sqrt(0.25 / max(ref['episodes'], 1)):.0f} points; the pooled interval covers "
              "episode noise only — the spread between training seeds is in the per-seed table and the paired test."]
    return "\n".join(lines) + "\n", rows, prs


def write_results(folders: list[Path], out: Path, reproduces: Path | None = None) -> tuple[Path, dict[str, Condition]]:
    """Read the eval outputs, write ``out/results.md``, ``results.csv`` and ``paired.csv`` (and, with
    ``reproduces``, ``reproduce.md``: ``reproduction_table`` against that folder); returns the md path and the
    conditions."""
    ref, conds = read_evals(folders)
    md, rows, prs = tables(ref, conds)
    out = Path(out)
    atomic_write_bytes(out / "results.csv", _csv(rows))
    atomic_write_bytes(out / "paired.csv", _csv(prs))
    atomic_write_bytes(out / "results.md", md.encode())
    if reproduces is not None:
        atomic_write_bytes(out / "reproduce.md", reproduction_table(folders, reproduces).encode())
    return out / "results.md", conds


def reproduction_table(folders: list[Path], reference: Path) -> str:
    """Does each evaluation of ``folders`` reproduce the one of the same folder name under ``reference``?
    Per policy: the episodes both ran (same sim seed and episode index, ``outcomes.pair_by_episode``) and whether
    every outcome is identical, else how many differ and the first (task, episode). A policy counts as the same
    policy only if all are identical."""
    rows = ["| policy | weights sha256 | episodes compared | outcomes | successes (this, reference) |",
            "|---|---|---|---|---|"]
    same = 0
    for f in folders:
        f = Path(f)
        mine = read_outcomes([f / "results.json" if f.is_dir() else f])
        ref = {(r.policy, r.perturbation, r.task): r for r in read_outcomes([Path(reference) / f.name / "results.json"])}
        n = differ = k_a = k_b = 0
        first = None
        for r in mine:
            o = ref.get((r.policy, r.perturbation, r.task))
            if o is None or o.seed != r.seed:
                raise Mov3dError(f"{f}: {r.policy} {r.task} has no evaluation of the same episodes under {reference}")
            ep, a, b = pair_by_episode(r.outcomes, o.outcomes, r.first_episode, o.first_episode)
            n, k_a, k_b = n + len(ep), k_a + int(a.sum()), k_b + int(b.sum())
            bad = ep[a != b]
            differ += len(bad)
            if len(bad) and first is None:
                first = f"{r.task} episode {int(bad[0])}"
        sha = (mine[0].weights_sha256 or "–")[:12] if mine else "–"
        verdict = "identical" if not differ else f"{differ} differ (first: {first})"
        same += not differ
        rows.append(f"| {mine[0].policy if mine else f.name} | {sha} | {n} | {verdict} | {k_a}, {k_b} |")
    return "\n".join([f"{same} of {len(folders)} evaluations reproduce the reference outcomes under {reference} "
                      "episode by episode.", ""] + rows) + "\n"


# ------------------------------------------------------------------------------------------ mov3d eval-table

PIXEL_EPISODES = 3  # episodes per task (the factor evaluations' first ones) whose renders `--pixels` compares


def results_json_paths(results: list[Path]) -> list[Path]:
    """The results.json of each input: a folder's, the one beside a results.csv, or the path itself; a missing
    one is an error naming it (eval-table pairs episodes, which only results.json records)."""
    paths = []
    for p in map(Path, results):
        paths.append(p / "results.json" if p.is_dir() else p if p.name.endswith(".json") else p.with_name("results.json"))
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise Mov3dError(f"no results.json at {', '.join(missing)}: eval-table pairs each perturbation episode with "
                         "the same clean episode, which only the per-episode outcomes of `mov3d eval` (its "
                         "results.json) record; run `mov3d eval --perturb ...` with this version of mov3d")
    return paths


def eval_table(results: list[Path], out: Path | None = None, pixels: bool = False, relative: bool = False,
               grasp_tasks=()) -> str:
    """``mov3d eval-table``: the perturbation table of ``results`` (eval output folders, or their results.csv /
    results.json), also written to ``out`` when given. ``pixels``: also render, for the first ``PIXEL_EPISODES``
    episodes per task of the factor evaluations, the clean and the perturbed scene as the policies see them
    (``mov3d.sim.visibility``) and report the share of the policy's pixels each setting changes. ``relative``:
    first the table in the paper's form (``relative_drop_table``); ``grasp_tasks``: then the same for those tasks'
    grasp stage (the object held and lifted: ``outcomes.grasp_stage``), the paper's stages of its insertion task."""
    paths = results_json_paths(results)
    records = read_outcomes(paths)
    changes = view_changes_of(records) if pixels else None
    stages = ""
    if grasp_tasks:
        stages = ("Grasp stage (the object held and lifted at some step), " + ", ".join(grasp_tasks) + ":\n\n"
                  + relative_drop_table(grasp_stage(records, grasp_tasks)) + "\n")
    table = ((relative_drop_table(records) + "\n" if relative else "") + stages
             + pooled_perturbation_table(records, changes) + _timing_line(episode_seconds(paths)))
    if out is not None:
        atomic_write_bytes(out, table.encode())
    return table


def view_changes_of(records: list[EpisodeOutcomes]) -> dict:
    """``mov3d.sim.visibility.settings_view_changes`` for the tasks, settings and sim seed of ``records``, on the
    first ``PIXEL_EPISODES`` episodes of the perturbation evaluations, in the views of the policies evaluated
    (their policy.json; they must share one view configuration)."""
    from mov3d.sim.visibility import settings_view_changes

    pert = [r for r in records if r.perturbation != CLEAN]
    if not pert:
        raise Mov3dError("--pixels: no perturbation setting among the inputs")
    seeds = {r.seed for r in records}
    if len(seeds) > 1:
        raise Mov3dError(f"--pixels: the inputs ran different sim seeds ({sorted(seeds)})")
    bounds, views, img_size = policy_view_config(records)
    first = min(r.first_episode for r in pert)
    tasks = list(dict.fromkeys(r.task for r in records))
    settings = list(dict.fromkeys(r.perturbation for r in pert))
    return settings_view_changes(tasks, settings, list(range(first, first + PIXEL_EPISODES)), seeds.pop(), bounds,
                                 views, img_size)


def policy_view_config(records: list[EpisodeOutcomes]) -> tuple[tuple, tuple, int]:
    """(bounds, views, img_size) of the learned policies evaluated (``RUN/policy.json``'s ``config``); an error
    where one is missing or they differ."""
    from mov3d.sim.outcomes import is_control

    got = {}
    for spec in dict.fromkeys(r.spec for r in records if r.spec and not is_control(r.spec)):
        meta = Path(spec) / "policy.json"
        if not meta.is_file():
            raise Mov3dError(f"--pixels: no {meta} (the evaluated policy's config, for its views); run eval-table "
                             "from the folder the evaluation ran in")
        c = json.loads(meta.read_text())["config"]
        got[(tuple(c["bounds"]), tuple(c["views"]), int(c["img_size"]))] = spec
    if len(got) != 1:
        raise Mov3dError(f"--pixels needs the learned policies' single view configuration; found {len(got)}: "
                         + "; ".join(f"{spec}: {cfg}" for cfg, spec in got.items()))
    return next(iter(got))


def same_episode_pairs(records: list[EpisodeOutcomes]) -> dict[tuple[str, str], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """(condition, setting) -> {training seed: (perturbed [m], clean [m])}: every perturbation episode of the
    seed's policy, over the tasks the setting applies to, with the clean outcome of the same policy, task and
    episode (``mov3d.sim.outcomes.pair_with_clean``, which refuses an episode without one)."""
    out: dict = {}
    for r in records:
        if r.perturbation == CLEAN:
            continue
        _, y, x = pair_with_clean(r, clean_counterpart(r, records))
        cell = out.setdefault((condition_of(r.policy), r.perturbation), {})
        a, b = cell.get(train_seed_of(r.policy), (np.zeros(0, np.int64), np.zeros(0, np.int64)))
        cell[train_seed_of(r.policy)] = (np.r_[a, y], np.r_[b, x])
    return out


def seed_drops(pairs: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, float]:
    """Per training seed s, the drop from clean in points: d_s = 100 mean_e (y_se - x_se) over its paired
    episodes e (perturbed y, clean x of the same episode)."""
    return {s: 100 * float(np.mean(y - x)) for s, (y, x) in pairs.items()}


def drop_cell(pairs: dict[str, tuple[np.ndarray, np.ndarray]]) -> str:
    """``37% [27, 47] vs 49%: -12 [-19, -5] p 0.01``: the perturbed success pooled over seeds and paired episodes
    [95 % Wilson], the clean success of exactly those episodes, the drop mean_s d_s [95 % t-interval over the
    training seeds] and the paired t-test's p (``mov3d.sim.stats.paired``: the per-seed rates a_s vs b_s, as the
    t-test of d_s = a_s - b_s against 0, d_s computed exactly as the mean of y - x)."""
    k = sum(int(y.sum()) for y, _ in pairs.values())
    kb = sum(int(x.sum()) for _, x in pairs.values())
    n = sum(len(y) for y, _ in pairs.values())
    lo, hi = wilson(k, n)
    text = rate_cell(100 * k / n, 100 * lo, 100 * hi) + f" vs {100 * kb / n:.0f}%: "
    d = np.array(list(seed_drops(pairs).values()))  # [S] d_s = a_s - b_s, points, exact: mean of (y - x)
    if len(d) < 2:
        return text + _pts(float(d[0]))
    r = paired(d, np.zeros_like(d))  # the paired t-test of a_s vs b_s is the t-test of d_s against 0
    return text + f"{_pts(r['mean'])} [{_pts(r['ci_low'])}, {_pts(r['ci_high'])}] p {_p(r['p'], 3)}"


def _pts(x: float) -> str:
    """Whole points, signed, a half rounded away from 0 (-2.5 -> "-3"); never "-0"."""
    return f"{int(math.copysign(math.floor(abs(x) + 0.5 + 1e-9), x)):+d}"


def _shape(records: list[EpisodeOutcomes]) -> str:
    """``4 × 10``: the tasks and the episodes per task of one policy's records (``4 × 25, 10`` if uneven)."""
    n = list(dict.fromkeys(len(r.outcomes) for r in records))
    return f"{len(records)} × {', '.join(map(str, n))}"


def pooled_perturbation_table(records: list[EpisodeOutcomes], changes: dict | None = None) -> str:
    """COLOSSEUM's Fig. 1b with same-episode drops, from the per-episode outcomes of several ``mov3d eval``
    outputs (``mov3d.sim.outcomes.read_outcomes``): policies named ``<condition>-s<seed>`` (one per training
    seed) pooled into their condition. Rows = settings (``none`` first), columns = conditions.

    ``none``: each condition's clean success over all its clean episodes [95 % Wilson]. A perturbation setting f
    (``drop_cell``): for training seed s, its episodes E_s (the factor's episodes of every task f applies to),
    y_se the perturbed and x_se the clean outcome of the same policy, task and episode index; the perturbed rate
    pooled over seeds, sum y / |E| [95 % Wilson interval: episode noise], the clean rate of the same episodes,
    sum x / |E|, and the drop

        d_s = mean_{e in E_s} (y_se - x_se) = a_s - b_s   (points; a_s, b_s the seed's perturbed / clean rates),
        drop = mean_s d_s,  95 % interval  drop ± t(0.975, S - 1) SD_s(d_s) / sqrt(S),

    with p of the two-sided paired t-test of a_s against b_s over the S seeds (``mov3d.sim.stats.paired``): the
    interval carries the spread between training seeds, and the episode noise within each d_s through it.

    A setting whose outcomes equal clean on every paired episode of every policy is marked "no visible effect";
    with ``changes`` (``mov3d.sim.visibility.settings_view_changes``) the table also gives, per setting, the
    share of the policy's pixels and of the cameras' pixels it changes, and the reason the policy sees nothing
    (``visibility.invisible_reason``). Below: each condition's drop against the first condition's
    (``paired_drop_table``)."""
    if not records:
        raise Mov3dError("no evaluated episodes in the inputs")
    pairs = same_episode_pairs(records)
    settings = list(dict.fromkeys(r.perturbation for r in records))
    settings = ([CLEAN] if CLEAN in settings else []) + [c for c in settings if c != CLEAN]
    factors = [c for c in settings if c != CLEAN]
    groups = list(dict.fromkeys(condition_of(r.policy) for r in records))
    n_seeds = {g: len({r.policy for r in records if condition_of(r.policy) == g}) for g in groups}
    unchanged = [c for c in factors if all(np.array_equal(y, x) for (g, f), cell in pairs.items() if f == c
                                           for y, x in cell.values())]  # outcomes as clean, episode by episode
    seen = [c for c in unchanged if changes is not None and c in changes and invisible_reason(changes[c]) is None]
    invisible = [c for c in unchanged if c not in seen]
    head = ["setting", "tasks × episodes"] + (["policy's pixels changed", "cameras' pixels changed"] if changes else [])
    lines = ["| " + " | ".join(head + [f"{g} ({_seeds(n_seeds[g])})" for g in groups]) + " |",
             "|" + "---|" * (len(head) + len(groups))]
    for c in settings:
        mine = [r for r in records if r.perturbation == c]
        first = [r for r in mine if r.policy == mine[0].policy]
        row = [c + (" (no visible effect)" if c in invisible else " (outcomes as clean)" if c in seen else ""),
               _shape(first)]
        if changes:
            vc = changes.get(c)
            row += ["–", "–"] if vc is None else [_vpct(vc, "policy"), _vpct(vc, "camera")]
        for g in groups:
            if c == CLEAN:
                rs = [r for r in mine if condition_of(r.policy) == g]
                k, n = sum(sum(r.outcomes) for r in rs), sum(len(r.outcomes) for r in rs)
                row.append(rate_cell(100 * k / n, *(100 * v for v in wilson(k, n))) if n else "–")
            else:
                row.append(drop_cell(pairs[(g, c)]) if (g, c) in pairs else "–")
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", "`none`: clean success over all of each policy's clean episodes, training seeds and tasks pooled "
              "[95% Wilson interval]. Every other cell: success under the setting, pooled over the training seeds and "
              "the tasks it applies to [95% Wilson interval], vs the clean success of exactly the same episodes "
              "(same policy, task and episode index); then the drop in points, mean over training seeds of d_s = "
              "(perturbed − clean) averaged over seed s's paired episodes [95% t-interval over the seeds], and p of "
              "the paired t-test of the seeds' perturbed vs clean rates. An interval of zero width with p n/a: "
              "every seed's drop the same (per-seed rates are coarse), the t-test undefined."]
    if changes:
        vc = next(iter(changes.values()))
        lines += ["", f"Pixels changed: the clean and the perturbed scene of the same episode (episodes "
                  f"{vc.episodes[0]}..{vc.episodes[-1]} of each task the setting applies to), observed as the policy "
                  "observes them (cameras → cloud cropped to its workspace → its views); a pixel differs if any RGB "
                  "channel or its depth differs. Cameras: the same over the cameras' own RGB-D frames."]
    for c in unchanged:
        m = sum(len(y) for (g, f), cell in pairs.items() if f == c for y, _ in cell.values())
        same = f"its outcomes equal clean on every paired episode of every policy ({m} pairs)"
        if c in seen:
            text = (f"**{c}: outcomes as clean.** {same.capitalize()}, yet {_vpct(changes[c], 'policy')} of the "
                    "policy's pixels change: a change it sees that altered no outcome.")
        elif changes is None or c not in changes:
            text = f"**{c}: no visible effect.** {same.capitalize()} (why: `mov3d eval-table ... --pixels`)."
        else:
            text = f"**{c}: no visible effect.** {same.capitalize()}; {invisible_reason(changes[c])}."
        lines += ["", text]
    lines += paired_drop_table(groups, factors, {k: seed_drops(v) for k, v in pairs.items()}, invisible)
    return "\n".join(lines) + "\n"


def relative_drop_table(records: list[EpisodeOutcomes]) -> str:
    """The paper's real-robot table: per condition (training seeds pooled) and task, successes k / n clean and
    under each setting, with the relative drop from clean of the same episodes, 100 (k_clean - k) / k_clean %
    (HyperMVP: RVT 9 -> 3 of 10 is a 66.7 % drop). Rows: condition × task, then the condition over all tasks."""
    pairs_by: dict = {}  # (condition, task, setting) -> [perturbed successes, clean successes, episodes]
    for r in records:
        if r.perturbation == CLEAN:
            continue
        _, y, x = pair_with_clean(r, clean_counterpart(r, records))
        acc = pairs_by.setdefault((condition_of(r.policy), r.task, r.perturbation), [0, 0, 0])
        acc[0], acc[1], acc[2] = acc[0] + int(y.sum()), acc[1] + int(x.sum()), acc[2] + len(y)
    settings = [c for c in dict.fromkeys(r.perturbation for r in records) if c != CLEAN]
    groups = list(dict.fromkeys(condition_of(r.policy) for r in records))
    tasks = list(dict.fromkeys(r.task for r in records))
    n_seeds = {g: len({r.policy for r in records if condition_of(r.policy) == g}) for g in groups}

    def cell(k, kc, n):
        rel = "n/a" if kc == 0 else f"{100 * (kc - k) / kc:.1f} %"
        return f"{k}/{n} ({rel})"

    lines = ["| policy | task | clean | " + " | ".join(settings) + " |", "|---|---|---|" + "---|" * len(settings)]
    for g in groups:
        for t in tasks + ["all"]:
            rs = [r for r in records if condition_of(r.policy) == g and r.perturbation == CLEAN and (t == "all" or r.task == t)]
            k, n = sum(sum(r.outcomes) for r in rs), sum(len(r.outcomes) for r in rs)
            row = [f"{g} ({_seeds(n_seeds[g])})", t, f"{k}/{n}"]
            for c in settings:
                got = [v for (gg, tt, cc), v in pairs_by.items() if gg == g and cc == c and (t == "all" or tt == t)]
                row.append(cell(*map(sum, zip(*got))) if got else "n/a")
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines + ["", "Successes k/n over the training seeds' episodes; in brackets the relative drop from "
                              "clean on the same episodes, 100 (k_clean − k) / k_clean (the paper's form). The "
                              "tables below pair each drop by episode and test it over training seeds."]) + "\n"


def _vpct(vc: ViewChange, which: str) -> str:
    return pct(getattr(vc, f"{which}_changed"), getattr(vc, f"{which}_pixels"))


def paired_drop_table(groups: list[str], factors: list[str], drops: dict[tuple[str, str], dict[str, float]],
                      invisible: list[str] = ()) -> list[str]:
    """Does a condition lose less under a factor than the reference (the first condition)? Per factor, the
    paired difference over the shared training seeds s of the same-episode drops from clean (``seed_drops``),
    D_s = d_s(A) - d_s(ref) (points; > 0: A loses less), its mean [95 % t-interval mean ± t(0.975, n - 1)
    SD(D_s) / sqrt(n)], the paired t-test's p and the minimal detectable difference at 80 % power from the
    observed SD of D_s (``mov3d.sim.stats.paired``); a factor in ``invisible`` (no visible effect: every d_s is 0
    by construction) is not tested. Empty with one condition or < 2 seeds."""
    if len(groups) < 2:
        return []
    ref = groups[0]
    out = []
    for g in groups[1:]:
        cells = []
        for c in factors:
            a, b = drops.get((g, c), {}), drops.get((ref, c), {})
            shared = sorted(set(a) & set(b))
            if len(shared) < 2 or c in invisible:
                cells.append("no visible effect" if c in invisible else "–")
                continue
            r = paired(np.array([a[s] for s in shared]), np.array([b[s] for s in shared]))
            cells.append(f"{_pts(r['mean'])} [{_pts(r['ci_low'])}, {_pts(r['ci_high'])}] p {_p(r['p'], 3)} "
                         f"(MDD {r['mdd']:.0f})")
        out.append(f"| {g} − {ref} | " + " | ".join(cells) + " |")
    return ["", f"Drop from clean, each condition against {ref}, paired over the shared training seeds (points; > 0: "
            "it loses less): per seed the difference of the two same-episode drops d_s; mean [95% t-interval], p of "
            "the paired t-test, and the MDD: the smallest true difference that test detects with 80% power at the "
            "observed seed-to-seed SD (0 where the seeds' differences happen to agree: no precision, an SD "
            "estimated as 0).", "",
            "| conditions | " + " | ".join(factors) + " |", "|---|" + "---|" * len(factors)] + out


def _timing_line(timing: dict[str, float]) -> str:
    if not timing:
        return ""
    return ("\nWall seconds per evaluated episode (task setup included), mean over the evaluations of each "
            "perturbation set: " + "; ".join(f"{k} {v:.2f} s" for k, v in timing.items()) + ".\n")


def episode_seconds(json_paths: list[Path]) -> dict[str, float]:
    """Mean wall seconds per evaluated episode per perturbation set (``none``, ``all``, ``none,all``, or "N
    factors" for the factors an evaluation ran together; eval records one time per policy over its whole set),
    from each results.json (where it records them)."""
    got: dict[str, list[float]] = {}
    for p in json_paths:
        doc = json.loads(Path(p).read_text())
        settings = list(dict.fromkeys(q.get("perturbation", CLEAN) for q in doc.get("policies", [])))
        key = ",".join(settings) if len(settings) <= 2 else f"{len(settings)} factors"
        for q in doc.get("policies", []):
            if q.get("wall_s_per_episode") is not None and q.get("perturbation", CLEAN) == settings[0]:
                got.setdefault(key, []).append(float(q["wall_s_per_episode"]))
    return {k: sum(v) / len(v) for k, v in got.items()}

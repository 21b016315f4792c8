"""The tables of evaluations' success rates, as markdown and CSV text; the numbers come from
``mov3d.analysis.significance``.

One evaluation (``mov3d eval --out EVAL``):

- ``write_tables``: ``EVAL/results.csv`` and ``EVAL/results.md``, success per policy, perturbation setting and
  task with 95 % Wilson intervals; with several settings, ``perturbation_summary`` (COLOSSEUM's Fig. 1b:
  policies x settings) below it.

Several evaluations (``write_results``, ``mov3d results EVAL...``): ``results.md``, ``results.csv``, ``paired.csv``
from the outputs' results.json (``mov3d.analysis.outcomes.read_evals``), grouped by condition (the encoder variant):

1. per condition and task: successes pooled over training seeds, k / n, with a 95 % Wilson interval (it covers
   episode noise only), and the mean and SD over seeds of the per-seed rates;
2. per condition and training seed: the success rate averaged over tasks;
3. for each pair of conditions with >= 2 training seeds in common: the paired difference d_s = A_s - B_s of the
   per-seed averages (points), its mean, SD, 95 % t-interval mean ± t(0.975, n-1) SD / sqrt(n), the two-sided
   paired t-test's p, and the minimal detectable difference at 80 % power given n pairs and the observed SD,
   with the seeds that the observed mean difference would need for 80 % power (``significance.paired``);
4. each policy against its own control twin (its label tagged ``[fixed rotation]`` or ``[blank]``: the same
   weights on the same episodes), episode by episode (``control_twins``): the successes of both, the episodes
   only one of them succeeds in, the difference (points) and the exact McNemar test's p, pooled over training
   seeds and tasks (episode noise only: the spread over seeds is the paired t-test's); per seed and task in
   ``twins.csv``.

``reproduction_table`` (``mov3d results --reproduces``): does each evaluation give the reference's outcomes
episode by episode. The perturbation tables of ``mov3d eval-table`` are ``mov3d.analysis.perturbation_tables``'.

A success-rate cell is written by ``rate_cell`` alone: ``56% [53, 59]``.
"""

from __future__ import annotations

import csv
import io
import math
from itertools import combinations
from pathlib import Path

import numpy as np

from mov3d.errors import Mov3dError
from mov3d.analysis.outcomes import (CONTROL_TAGS, Condition, EpisodeOutcomes, condition_of, note_unknown_weights,
                                     pair_by_episode, read_evals, read_outcomes, results_json, seed_average, task_set,
                                     train_seed_of, untagged)
from mov3d.analysis.significance import bootstrap_episodes_seeds, mcnemar, paired, sign_flip, wilson
from mov3d.sim.evaluate import TaskResult
from mov3d.sim.policies import is_control
from mov3d.sim.perturb import CLEAN
from mov3d.store.atomic import atomic_write_bytes


def seed_count(n: int) -> str:
    """``1 seed``, ``3 seeds``."""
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


def p_text(p: float, digits: int) -> str:
    """A p-value to ``digits`` decimals, ``< 0.001`` where it would round to zero, or "n/a" where the paired
    t-test is undefined (every seed's difference the same, not zero)."""
    if not math.isfinite(p):
        return "n/a"
    return f"< {10.0 ** -digits:.{digits}f}" if p < 0.5 * 10.0 ** -digits else f"{p:.{digits}f}"


def _csv(rows: list[dict]) -> bytes:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(dict.fromkeys(k for r in rows for k in r)), restval="")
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


def tables(ref: dict, conds: dict[str, Condition],
           records: list[EpisodeOutcomes] = ()) -> tuple[str, list[dict], list[dict], list[dict]]:
    """(results.md text, per condition x seed x task rows, paired rows, control-twin rows); ``records``: the
    outputs' per-episode outcomes (``read_outcomes``), for the control twins' table."""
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
        acting = any(c.act_ms for _, c in costs)  # evaluations that timed the decisions (older ones did not)
        lines += ["", "### Cost", "", "| condition | CPU-s per finetune, mean (min–max) | wall s per evaluated episode |"
                  + (" ms per decision (decisions per episode) |" if acting else ""),
                  "|---|---|---|" + ("---|" if acting else "")]
        for name, c in costs:
            ft = list(c.finetune_cpu_s.values())
            ft_text = f"{np.mean(ft):.0f} ({min(ft):.0f}–{max(ft):.0f})" if ft else "–"
            ev = f"{np.mean(c.eval_s):.2f}" if c.eval_s else "–"
            act = (f" {np.mean(c.act_ms):.1f} ({np.mean(c.act_calls):.1f}) |" if c.act_ms else " – |") if acting else ""
            lines.append(f"| {name} | {ft_text} | {ev} |{act}")
    lines += offline_table(conds)
    lines += curve_table(conds)
    lines += keyframe_table(conds)
    prs = []
    for (na, a), (nb, b) in combinations(learned.items(), 2):
        if (untagged(na) != na or untagged(nb) != nb) and untagged(na) != untagged(nb):
            continue  # a control (blank images, fixed rotation) is compared with its own condition only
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
        for r in (x for x in prs if x["task"] == "average"):
            a_m, b_m = outcome_matrices(records, r["a"], r["b"], tasks)
            r.update(sign_flip_p=sign_flip(np.array([seed_average(conds[r["a"]].seeds[s], tasks) -
                                                     seed_average(conds[r["b"]].seeds[s], tasks)
                                                     for s in sorted(set(conds[r["a"]].seeds) & set(conds[r["b"]].seeds))]))["p"],
                     sign_flip_floor=2.0 / 2 ** r["n"])
            if a_m is not None:
                bs = bootstrap_episodes_seeds(a_m, b_m)
                r.update(boot_low=round(bs["ci_low"], 6), boot_high=round(bs["ci_high"], 6))
        lines += ["", "### Paired differences over training seeds (A − B, success averaged over tasks, points)", "",
                  "The t-interval and p treat the seeds' averages as independent; the exact sign-flip test makes no "
                  "distribution assumption but cannot go below its floor (2 / 2^seeds: 0.25 at 3 seeds); the bootstrap "
                  "resamples the evaluation episodes (the scenes every seed shares) together with the seeds.", "",
                  "| A | B | seeds | mean difference [95 % t-interval] | SD | p (paired t) | p (sign-flip; floor) | "
                  "95 % bootstrap (episodes × seeds) | detectable at 80 % power | seeds for the observed difference |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in (x for x in prs if x["task"] == "average"):
            need = "–" if r["seeds_needed"] is None else str(r["seeds_needed"])
            boot = f"[{100 * r['boot_low']:+.1f}, {100 * r['boot_high']:+.1f}]" if "boot_low" in r else "–"
            lines.append(f"| {r['a']} | {r['b']} | {r['n']} | {100 * r['mean']:+.1f} [{100 * r['ci_low']:+.1f}, "
                         f"{100 * r['ci_high']:+.1f}] | {100 * r['sd']:.1f} | {p_text(r['p'], 3)} | "
                         f"{p_text(r['sign_flip_p'], 3)}; {r['sign_flip_floor']:.3g} | {boot} | ±{100 * r['mdd']:.1f} | {need} |")
        pairs = list(dict.fromkeys((x["a"], x["b"]) for x in prs))
        n_tests = sum(1 for x in prs if x["task"] != "average")
        lines += ["", f"Per task (mean difference, p of the paired t): {n_tests} tests in this table, so a single "
                  f"p below 0.05 is expected about {0.05 * n_tests:.1f} times by chance alone (Bonferroni: "
                  f"p < {0.05 / max(n_tests, 1):.3g}).", "", "| A | B | " + " | ".join(tasks) + " |",
                  "|---|---|" + "---|" * len(tasks)]
        for (na, nb) in pairs:
            cells = [next((f"{round(100 * x['mean'], 1) + 0.0:+.1f} (p {p_text(x['p'], 2)})" for x in prs
                           if x["a"] == na and x["b"] == nb and x["task"] == t), "n/a") for t in tasks]
            lines.append(f"| {na} | {nb} | " + " | ".join(cells) + " |")
    twin_lines, twins = control_twins(list(records))
    lines += twin_lines
    lines += ending_table(list(records))
    lines += note_unknown_weights(sorted({u for c in conds.values() for u in c.unknown_weights}))
    lines += ["", f"With {ref['episodes']} episodes a single task's interval spans roughly "
              f"±{100 * 1.96 * math.sqrt(0.25 / max(ref['episodes'], 1)):.0f} points; the pooled interval covers "
              "episode noise only — the spread between training seeds is in the per-seed table and the paired test."]
    return "\n".join(lines) + "\n", rows, prs, twins


def outcome_matrices(records, na: str, nb: str, tasks: list[str]):
    """The per-episode outcomes of conditions ``na`` and ``nb`` (condition names as the tables give them, a
    setting's tag included) as [seeds, episodes] arrays on the seeds both have and the (task, episode) pairs every
    one of their evaluations ran, tasks side by side; (None, None) where the outputs carry no outcomes."""
    def cells(name):
        out: dict = {}
        for r in records:
            setting = "" if r.perturbation == CLEAN else f" [{r.perturbation}]"
            tag = next((t for t in CONTROL_TAGS if r.policy.endswith(t)), "")
            if condition_of(r.policy) + setting == name and condition_of(r.policy) != r.policy:
                seed = train_seed_of(r.policy.removesuffix(tag))  # a control twin's seed: its policy's
                out.setdefault(seed, {})[r.task] = dict(zip(r.episodes.tolist(), r.outcomes))
        return out
    a, b = cells(na), cells(nb)
    seeds = sorted(set(a) & set(b), key=str)
    if len(seeds) < 2:
        return None, None
    cols = [(t, e) for t in tasks for e in sorted(set.intersection(*[set(x[s].get(t, {})) for x in (a, b)
                                                                       for s in seeds]))]
    if not cols:
        return None, None
    return (np.array([[a[s][t][e] for t, e in cols] for s in seeds], np.float64),
            np.array([[b[s][t][e] for t, e in cols] for s in seeds], np.float64))


def control_twins(records: list[EpisodeOutcomes]) -> tuple[list[str], list[dict]]:
    """Each policy against its control twin, episode by episode: (results.md lines, one row per condition, twin,
    training seed and task).

    A twin is the policy's label with a control tag (``rvt-s0 [fixed rotation]`` of ``rvt-s0``) under the same
    perturbation setting, on the same task: the same weights (an error where both record other sha256s) on the
    same seeded episodes (``pair_by_episode``). Per condition and twin, pooled over seeds and tasks: the paired
    episodes n, successes of each, the episodes only the policy succeeds in (b) and only its twin (c), the
    difference (b - c) / n and the exact McNemar p (``significance.mcnemar``)."""
    by_key = {(r.policy, r.perturbation, r.task): r for r in records}  # read_outcomes refuses duplicates
    rows = []
    for r in records:
        tag = next((t for t in CONTROL_TAGS if r.policy.endswith(t)), None)
        base = by_key.get((r.policy.removesuffix(tag), r.perturbation, r.task)) if tag else None
        if base is None:
            continue  # a control without its policy among the inputs: nothing to pair
        if base.weights_sha256 and r.weights_sha256 and base.weights_sha256 != r.weights_sha256:
            raise Mov3dError(f"{r.policy} {r.task} ({r.source}) and {base.policy} ({base.source}) evaluated other "
                             f"weights (sha256 {r.weights_sha256[:12]}… vs {base.weights_sha256[:12]}…)")
        if base.seed != r.seed:
            raise Mov3dError(f"{r.policy} {r.task} ({r.source}) ran sim seed {r.seed}, {base.policy} ({base.source}) "
                             f"{base.seed}: a policy is compared with its control on the same episodes")
        _, a, b = pair_by_episode(base.outcomes, r.outcomes, base.first_episode, r.first_episode)
        setting = "" if r.perturbation == CLEAN else f" [{r.perturbation}]"
        rows.append({"condition": condition_of(base.policy) + setting, "twin": condition_of(base.policy) + tag + setting,
                     "train_seed": train_seed_of(base.policy) if condition_of(base.policy) != base.policy else "",
                     "task": r.task, "episodes": len(a), "successes": int(a.sum()), "twin_successes": int(b.sum()),
                     "only_policy": int(((a == 1) & (b == 0)).sum()), "only_twin": int(((a == 0) & (b == 1)).sum())})
    if not rows:
        return [], rows
    lines = ["", "### Each policy against its control twin, paired by episode (the same weights on the same episodes)", "",
             "Pooled over training seeds and tasks: successes of the policy and of its twin, the episodes only one of "
             "them succeeds in, the difference (points) and the exact McNemar test's p. It covers episode noise only; "
             "the spread over training seeds is the paired t-test's above.", "",
             "| policy | twin | seeds | paired episodes | policy succeeds | twin succeeds | only the policy | only the twin "
             "| difference (points) | p (exact McNemar) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for cond, twin in dict.fromkeys((x["condition"], x["twin"]) for x in rows):
        mine = [x for x in rows if (x["condition"], x["twin"]) == (cond, twin)]
        n, b, c = (sum(x[k] for x in mine) for k in ("episodes", "only_policy", "only_twin"))
        seeds = ", ".join(dict.fromkeys(x["train_seed"] for x in mine)) or "–"
        lines.append(f"| {cond} | {twin} | {seeds} | {n} | {sum(x['successes'] for x in mine)} | "
                     f"{sum(x['twin_successes'] for x in mine)} | {b} | {c} | {100 * (b - c) / n:+.1f} | "
                     f"{p_text(mcnemar(b, c), 3)} |")
    lines += twins_by_seed(rows, records)
    return lines, rows


def twins_by_seed(rows: list[dict], records) -> list[str]:
    """The twin comparison seed by seed (McNemar on each seed's own episodes: a pooled McNemar counts each scene once
    per seed) and over seeds (the exact sign-flip test of the per-seed differences, with its floor, and the bootstrap
    over episodes and seeds)."""
    seeded = [x for x in rows if x["train_seed"] != ""]
    if not seeded:
        return []
    out = ["", "Seed by seed (each seed's episodes once: McNemar per seed) and over seeds (sign-flip, bootstrap):", "",
           "| policy | twin | seed | paired episodes | only the policy | only the twin | difference (points) | "
           "p (exact McNemar) |", "|---|---|---|---|---|---|---|---|"]
    summary = []
    for cond, twin in dict.fromkeys((x["condition"], x["twin"]) for x in seeded):
        diffs = []
        for seed in dict.fromkeys(x["train_seed"] for x in seeded if (x["condition"], x["twin"]) == (cond, twin)):
            mine = [x for x in seeded if (x["condition"], x["twin"], x["train_seed"]) == (cond, twin, seed)]
            n, b, c = (sum(x[k] for x in mine) for k in ("episodes", "only_policy", "only_twin"))
            diffs.append((b - c) / n)
            out.append(f"| {cond} | {twin} | {seed} | {n} | {b} | {c} | {100 * (b - c) / n:+.1f} | {p_text(mcnemar(b, c), 3)} |")
        if len(diffs) >= 2:
            sf = sign_flip(np.array(diffs))
            tasks = list(dict.fromkeys(x["task"] for x in seeded if x["condition"] == cond))
            a_m, b_m = outcome_matrices(records, cond, twin, tasks)
            boot = bootstrap_episodes_seeds(a_m, b_m) if a_m is not None else None
            summary.append(f"| {cond} | {twin} | {len(diffs)} | {100 * np.mean(diffs):+.1f} | {p_text(sf['p'], 3)}; "
                           f"{sf['floor']:.3g} | " + (f"[{100 * boot['ci_low']:+.1f}, {100 * boot['ci_high']:+.1f}]"
                                                     if boot else "–") + " |")
    if summary:
        out += ["", "| policy | twin | seeds | mean difference (points) | p (sign-flip over seeds; floor) | "
                "95 % bootstrap (episodes × seeds) |", "|---|---|---|---|---|---|", *summary]
    return out


def ending_table(records: list[EpisodeOutcomes]) -> list[str]:
    """Where the failed episodes ended (results.json ``goal_offset``: the task object minus the task's goal at the
    episode's end), per condition and task, pooled over training seeds: the failures, how many reached the grasp
    stage, and the object's horizontal distance from the goal and its height above it, median (min–max), cm — a
    nut on the peg's top is near it and high, one dropped in the carry far and low. No lines without a record."""
    groups: dict[tuple[str, str], list[tuple]] = {}
    for r in records:
        if r.goal_offset is None:
            continue
        setting = "" if r.perturbation == CLEAN else f" [{r.perturbation}]"
        g = groups.setdefault((condition_of(r.policy) + setting, r.task), [])
        grasped = r.grasped if r.grasped is not None else [None] * len(r.outcomes)
        g += [(off, gr) for ok, off, gr in zip(r.outcomes, r.goal_offset, grasped) if not ok]
    if not groups:
        return []

    out = ["", "### Where the failed episodes end (results.json goal_offset: the object minus the goal), pooled over "
           "training seeds", "", "| condition | task | failed episodes | grasped among them | horizontal distance "
           "(cm), median (min–max) | height above the goal (cm), median (min–max) |", "|---|---|---|---|---|---|"]
    for (cond, task), g in groups.items():
        gr = [x for _, x in g if x is not None]
        out.append(f"| {cond} | {task} | {len(g)} | {sum(gr) if gr else '–'} | "
                   f"{_mean_range([100 * float(np.hypot(o[0], o[1])) for o, _ in g], '.1f', np.median)} | "
                   f"{_mean_range([100 * float(o[2]) for o, _ in g], '.1f', np.median)} |")
    return out


def _mean_range(v: list[float], fmt: str, centre=np.mean) -> str:
    """A table cell: "mean (min–max)" (``centre``: np.median for "median (min–max)"), or "–" without values."""
    return f"{centre(v):{fmt}} ({min(v):{fmt}}–{max(v):{fmt}})" if v else "–"


def offline_table(conds: dict[str, Condition]) -> list[str]:
    """Per condition, its finetunes' metrics on their held-out keyframes (RUN/metrics.json), mean (min–max) over
    training seeds: the translation error (cm), the rotation error (degrees, with a rotation head) and the gripper's
    accuracy; no lines when no run records them."""
    rows = [(n, c) for n, c in conds.items() if c.offline and c.setting == CLEAN]  # one row per trained run
    if not rows:
        return []

    def cell(c: Condition, key: str, scale: float, fmt: str) -> str:
        return _mean_range([scale * float(o[key]) for o in c.offline.values() if o.get(key) is not None], fmt)

    out = ["", "### Held-out keyframes (each finetune's RUN/metrics.json: its held-out episodes), mean (min–max) over "
           "training seeds", "", "| condition | samples | translation error (cm) | rotation error (deg) | "
           "gripper accuracy (%) |", "|---|---|---|---|---|"]
    for name, c in rows:
        n = sorted({int(o.get("samples", 0)) for o in c.offline.values()})
        out.append(f"| {name} | {', '.join(map(str, n))} | {cell(c, 'translation_error_m', 100, '.1f')} | "
                   f"{cell(c, 'rotation_error_deg', 1, '.1f')} | {cell(c, 'gripper_accuracy', 100, '.0f')} |")
    return out


CURVE_AT = (0.1, 0.25, 0.5, 0.75, 1.0)  # fractions of a run's steps the learning-curve table reads


def curve_table(conds: dict[str, Condition]) -> list[str]:
    """The learning curves LeRobot's trainer logged for each peer (results.json ``train_curve``: [step, loss] every
    log interval): per run, the training loss at CURVE_AT of its steps (the logged point nearest each) — offline
    loss, LeRobot's own objective (ACT: L1 + KL; Diffusion Policy: the noise MSE), comparable along a run, not across
    policies. No lines when no evaluation records one."""
    runs = [(n, s, c.curves[s]) for n, c in conds.items() for s in sorted(c.curves, key=str)]
    if not runs:
        return []
    out = ["", "### Learning curves (training loss LeRobot logged, at a fraction of each run's steps)", "",
           "| condition | seed | steps | " + " | ".join(f"{100 * f:.0f} %" for f in CURVE_AT) + " |",
           "|---|---|---|" + "---|" * len(CURVE_AT)]
    for name, seed, curve in runs:
        steps = np.array([c[0] for c in curve], np.float64)
        loss = [float(c[1]) for c in curve]
        end = steps.max()
        cells = [f"{loss[int(np.argmin(np.abs(steps - f * end)))]:.3f}" for f in CURVE_AT]
        out.append(f"| {name} | {seed} | {int(end)} | " + " | ".join(cells) + " |")
    return out


def keyframe_table(conds: dict[str, Condition]) -> list[str]:
    """Per condition, task and keyframe index, its finetunes' held-out errors (RUN/metrics.json
    ``offline.by_keyframe``), mean (min–max) over training seeds: which stage of a task a policy misses (the keyframe
    stages in order: docs/simulators.md). The rotation column gives the mean and the median over the keyframes: a
    median near 180 deg is a target taken the wrong way round. No lines when no run records them."""
    groups: dict[tuple[str, str, int], list[dict]] = {}
    for name, c in conds.items():
        if c.setting != CLEAN:
            continue
        for o in c.offline.values():
            for r in o.get("by_keyframe", []):
                groups.setdefault((name, r["task"], int(r["keyframe"])), []).append(r)
    if not groups:
        return []

    def cell(rs: list[dict], key: str, scale: float, fmt: str) -> str:  # one seed: its value alone
        v = [scale * float(r[key]) for r in rs if r.get(key) is not None]
        return f"{v[0]:{fmt}}" if len(v) == 1 else _mean_range(v, fmt)

    out = ["", "### Held-out keyframes by task and keyframe (RUN/metrics.json offline.by_keyframe), mean (min–max) "
           "over training seeds", "", "| condition | task | keyframe | samples | translation error (cm) | "
           "rotation error (deg) | rotation error, median (deg) | gripper accuracy (%) |",
           "|---|---|---|---|---|---|---|---|"]
    for (name, task, k), rs in groups.items():
        n = ", ".join(map(str, sorted({int(r["samples"]) for r in rs})))
        out.append(f"| {name} | {task} | {k} | {n} | {cell(rs, 'translation_error_m', 100, '.1f')} | "
                   f"{cell(rs, 'rotation_error_deg', 1, '.1f')} | {cell(rs, 'rotation_error_deg_median', 1, '.1f')} | "
                   f"{cell(rs, 'gripper_accuracy', 100, '.0f')} |")
    return out


def write_results(folders: list[Path], out: Path, reproduces: Path | None = None) -> tuple[Path, dict[str, Condition]]:
    """Read the eval outputs, write ``out/results.md``, ``results.csv`` and ``paired.csv`` (and, with
    ``reproduces``, ``reproduce.md``: ``reproduction_table`` against that folder); returns the md path and the
    conditions."""
    ref, conds = read_evals(folders)
    records = read_outcomes([results_json(f) for f in folders])
    md, rows, prs, twins = tables(ref, conds, records)
    out = Path(out)
    atomic_write_bytes(out / "results.csv", _csv(rows))
    atomic_write_bytes(out / "paired.csv", _csv(prs))
    if twins:
        atomic_write_bytes(out / "twins.csv", _csv(twins))
    atomic_write_bytes(out / "results.md", md.encode())
    if reproduces is not None:
        atomic_write_bytes(out / "reproduce.md", reproduction_table(folders, reproduces).encode())
    return out / "results.md", conds


def reproduction_table(folders: list[Path], reference: Path) -> str:
    """Does each evaluation of ``folders`` reproduce the one of the same folder name under ``reference``?
    Per policy: the weights (the same sha256 on both sides, other weights, or unknown where a results.json
    records none), the episodes both ran (same sim seed and episode index, ``outcomes.pair_by_episode``) and
    whether every outcome is identical, else how many differ and the first (task, episode). A policy counts as the
    same policy only if all are identical; an evaluation whose weights are unknown on either side is named below
    the table (its identical outcomes cannot confirm the same weights)."""
    rows = ["| policy | weights sha256 | episodes compared | outcomes | successes (this, reference) |",
            "|---|---|---|---|---|"]
    same, unknown = 0, []
    for f in folders:
        f = Path(f)
        mine = read_outcomes([results_json(f)])
        theirs = read_outcomes([Path(reference) / f.name / "results.json"])
        ref = {(r.policy, r.perturbation, r.task): r for r in theirs}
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
        sha = _weights_cell(mine, theirs)
        if sha.startswith("unknown"):
            unknown.append(mine[0].policy if mine else f.name)
        verdict = "identical" if not differ else f"{differ} differ (first: {first})"
        same += not differ
        rows.append(f"| {mine[0].policy if mine else f.name} | {sha} | {n} | {verdict} | {k_a}, {k_b} |")
    return "\n".join([f"{same} of {len(folders)} evaluations reproduce the reference outcomes under {reference} "
                      "episode by episode.", ""] + rows + note_unknown_weights(unknown)) + "\n"


def _weights_cell(mine: list, theirs: list) -> str:
    """The weights column: the sha256 both record, "other weights", or "unknown (...)" naming the side without it."""
    a = next((r.weights_sha256 for r in mine if r.weights_sha256), None)
    b = next((r.weights_sha256 for r in theirs if r.weights_sha256), None)
    learned = any(r.spec and not is_control(r.spec) for r in mine)
    if not learned:
        return "–"
    if a and b:
        return a[:12] if a == b else f"other weights ({a[:12]} vs {b[:12]})"
    return "unknown (" + " and ".join(w for w, x in (("this", a), ("reference", b)) if not x) + ")"

"""The perturbation tables of ``mov3d eval-table``: several outputs' per-episode outcomes (results.json), training
seeds pooled per condition.

- ``pooled_perturbation_table``: rows = perturbation settings, columns = conditions; every drop pairs a
  perturbation episode with the clean outcome of the same policy, task and episode
  (``mov3d.analysis.outcomes.pair_with_clean``); a setting that changes no outcome is checked against the pixels it
  changes in the policy's views (``--pixels``: ``mov3d.analysis.visibility``); then each condition's drop against
  the first condition's (``paired_drop_table``) and the seconds per episode (``episode_seconds``).
- ``relative_drop_table`` (``--relative``): the paper's real-robot form, k / n and the relative drop from clean.

Cells come from ``mov3d.analysis.eval_tables.rate_cell``; intervals and tests from ``mov3d.analysis.significance``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from mov3d.analysis.eval_tables import p_text, rate_cell, seed_count
from mov3d.analysis.outcomes import (EpisodeOutcomes, clean_counterpart, condition_of, grasp_stage, note_unknown_weights,
                                     pair_with_clean, read_outcomes, train_seed_of, unknown_weights)
from mov3d.analysis.significance import paired, wilson
from mov3d.analysis.visibility import ViewChange, invisible_reason, pct
from mov3d.errors import Mov3dError
from mov3d.sim.perturb import CLEAN
from mov3d.store.atomic import atomic_write_bytes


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
    (``mov3d.analysis.visibility``) and report the share of the policy's pixels each setting changes. ``relative``:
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
    """``mov3d.analysis.visibility.settings_view_changes`` for the tasks, settings and sim seed of ``records``, on the
    first ``PIXEL_EPISODES`` episodes of the perturbation evaluations, in the views of the policies evaluated
    (their policy.json; they must share one view configuration)."""
    from mov3d.analysis.visibility import settings_view_changes

    pert = [r for r in records if r.perturbation != CLEAN]
    if not pert:
        raise Mov3dError("--pixels: no perturbation setting among the inputs")
    seeds = {r.seed for r in records}
    if len(seeds) > 1:
        raise Mov3dError(f"--pixels: the inputs ran different sim seeds ({sorted(seeds)})")
    view_settings = policy_view_config(records)
    first = min(r.first_episode for r in pert)
    tasks = list(dict.fromkeys(r.task for r in records))
    settings = list(dict.fromkeys(r.perturbation for r in pert))
    return settings_view_changes(tasks, settings, list(range(first, first + PIXEL_EPISODES)), seeds.pop(),
                                 view_settings)


def policy_view_config(records: list[EpisodeOutcomes]):
    """The ``ViewSettings`` of the learned policies evaluated (``RUN/policy.json``'s config and recorded [render]);
    an error where one is missing or they differ."""
    from mov3d.policy.inputs import ViewSettings
    from mov3d.policy.rvt import PolicyConfig
    from mov3d.sim.policies import is_control

    got = {}
    for spec in dict.fromkeys(r.spec for r in records if r.spec and not is_control(r.spec)):
        meta = Path(spec) / "policy.json"
        if not meta.is_file():
            raise Mov3dError(f"--pixels: no {meta} (the evaluated policy's config, for its views); run eval-table "
                             "from the folder the evaluation ran in")
        doc = json.loads(meta.read_text())
        got[ViewSettings.of_config(PolicyConfig.from_dict(doc["config"]), (doc.get("recipe") or {}).get("render"))] = spec
    if len(got) != 1:
        raise Mov3dError(f"--pixels needs the learned policies' single view configuration; found {len(got)}: "
                         + "; ".join(f"{spec}: {cfg}" for cfg, spec in got.items()))
    return next(iter(got))


def same_episode_pairs(records: list[EpisodeOutcomes]) -> dict[tuple[str, str], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """(condition, setting) -> {training seed: (perturbed [m], clean [m])}: every perturbation episode of the
    seed's policy, over the tasks the setting applies to, with the clean outcome of the same policy, task and
    episode (``mov3d.analysis.outcomes.pair_with_clean``, which refuses an episode without one)."""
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
    training seeds] and the paired t-test's p (``mov3d.analysis.significance.paired``: the per-seed rates a_s vs b_s, as the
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
    return text + f"{_pts(r['mean'])} [{_pts(r['ci_low'])}, {_pts(r['ci_high'])}] p {p_text(r['p'], 3)}"


def _pts(x: float) -> str:
    """Whole points, signed, a half rounded away from 0 (-2.5 -> "-3"); never "-0"."""
    return f"{int(math.copysign(math.floor(abs(x) + 0.5 + 1e-9), x)):+d}"


def _shape(records: list[EpisodeOutcomes]) -> str:
    """``4 × 10``: the tasks and the episodes per task of one policy's records (``4 × 25, 10`` if uneven)."""
    n = list(dict.fromkeys(len(r.outcomes) for r in records))
    return f"{len(records)} × {', '.join(map(str, n))}"


def pooled_perturbation_table(records: list[EpisodeOutcomes], changes: dict | None = None) -> str:
    """COLOSSEUM's Fig. 1b with same-episode drops, from the per-episode outcomes of several ``mov3d eval``
    outputs (``mov3d.analysis.outcomes.read_outcomes``): policies named ``<condition>-s<seed>`` (one per training
    seed) pooled into their condition. Rows = settings (``none`` first), columns = conditions.

    ``none``: each condition's clean success over all its clean episodes [95 % Wilson]. A perturbation setting f
    (``drop_cell``): for training seed s, its episodes E_s (the factor's episodes of every task f applies to),
    y_se the perturbed and x_se the clean outcome of the same policy, task and episode index; the perturbed rate
    pooled over seeds, sum y / |E| [95 % Wilson interval: episode noise], the clean rate of the same episodes,
    sum x / |E|, and the drop

        d_s = mean_{e in E_s} (y_se - x_se) = a_s - b_s   (points; a_s, b_s the seed's perturbed / clean rates),
        drop = mean_s d_s,  95 % interval  drop ± t(0.975, S - 1) SD_s(d_s) / sqrt(S),

    with p of the two-sided paired t-test of a_s against b_s over the S seeds (``mov3d.analysis.significance.paired``): the
    interval carries the spread between training seeds, and the episode noise within each d_s through it.

    A setting whose outcomes equal clean on every paired episode of every policy is marked "no visible effect";
    with ``changes`` (``mov3d.analysis.visibility.settings_view_changes``) the table also gives, per setting, the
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
    lines = ["| " + " | ".join(head + [f"{g} ({seed_count(n_seeds[g])})" for g in groups]) + " |",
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
    lines += note_unknown_weights(unknown_weights(records))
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
            row = [f"{g} ({seed_count(n_seeds[g])})", t, f"{k}/{n}"]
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
    observed SD of D_s (``mov3d.analysis.significance.paired``); a factor in ``invisible`` (no visible effect: every d_s is 0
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
            cells.append(f"{_pts(r['mean'])} [{_pts(r['ci_low'])}, {_pts(r['ci_high'])}] p {p_text(r['p'], 3)} "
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

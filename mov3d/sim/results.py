"""``mov3d results EVAL...``: the experiment's tables from several ``mov3d eval`` outputs, grouped by condition.

Each ``mov3d eval --out EVAL`` writes ``EVAL/results.json``: the episodes it ran (sim seed, first episode,
episodes per task, tasks) and, per policy, its condition, training seed and every episode's outcome. A
condition is a run folder's name without its ``-s<seed>`` suffix (``ft-geolink-s3`` -> ``ft-geolink``; the
training seed is read from the policy's recipe, ``finetune.seed``); the controls (``expert``,
``keyframe-expert``, ``noop``, ``open-loop``, a policy fed ``--blank`` images) are conditions of their own.
Outputs that ran other episodes are refused: every number compares policies on the same seeded layouts.

Tables (``results.md``, ``results.csv``, ``paired.csv``):

1. per condition and task: successes pooled over training seeds, k / n, with a 95 % Wilson interval (it covers
   episode noise only), and the mean and SD over seeds of the per-seed rates;
2. per condition and training seed: the success rate averaged over tasks;
3. for each pair of conditions with >= 2 training seeds in common: the paired difference d_s = A_s - B_s of
   the per-seed averages (points), its mean, SD, 95 % t-interval mean ± t(0.975, n-1) SD / sqrt(n), the
   two-sided paired t-test's p (``scipy.stats.ttest_rel``), and the minimal detectable difference: the
   smallest true mean difference a two-sided paired t-test at alpha = 0.05 detects with 80 % power given n
   pairs and the observed SD (the noncentral t distribution, integrated with scipy), with the seeds that the observed mean
   difference would need for 80 % power.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path

import numpy as np

from mov3d.errors import Mov3dError
from mov3d.sim.evaluate import is_control, wilson
from mov3d.store.atomic import atomic_write_bytes

RESULTS_KIND = "mov3d-eval"
SEED_SUFFIX = re.compile(r"-s(\d+)$")
BLANK = " [blank]"


def policy_identity(spec: str, blank: bool) -> dict:
    """label, condition, training seed and the weights' sha256 of an eval ``--policy`` entry (policy.json and a
    hash of policy.safetensors: the weights themselves are loaded by the evaluation)."""
    if is_control(spec):
        name = spec.split(":")[0]
        return {"label": name, "condition": name, "train_seed": None, "spec": spec, "blank": False}
    from mov3d.policy.io import policy_paths
    from mov3d.store.hashing import sha256_file

    weights, meta_path = policy_paths(Path(spec))
    meta = json.loads(meta_path.read_text())
    name = meta_path.parent.name
    seed = meta.get("recipe", {}).get("finetune", {}).get("seed")
    cond = SEED_SUFFIX.sub("", name)
    tag = BLANK if blank else ""
    return {"label": name + tag, "condition": cond + tag, "train_seed": None if seed is None else int(seed),
            "spec": spec, "blank": bool(blank), "encoder": meta.get("encoder", {}),
            "weights_sha256": sha256_file(weights)}  # which weights were evaluated, checkable against any copy


def write_results_json(out: Path, identities: list[dict], results: list[list], seed: int, first_episode: int,
                       episodes: int, tasks: list[str]) -> Path:
    """``out/results.json``: the episodes run and every policy's per-episode outcomes (``mov3d results`` reads it)."""
    doc = {"kind": RESULTS_KIND, "sim": "metaworld", "seed": int(seed), "first_episode": int(first_episode),
           "episodes": int(episodes), "tasks": list(tasks), "policies": []}
    for ident, res in zip(identities, results):
        for cond in dict.fromkeys(getattr(r, "perturbation", "none") for r in res):  # a perturbation: its own condition
            rs = [r for r in res if getattr(r, "perturbation", "none") == cond]
            tag = "" if cond == "none" else f" [{cond}]"
            doc["policies"].append({**ident, "label": ident["label"] + tag, "condition": ident["condition"] + tag,
                                    "perturbation": cond,
                                    "tasks": {r.task: {"successes": r.successes, "episodes": r.episodes,
                                                       "outcomes": list(r.outcomes)}
                                              for r in rs if getattr(r, "applicable", True)}})  # n/a tasks left out
    path = Path(out) / "results.json"
    atomic_write_bytes(path, (json.dumps(doc, indent=1, default=str) + "\n").encode())
    return path


@dataclass
class Condition:
    name: str
    seeds: dict = field(default_factory=dict)  # train seed (or None) -> {task: (successes, episodes)}
    finetune_cpu_s: dict = field(default_factory=dict)  # train seed -> CPU seconds of its finetune (RUN/metrics.json)
    eval_s: list = field(default_factory=list)  # wall seconds per evaluated episode, one per eval output


def finetune_cpu_seconds(run: Path) -> float | None:
    """CPU seconds of a finetune's training loop, from ``RUN/metrics.json``: the last sitting's CPU seconds per
    step times the run's steps (a resumed run records only its last sitting); None without the file."""
    path = Path(run) / "metrics.json"
    if not path.is_file():
        return None
    m = json.loads(path.read_text())
    t = m.get("train_time_this_sitting") or {}
    if not t.get("steps"):
        return None
    return float(t["cpu_s"]) / int(t["steps"]) * int(m["steps"])


def read_evals(folders: list[Path]) -> tuple[dict, dict[str, Condition]]:
    """(the episodes every output ran, conditions by name); refuses outputs that ran other episodes."""
    ref, conds, src = None, {}, {}
    for f in folders:
        path = Path(f) / "results.json" if Path(f).is_dir() else Path(f)
        if not path.exists():
            raise Mov3dError(f"{f}: no results.json (run `mov3d eval --out {f}` with this version of mov3d)")
        doc = json.loads(path.read_text())
        if doc.get("kind") != RESULTS_KIND:
            raise Mov3dError(f"{path}: not a mov3d eval output")
        key = {k: doc[k] for k in ("sim", "seed", "first_episode", "episodes", "tasks")}
        if ref is None:
            ref, ref_path = key, path
        elif key != ref:
            raise Mov3dError(f"{path} evaluated other episodes ({key}) than {ref_path} ({ref}): compare policies on "
                             f"the same seeded episodes (same --seed, --first-episode, --episodes, --tasks)")
        for p in doc["policies"]:
            c = conds.setdefault(p["condition"], Condition(p["condition"]))
            s = p["train_seed"]
            if s in c.seeds:
                raise Mov3dError(f"{p['condition']} training seed {s} appears twice ({src[(c.name, s)]} and {path})")
            src[(c.name, s)] = path
            c.seeds[s] = {t: (int(v["successes"]), int(v["episodes"])) for t, v in p["tasks"].items()}
            if s is not None and not p.get("blank"):
                cpu = finetune_cpu_seconds(Path(p["spec"])) if p.get("spec") else None
                if cpu is not None:
                    c.finetune_cpu_s[s] = cpu
            if p.get("wall_s_per_episode") is not None:
                c.eval_s.append(float(p["wall_s_per_episode"]))
    if ref is None:
        raise Mov3dError("no eval outputs given")
    # learned conditions first (in the order given), then blank-image controls, then the fixed controls
    rank = {n: (None in c.seeds) * 2 + n.endswith(BLANK) for n, c in conds.items()}
    return ref, dict(sorted(conds.items(), key=lambda kv: rank[kv[0]]))


def seed_average(per_task: dict, tasks: list[str]) -> float:
    """A seed's success rate averaged over tasks (each task weighs the same; tasks it lacks are left out)."""
    return float(np.mean([per_task[t][0] / per_task[t][1] for t in tasks if t in per_task]))


def task_set(c: Condition) -> set:
    return set.intersection(*(set(v) for v in c.seeds.values())) if c.seeds else set()


def paired(a: np.ndarray, b: np.ndarray, alpha: float = 0.05, power: float = 0.8) -> dict:
    """Paired comparison of per-seed values a_s, b_s (same seeds, in order): mean difference, SD, t-interval,
    p (two-sided paired t-test), minimal detectable difference at ``power`` and the seeds the observed
    difference would need."""
    from scipy import stats

    d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
    n = len(d)
    mean, sd = float(d.mean()), float(d.std(ddof=1))
    tcrit = float(stats.t.ppf(1 - alpha / 2, n - 1))
    half = tcrit * sd / math.sqrt(n)
    if sd > 1e-9:
        p = float(stats.ttest_rel(a, b).pvalue)
    else:  # every seed differs by the same amount (25-episode rates are coarse): the t-test is undefined
        sd, half = 0.0, 0.0
        p = 1.0 if abs(mean) < 1e-9 else float("nan")
    return {"n": n, "mean": mean, "sd": sd, "ci_low": mean - half, "ci_high": mean + half, "p": p,
            "mdd": mdd(sd, n, alpha, power), "seeds_needed": seeds_needed(abs(mean), sd, alpha, power)}


def t_power(delta: float, sd: float, n: int, alpha: float = 0.05) -> float:
    """Power of a two-sided one-sample (paired) t-test with n pairs when the true mean difference is delta:
    T = (Z + nc) / sqrt(V / df), Z ~ N(0, 1), V ~ chi2(df), df = n - 1, nc = delta sqrt(n) / sd, so
    P(|T| > t_crit) = E_V[Phi(nc - t_crit sqrt(V/df)) + Phi(-nc - t_crit sqrt(V/df))], integrated over V
    (scipy's noncentral t returns NaN at some df / nc, e.g. df = 1)."""
    from scipy import integrate, stats
    from scipy.special import ndtr

    if sd <= 0:
        return 1.0 if delta != 0 else alpha
    df, nc = n - 1, delta * math.sqrt(n) / sd
    tcrit = stats.t.ppf(1 - alpha / 2, df)
    log_norm = -(df / 2) * math.log(2.0) - math.lgamma(df / 2)  # chi2(df) density, in closed form: scipy.stats'
    # per-call overhead made each integral ~100x slower

    def f(v: float) -> float:
        s = tcrit * math.sqrt(v / df)
        chi2_pdf = math.exp(log_norm + (df / 2 - 1) * math.log(v) - v / 2)
        return (ndtr(nc - s) + ndtr(-nc - s)) * chi2_pdf

    lo, hi = stats.chi2.ppf([1e-12, 1 - 1e-12], df)
    return float(min(1.0, integrate.quad(f, lo, hi, limit=200, points=[float(df)])[0]))


def mdd(sd: float, n: int, alpha: float = 0.05, power: float = 0.8) -> float:
    """The smallest true mean difference detected with ``power`` (solves t_power(delta) = power)."""
    from scipy.optimize import brentq

    if n < 2 or not np.isfinite(sd):
        return float("nan")
    if sd == 0:
        return 0.0
    hi = sd
    while t_power(hi, sd, n, alpha) < power:
        hi *= 2
    return float(brentq(lambda x: t_power(x, sd, n, alpha) - power, 0.0, hi, xtol=1e-10))


def seeds_needed(delta: float, sd: float, alpha: float = 0.05, power: float = 0.8, most: int = 10_000) -> int | None:
    """The fewest paired seeds that detect a true difference ``delta`` with ``power`` (None if > ``most``).

    Power grows with n (nc = delta sqrt(n) / sd grows, t_crit shrinks), so the answer is found by doubling and
    bisection: O(log n) power integrals rather than one per n (a linear scan took minutes for small deltas)."""
    if delta <= 0:
        return None
    detects = lambda n: t_power(delta, sd, n, alpha) >= power  # noqa: E731
    lo, hi = 1, 2  # invariant: lo does not detect (a test needs n >= 2), hi is the candidate
    while not detects(hi):
        if hi >= most:
            return None
        lo, hi = hi, min(2 * hi, most)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if detects(mid) else (mid, hi)
    return hi


def _p(p: float, digits: int) -> str:
    """A p-value, or "n/a" where the paired t-test is undefined (every seed's difference the same, not zero)."""
    return f"{p:.{digits}f}" if math.isfinite(p) else "n/a"


def _pct(x: float) -> str:
    return f"{100 * x:.0f}%"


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
            cells.append(f"{_pct(k / n)} [{100 * lo:.0f}, {100 * hi:.0f}]{spread}")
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


def _csv(rows: list[dict]) -> bytes:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue().encode()


def write_results(folders: list[Path], out: Path) -> tuple[Path, dict[str, Condition]]:
    """Read the eval outputs, write ``out/results.md``, ``results.csv`` and ``paired.csv``; returns the md path."""
    ref, conds = read_evals(folders)
    md, rows, prs = tables(ref, conds)
    out = Path(out)
    atomic_write_bytes(out / "results.csv", _csv(rows))
    atomic_write_bytes(out / "paired.csv", _csv(prs))
    atomic_write_bytes(out / "results.md", md.encode())
    return out / "results.md", conds

"""Per-episode outcomes: what an evaluation ran, what each policy achieved, on disk (results.json) and back.

- ``TaskResult`` (``mov3d.sim.evaluate``'s): one policy's episodes of one task under one perturbation setting
  (1 / 0 per episode);
- the policies: a fixed control (``mov3d.sim.policies``: expert, keyframe-expert, noop, ``open-loop:DEMOS``) or a
  finetune run,
  identified by ``policy_identity``: its label (the run folder's name), its condition (the encoder variant:
  the name without its ``-s<seed>`` suffix, ``ft-geolink-s3`` -> ``ft-geolink``; a policy fed ``--blank``
  images is a condition of its own), its training seed (the recipe's ``finetune.seed``) and the sha256 of the
  weights evaluated;
- ``EVAL/results.json`` (``write_results_json``): the episodes run (sim seed, first episode, episodes per task,
  tasks) and every policy's per-episode outcomes, per perturbation setting;
- reading eval outputs back (``read_evals``): conditions by name (``Condition``), each with its training
  seeds' successes per task and its costs; outputs that ran other episodes are refused, so every number
  compares policies on the same seeded layouts;
- pairing: outcomes of the same episodes (``pair_by_episode``), the unit of a paired comparison; a
  perturbation's outcomes with the clean ones of the same policy, task and episodes (``read_outcomes``,
  ``clean_counterpart``, ``pair_with_clean``: an episode without its clean counterpart is an error).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mov3d.errors import Mov3dError
from mov3d.sim.perturb import CLEAN
from mov3d.sim.policies import PolicySpec, parse_policy
from mov3d.store.atomic import atomic_write_bytes

RESULTS_KIND = "mov3d-eval"
SEED_SUFFIX = re.compile(r"-s(\d+)$")  # a run folder <condition>-s<training seed>
BLANK = " [blank]"  # the tag of a policy fed blank images, on its label and condition
FIXED = " [fixed rotation]"  # the tag of a policy (or replay) run with every keyframe at the start orientation
CONTROL_TAGS = (BLANK, FIXED)  # a tagged condition is a control of its untagged self, compared with it only


def untagged(name: str) -> str:
    """A condition's name without its control tags (``rvt [fixed rotation]`` -> ``rvt``)."""
    for t in CONTROL_TAGS:
        name = name.replace(t, "")
    return name
def condition_of(label: str) -> str:
    """The condition of a policy labelled ``<condition>-s<seed>`` (the whole label where there is no suffix), its
    control tag kept: ``rvt-s0 [fixed rotation]`` -> ``rvt [fixed rotation]``."""
    tag = next((t for t in CONTROL_TAGS if label.endswith(t)), "")
    return SEED_SUFFIX.sub("", label.removesuffix(tag)) + tag


def train_seed_of(label: str) -> str:
    """The training seed of a policy labelled ``<condition>-s<seed>`` (the whole label where there is none)."""
    m = SEED_SUFFIX.search(label)
    return m.group(1) if m else label


def policy_identity(spec: PolicySpec | str, blank: bool, fixed_rotation: bool = False) -> dict:
    """label, condition, training seed and the weights' sha256 of an eval ``--policy`` entry (policy.json and a
    hash of policy.safetensors: the weights themselves are loaded by the evaluation). ``fixed_rotation``: the
    entry ran with every keyframe at the episode's start orientation: its label and condition carry ``FIXED``, and
    ``"fixed_rotation": true``."""
    spec = spec if isinstance(spec, PolicySpec) else parse_policy(spec)
    fixed = {"fixed_rotation": True} if fixed_rotation else {}
    if spec.control:
        tag = FIXED if fixed_rotation else ""
        return {"label": spec.name + tag, "condition": spec.name + tag, "train_seed": None, "spec": spec.text,
                "blank": False, **fixed}
    from mov3d.store.hashing import sha256_file

    if spec.kind == "lerobot":
        from mov3d.policy.lerobot import load

        p = load(spec.run, dict(spec.overrides))
        rec = p.record
        name = p.run.name
        tag = FIXED if fixed_rotation else ""
        return {"label": name + tag, "condition": condition_of(name) + tag,
                "train_seed": rec.get("train_seed"), "spec": spec.text, "blank": False,
                "lerobot_policy": p.type, "train_cpu_s": rec.get("train_cpu_s"), "train_steps": rec.get("steps"),
                "cameras": list(p.cameras), "image_size": p.size, "weights_sha256": sha256_file(p.weights),
                "train_curve": rec.get("curve") or [],  # [step, loss] as LeRobot logged them
                **({"inference_overrides": dict(spec.overrides)} if spec.overrides else {}), **fixed}
    from mov3d.policy.io import policy_paths

    weights, meta_path = policy_paths(spec.run)
    meta = json.loads(meta_path.read_text())
    name = meta_path.parent.name
    seed = meta.get("recipe", {}).get("finetune", {}).get("seed")
    tag = (BLANK if blank else "") + (FIXED if fixed_rotation else "")
    return {"label": name + tag, "condition": condition_of(name) + tag,
            "train_seed": None if seed is None else int(seed), "spec": spec.text, "blank": bool(blank),
            "encoder": meta.get("encoder", {}), "demos_sha256": (meta.get("demos") or {}).get("sha256"),
            "weights_sha256": sha256_file(weights), **fixed}  # which weights were evaluated, checkable against any copy


def evaluation_provenance(sim: str, budget: dict | None = None, commit: str | None = None) -> dict:
    """What made an evaluation (results.json ``provenance``): the commit (``commit``: the one read when the
    evaluation started, its code; HEAD can move while it runs), the machine, the versions (torch, the simulator's:
    MuJoCo and robosuite or Meta-World) and the decision budget (``max_decisions`` keyframes a learned policy
    decides, each task's ``max_steps`` control steps)."""
    from mov3d.train.provenance import git_commit, machine, sim_versions, versions

    m = machine()
    m.pop("torch_threads", None)
    return {"git_commit": commit or git_commit(), "machine": m, "versions": {**versions(), **sim_versions(sim)},
            "budget": budget or {}}


def write_results_json(out: Path, identities: list[dict], results: list[list], seed: int, first_episode: int,
                       episodes: int, tasks: list[str], sim: str = "metaworld", provenance: dict | None = None) -> Path:
    """``out/results.json``: the episodes run and every policy's per-episode outcomes (``mov3d results`` reads
    it). A perturbation setting is a condition of its own: ``rvt [mo_color]``. ``provenance``:
    ``evaluation_provenance``'s."""
    doc = {"kind": RESULTS_KIND, "sim": sim, "seed": int(seed), "first_episode": int(first_episode),
           "episodes": int(episodes), "tasks": list(tasks),
           **({"provenance": provenance} if provenance is not None else {}), "policies": []}
    for ident, res in zip(identities, results):
        for setting in dict.fromkeys(getattr(r, "perturbation", CLEAN) for r in res):
            rs = [r for r in res if getattr(r, "perturbation", CLEAN) == setting]
            tag = "" if setting == CLEAN else f" [{setting}]"
            doc["policies"].append({**ident, "label": ident["label"] + tag, "condition": ident["condition"] + tag,
                                    "perturbation": setting,
                                    "tasks": {r.task: {"successes": r.successes, "episodes": r.episodes,
                                                       "outcomes": list(r.outcomes),
                                                       **({"grasped": list(r.grasped)} if getattr(r, "grasped", None) else {}),
                                                       **({"goal_offset": list(r.goal_offsets)}
                                                          if getattr(r, "goal_offsets", None) else {})}
                                              for r in rs if getattr(r, "applicable", True)}})  # n/a tasks left out
    path = Path(out) / "results.json"
    atomic_write_bytes(path, (json.dumps(doc, indent=1, default=str) + "\n").encode())
    return path


@dataclass
class Condition:
    name: str
    setting: str = CLEAN  # the perturbation setting it was evaluated under (``none``: clean)
    seeds: dict = field(default_factory=dict)  # train seed (or None) -> {task: (successes, episodes)}
    finetune_cpu_s: dict = field(default_factory=dict)  # train seed -> CPU seconds of its finetune (RUN/metrics.json)
    eval_s: list = field(default_factory=list)  # wall seconds per evaluated episode, one per eval output
    curves: dict = field(default_factory=dict)  # train seed -> [[step, training loss], ...] (a LeRobot peer's)
    act_ms: list = field(default_factory=list)  # wall ms per decision (keyframe or control step), one per eval output
    act_calls: list = field(default_factory=list)  # decisions per episode, one per eval output
    unknown_weights: list = field(default_factory=list)  # labels of learned policies whose results.json has no sha256
    offline: dict = field(default_factory=dict)  # train seed -> its finetune's held-out metrics (RUN/metrics.json)


def run_metrics(run: Path) -> dict:
    """A finetune's ``RUN/metrics.json`` ({} without the file)."""
    path = Path(run) / "metrics.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def finetune_cpu_seconds(m: dict) -> float | None:
    """CPU seconds of a finetune's training loop, from its metrics.json ``m``: the sum over its sittings
    (``sittings``: a start and each resume) where every one is recorded; else the recorded sittings' CPU seconds
    per step times the run's steps (a run resumed from a checkpoint older than that record), or, in a run older
    still, the last sitting's (``train_time_this_sitting``); None where it records none."""
    sittings = m.get("sittings") or []
    known = [s for s in sittings if s.get("recorded", True) and "cpu_s" in s]
    if sittings and len(known) == len(sittings):
        return float(sum(s["cpu_s"] for s in known))
    steps = sum(s["steps"][1] - s["steps"][0] for s in known)
    if steps:
        return float(sum(s["cpu_s"] for s in known)) / steps * int(m["steps"])
    t = m.get("train_time_this_sitting") or {}
    if not t.get("steps"):
        return None
    return float(t["cpu_s"]) / int(t["steps"]) * int(m["steps"])


def results_json(output: Path) -> Path:
    """An eval output's results.json: the folder's, or the path itself where it names the file."""
    output = Path(output)
    return output / "results.json" if output.is_dir() else output


def read_evals(folders: list[Path]) -> tuple[dict, dict[str, Condition]]:
    """(the episodes every output ran, conditions by name); refuses outputs that ran other episodes."""
    ref, conds, src = None, {}, {}
    for f in folders:
        path = results_json(f)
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
            c = conds.setdefault(p["condition"], Condition(p["condition"], p.get("perturbation", CLEAN)))
            s = p["train_seed"]
            if s in c.seeds:
                raise Mov3dError(f"{p['condition']} training seed {s} appears twice ({src[(c.name, s)]} and {path})")
            src[(c.name, s)] = path
            c.seeds[s] = {t: (int(v["successes"]), int(v["episodes"])) for t, v in p["tasks"].items()}
            if s is not None and not p.get("weights_sha256"):
                c.unknown_weights.append(p["label"])
            if s is not None and untagged(c.name) == c.name and p.get("spec"):  # a run's own costs, not its controls'
                m = run_metrics(Path(p["spec"]))  # the run as the evaluation named it
                cpu = finetune_cpu_seconds(m) if p.get("train_cpu_s") is None else float(p["train_cpu_s"])  # a peer's
                if cpu is not None:
                    c.finetune_cpu_s[s] = cpu
                if m.get("offline"):  # its held-out keyframes: translation_error_m, gripper_accuracy, rotation_error_deg
                    c.offline[s] = m["offline"]
            if p.get("wall_s_per_episode") is not None:
                c.eval_s.append(float(p["wall_s_per_episode"]))
            if p.get("train_curve") and untagged(c.name) == c.name:
                c.curves[s] = p["train_curve"]
            if p.get("act_ms_per_call") is not None:
                c.act_ms.append(float(p["act_ms_per_call"]))
                c.act_calls.append(float(p["act_calls_per_episode"]))
    if ref is None:
        raise Mov3dError("no eval outputs given")
    # learned conditions first (in the order given), then blank-image controls, then the fixed controls
    rank = {n: (None in c.seeds) * 2 + (n != untagged(n)) for n, c in conds.items()}
    return ref, dict(sorted(conds.items(), key=lambda kv: rank[kv[0]]))


def task_set(c: Condition) -> set:
    """The tasks every training seed of ``c`` ran (a perturbation factor leaves out the tasks it cannot change)."""
    return set.intersection(*(set(v) for v in c.seeds.values())) if c.seeds else set()


def seed_average(per_task: dict, tasks: list[str]) -> float:
    """A seed's success rate averaged over tasks, mean_t k_t / n_t (each task weighs the same; tasks it lacks
    are left out)."""
    return float(np.mean([per_task[t][0] / per_task[t][1] for t in tasks if t in per_task]))


def pair_by_episode(a: list[int], b: list[int], first_a: int = 0,
                    first_b: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two outcome lists on the episodes both ran: (episodes [m], a's outcomes [m], b's outcomes [m]).

    ``a[i]`` is the outcome (1 / 0) of episode ``first_a + i`` (a ``TaskResult``'s or results.json's
    ``outcomes``, in episode order from the evaluation's first episode); likewise ``b``. Episode e is the
    same seeded layout for every policy and setting, so the pairs compare like with like: the same policy
    clean and perturbed, or two policies on the same scenes."""
    ea = np.arange(first_a, first_a + len(a))  # [len(a)] episode indices
    eb = np.arange(first_b, first_b + len(b))
    shared = np.intersect1d(ea, eb)  # [m], sorted
    xa = np.asarray(a, np.int64)[shared - first_a]
    xb = np.asarray(b, np.int64)[shared - first_b]
    return shared, xa, xb


# ------------------------------------------------------------------------------------------ same-episode pairs


@dataclass
class EpisodeOutcomes:
    """One policy's outcomes on one task under one perturbation setting, as one results.json stores them:
    ``outcomes[i]`` is episode ``first_episode + i`` of sim seed ``seed``."""

    policy: str  # the policy's label without the setting's tag: ``rvt-s0`` (results.json: ``rvt-s0 [mo_color]``)
    perturbation: str
    task: str
    seed: int
    first_episode: int
    outcomes: list
    weights_sha256: str | None = None
    spec: str | None = None  # the evaluated run folder (or control)
    source: str = ""  # the results.json it came from
    grasped: list | None = None  # per episode, the grasp stage reached (evaluations that record it)
    goal_offset: list | None = None  # per episode, [3] m: the object minus the goal at its end (evaluations that record it)

    @property
    def episodes(self) -> np.ndarray:
        """[n] the episode indices of ``outcomes``."""
        return np.arange(self.first_episode, self.first_episode + len(self.outcomes))


def read_outcomes(paths: list[Path]) -> list[EpisodeOutcomes]:
    """Every (policy, setting, task) outcome list of the given results.json files, in file order. The same
    (policy, setting, task) twice is an error (an output passed twice, or two evaluations of one policy)."""
    out, seen = [], {}
    for path in map(Path, paths):
        doc = json.loads(path.read_text())
        if doc.get("kind") != RESULTS_KIND:
            raise Mov3dError(f"{path}: not a mov3d eval output (results.json of `mov3d eval`)")
        for p in doc["policies"]:
            setting = p.get("perturbation", CLEAN)
            tag = "" if setting == CLEAN else f" [{setting}]"
            label = p["label"].removesuffix(tag)
            for task, v in p["tasks"].items():
                key = (label, setting, task)
                if key in seen:
                    raise Mov3dError(f"{label} {setting} {task} appears twice ({seen[key]} and {path})")
                seen[key] = path
                out.append(EpisodeOutcomes(label, setting, task, int(doc["seed"]), int(doc["first_episode"]),
                                           [int(x) for x in v["outcomes"]], p.get("weights_sha256"), p.get("spec"),
                                           str(path), [int(x) for x in v["grasped"]] if "grasped" in v else None,
                                           [[float(c) for c in x] for x in v["goal_offset"]] if "goal_offset" in v else None))
    return out


def unknown_weights(records: list[EpisodeOutcomes]) -> list[str]:
    """The learned policies among ``records`` whose evaluation recorded no weights' sha256 (outputs written before
    results.json held it): their outcomes are paired by label, and that they came from one set of weights is not
    checked. A table over them says so (``note_unknown_weights``)."""
    return sorted({r.policy for r in records if r.spec and not parse_policy(r.spec).control and not r.weights_sha256})


def note_unknown_weights(labels: list[str]) -> list[str]:
    """The table lines that name the evaluations whose weights are unknown (none: no line)."""
    if not labels:
        return []
    return ["", f"Weights unknown for {len(labels)} evaluation(s) ({', '.join(labels)}): their results.json records no "
            "weights' sha256 (evaluated before mov3d recorded it), so pairing them by label cannot confirm that the "
            "same weights were evaluated; re-evaluate them to record it."]


def grasp_stage(records: list[EpisodeOutcomes], tasks) -> list[EpisodeOutcomes]:
    """The records of ``tasks`` with their grasp stage as the outcome (the episode's object held and lifted), for
    the tables of a task's stages; an error where an evaluation did not record it."""
    from dataclasses import replace

    out = []
    for r in records:
        if r.task not in tasks:
            continue
        if r.grasped is None:
            raise Mov3dError(f"{r.policy} {r.task} ({r.source}) has no grasp stage: evaluate it with this version")
        out.append(replace(r, outcomes=list(r.grasped)))
    return out


def clean_counterpart(pert: EpisodeOutcomes, records: list[EpisodeOutcomes]) -> EpisodeOutcomes:
    """The clean (``none``) outcomes of ``pert``'s policy and task among ``records``; an error without one."""
    got = [r for r in records if r.perturbation == CLEAN and r.policy == pert.policy and r.task == pert.task]
    if not got:
        raise Mov3dError(f"{pert.policy} {pert.task} under {pert.perturbation} ({pert.source}) has no clean "
                         f"evaluation among the inputs: add the policy's clean `mov3d eval` output (the same "
                         f"--seed, covering episodes {pert.first_episode}..{pert.first_episode + len(pert.outcomes) - 1})")
    return got[0]  # read_outcomes refuses duplicates


def pair_with_clean(pert: EpisodeOutcomes, clean: EpisodeOutcomes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(episodes [m], perturbed outcomes [m], clean outcomes [m]) of every episode ``pert`` ran, each paired
    with the clean outcome of the same episode: same policy (label, and weights where both record them),
    task, sim seed and episode index e. A perturbation episode without that clean counterpart is an error:
    a drop is never taken against other episodes."""
    where = f"{pert.policy} {pert.task} under {pert.perturbation} ({pert.source}) against {clean.source}"
    # (where either side records no weights' sha256 the pair is by label alone: unknown_weights names them)
    if clean.perturbation != CLEAN:
        raise Mov3dError(f"{where}: the counterpart is not a clean evaluation ({clean.perturbation})")
    if (pert.policy, pert.task) != (clean.policy, clean.task):
        raise Mov3dError(f"{where}: another policy or task ({clean.policy} {clean.task})")
    if pert.weights_sha256 and clean.weights_sha256 and pert.weights_sha256 != clean.weights_sha256:
        raise Mov3dError(f"{where}: other weights (sha256 {pert.weights_sha256[:12]}… vs {clean.weights_sha256[:12]}…)")
    if pert.seed != clean.seed:
        raise Mov3dError(f"{where}: other episodes (--seed {pert.seed} vs {clean.seed})")
    ep, a, b = pair_by_episode(pert.outcomes, clean.outcomes, pert.first_episode, clean.first_episode)
    if len(ep) != len(pert.outcomes):
        lost = sorted(set(pert.episodes.tolist()) - set(ep.tolist()))
        raise Mov3dError(f"{where}: episodes {lost[0]}..{lost[-1]} have no clean counterpart (clean episodes "
                         f"{clean.first_episode}..{clean.first_episode + len(clean.outcomes) - 1})")
    return ep, a, b

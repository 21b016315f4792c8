"""``mov3d train finetune``: a keyframe policy on demonstrations (mov3d's Meta-World demos or RLBench's).

Samples (``inputs.Sample``): for every episode frame but the last, the merged camera cloud of that frame
(back-projected RGB-D, cropped to the workspace) and, as the target, the next keyframe's gripper position and
open/close state (and, for a policy that predicts rotation — ``cfg.predicts_rotation`` — its orientation:
``gripper_pose[3:7]``, x y z w). Each step draws a batch with ``numpy.random.default_rng([seed, step])`` — so
resuming at step N draws exactly what an uninterrupted run would — and the policy kind (``mov3d.policy.kinds``;
rvt) makes its input of it (``model.make_batch``: points and targets augmented together, translation and yaw, the
yaw turning the target orientation too, ``R' = Rz(a) R``; the policy's views rendered) and gives its loss terms
(``model(batch)``; rvt: heatmap CE + gripper CE, + rotation CE over the Euler axes' classes), summed here and
trained with LAMB (warm-up, cosine: mov3d.train.schedule); each term is logged. Held-out episodes
(``val_episodes`` per task) give offline metrics from the policy's own decisions (``model.decide``): translation
error of the predicted keyframe, gripper accuracy (and ``rotation_error_deg``: the geodesic angle between the
predicted rotation and the target's).

    RUN/policy.safetensors + policy.json   weights (encoder included); config, tasks, provenance and the
                                           demonstrations' seeds (mov3d.policy.io; nothing is pickled)
    RUN/checkpoints/last.safetensors       + optimiser and step, for --resume (mov3d.train.checkpoint)
    RUN/tb/, RUN/metrics.json              losses, offline metrics, CPU seconds; ``sittings``: what each start or
                                           resume trained on, where and at what cost (``sitting_inputs``)

The encoder is finetuned jointly with the policy (``policy.encoder_mode = "finetune"``, the paper's recipe) at
``finetune.encoder_lr_mult`` times the policy's learning rate, or kept frozen (``"frozen"``). Keyframe targets
outside ``policy.bounds`` are refused (RLBench demonstrations need ``--config finetune_rlbench``).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from mov3d.errors import Mov3dError
from mov3d.policy.inputs import Sample
from mov3d.policy.kinds import make_policy
from mov3d.policy.lamb import Lamb
from mov3d.policy.rotation import geodesic_deg
from mov3d.policy.views import frames_to_cloud
from mov3d.store.atomic import atomic_write_bytes
from mov3d.train.checkpoint import read_checkpoint, write_checkpoint
from mov3d.train.provenance import git_commit, machine, versions
from mov3d.train.schedule import lr_at

log = logging.getLogger(__name__)

CHECKPOINT_KIND = "mov3d-policy-checkpoint"
LOSS_TAGS = {"translation": "translation_ce", "gripper": "gripper_ce", "rotation": "rotation_ce"}  # TensorBoard's


def load_samples(demos: Path, tasks: list[str] | None, bounds, val_episodes: int,
                 cameras: list[str] | None = None, failures: list | None = None, rotation: bool = False
                 ) -> tuple[list[str], list[Sample], list[Sample]]:
    """(task names, training samples, held-out samples); refuses keyframe targets outside ``bounds``. An episode
    that does not read is skipped, with one row appended to ``failures`` (when given). ``rotation``: samples
    carry the next keyframe's quaternion too."""
    from mov3d.demos.format import EPISODE_LAYOUT, iter_episodes

    by_task: dict[str, list] = {}
    for ep in iter_episodes(demos, tasks, cameras=cameras or None, failures=failures):  # other tasks' folders unread
        by_task.setdefault(ep.task, []).append(ep)
    if not by_task:
        raise Mov3dError(f"no episodes under {demos} (expected {EPISODE_LAYOUT})")
    check_targets_in_bounds(by_task, bounds)
    names = sorted(by_task)
    train, val = [], []
    for ti, name in enumerate(names):
        eps = by_task[name]
        n_val = min(val_episodes, max(0, len(eps) - 1))
        for k, ep in enumerate(eps):
            keys = [0] + list(ep.keyframes)
            for j, (a, b) in enumerate(zip(keys[:-1], keys[1:])):  # the target: keyframe j
                xyz, rgb = frames_to_cloud(ep.frames[a].cameras, bounds)
                pose = np.asarray(ep.frames[b].gripper_pose, float)
                if rotation and not np.linalg.norm(pose[3:7]) > 1e-6:
                    where = getattr(ep, "folder", None) or name
                    raise Mov3dError(f"{where}: frame {b} has no orientation (gripper_pose[3:7] = "
                                     f"{pose[3:7].tolist()}): a policy that predicts rotation needs x y z w "
                                     f"quaternions")
                s = Sample(ti, xyz, rgb, pose[:3].copy(), float(ep.frames[b].gripper_open),
                           pose[3:7].copy() if rotation else None, keyframe=j)
                (val if k >= len(eps) - n_val else train).append(s)
    return names, train, val


def check_targets_in_bounds(by_task: dict[str, list], bounds, tol: float = 1e-3) -> None:
    """Every keyframe target must lie in the policy's workspace (its heatmaps cannot point outside it)."""
    from mov3d.demos.format import target_extent

    b = np.asarray(bounds, np.float64).reshape(2, 3)
    for task, eps in by_task.items():
        pts = np.array([ep.frames[k].gripper_pose[:3] for ep in eps for k in ep.keyframes], np.float64).reshape(-1, 3)
        out = ~((pts >= b[0] - tol) & (pts <= b[1] + tol)).all(axis=1)
        if out.any():
            lo, hi = target_extent(eps)[task]
            span = ", ".join(f"{a} {lo[i]:.2f}..{hi[i]:.2f}" for i, a in enumerate("xyz"))
            box = ", ".join(f"{a} {b[0, i]:.2f}..{b[1, i]:.2f}" for i, a in enumerate("xyz"))
            raise Mov3dError(f"{task}: {int(out.sum())} of {len(pts)} keyframe targets lie outside the policy's bounds "
                             f"({box} m; targets span {span} m): the policy could never reach them. Pass the "
                             f"recipe of the demonstrations' simulator (--config finetune_robosuite for robosuite's, "
                             f"finetune_rlbench for RLBench's: RVT's scene bounds), or set policy.bounds")


def build_encoder(spec: str | None, recipe: dict):
    """The encoder a finetune starts from: ``--encoder`` parsed once (``mov3d.policy.encoder_spec.EncoderSpec``)
    -> (encoder or None, its record)."""
    from mov3d.policy.encoder_spec import EncoderSpec

    return EncoderSpec.parse(spec).build(recipe)


@dataclass
class FinetuneSummary:
    steps: int = 0
    start_step: int = 0
    losses: list = field(default_factory=list)
    offline: dict = field(default_factory=dict)
    run_dir: str = ""
    failures: list = field(default_factory=list)  # demonstration episodes that did not read (RUN/failures.parquet)
    warnings: list = field(default_factory=list)  # what a resume found (check_resumed_demos)

    def lines(self) -> list[str]:
        """What ``mov3d train finetune`` prints at the end."""
        run, out = Path(self.run_dir), [f"warning: {w}" for w in self.warnings]
        if self.failures:
            f = self.failures[0]
            out.append(f"{len(self.failures)} demonstration episode(s) skipped (rows in {run / 'failures.parquet'}), "
                       f"e.g. {f['path']}: {f['error_type']}: {f['message']}")
        if self.losses:
            out.append(f"finetune: steps {self.start_step} -> {self.steps}; loss {self.losses[0][1]:.3f} -> "
                       f"{self.losses[-1][1]:.3f}")
        if self.offline:
            o = self.offline
            rot = f", rotation error {o['rotation_error_deg']:.1f} deg" if "rotation_error_deg" in o else ""
            out.append(f"held-out demos: translation error {100 * o['translation_error_m']:.1f} cm, "
                       f"gripper accuracy {100 * o['gripper_accuracy']:.0f}%{rot} ({o['samples']} keyframes)")
        return out + [f"policy: {run / 'policy.safetensors'} (+ policy.json)"]


def param_groups(model, lr: float, encoder_lr_mult: float) -> list[dict]:
    """The policy's trainable parameters at ``lr``; the encoder's (when finetuned) at ``lr * encoder_lr_mult``.
    Each group carries its ``lr_mult``; the schedule sets ``lr = lr_at(step) * lr_mult``."""
    enc = {id(p) for p in model.encoder.parameters()} if model.encoder is not None else set()
    own = [p for p in model.parameters() if p.requires_grad and id(p) not in enc]
    groups = [{"params": own, "lr": lr, "lr_mult": 1.0, "name": "policy"}]
    enc_params = [p for p in model.encoder.parameters() if p.requires_grad] if model.encoder is not None else []
    if enc_params:
        groups.append({"params": enc_params, "lr": lr * encoder_lr_mult, "lr_mult": float(encoder_lr_mult),
                       "name": "encoder"})
    return groups


def run_finetune(demos: Path, out: Path, recipe: dict, encoder: str | None, resume: bool = False, progress=None,
                 max_steps: int | None = None, kind: str | None = None) -> FinetuneSummary:
    """Train a policy of ``kind`` (``mov3d.policy.kinds``; None: rvt) on ``demos`` into ``out`` (module
    docstring): the kind's model gives its loss terms (``model(batch)``), the trainer sums them."""
    from mov3d.demos.format import demo_seeds, demos_fingerprint, demos_sim
    from mov3d.policy.io import save_policy
    from mov3d.policy.kinds import get_kind

    fc = recipe["finetune"]
    out = Path(out)
    failures: list[dict] = []
    probe_cfg = get_kind(kind).config.from_recipe(recipe, ())
    tasks, train, val = load_samples(Path(demos), fc["tasks"] or None, recipe["policy"]["bounds"],
                                     int(fc["val_episodes"]), list(fc["cameras"]), failures,
                                     rotation=probe_cfg.predicts_rotation)
    if not train:
        raise Mov3dError("no training samples: every episode was held out (lower finetune.val_episodes)")
    demos_info = {"path": str(demos), "seeds": demo_seeds(Path(demos), tasks),  # every episode, held-out ones too
                  "sha256": demos_fingerprint(Path(demos), tasks),  # the bytes trained on: a retrained run checks them
                  "sim": demos_sim(Path(demos), tasks)}  # where they were generated: eval's default --sim
    enc, enc_info = build_encoder(encoder, recipe)
    torch.manual_seed(int(fc["seed"]))
    model = make_policy(recipe, tasks, enc, kind)
    cfg = model.cfg
    enc_info["mode"] = cfg.encoder_mode if enc is not None else None
    groups = param_groups(model, float(fc["lr"]), float(fc["encoder_lr_mult"]))
    params = [p for g in groups for p in g["params"]]
    opt = Lamb(groups, lr=float(fc["lr"]), weight_decay=float(fc["weight_decay"]))
    total = int(fc["steps"])  # the schedule's length: the recipe's; --max-steps only stops early
    stop = min(total, int(max_steps)) if max_steps else total
    warmup = int(fc["warmup_steps"])
    step = 0
    earlier: list[dict] = []  # the run's sittings before this one (its checkpoint's "sittings")
    warnings: list[str] = []
    if resume:
        doc = read_checkpoint(out, model, opt, CHECKPOINT_KIND)
        step = int(doc["step"])
        earlier = list(doc.get("sittings") or ([{"steps": [0, step], "recorded": False}] if step else []))
        warnings = check_resumed_demos(earlier, demos_info, step)
    out.mkdir(parents=True, exist_ok=True)
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(out / "tb"), purge_step=step if resume else None)
    summary = FinetuneSummary(start_step=step, run_dir=str(out), failures=failures, warnings=warnings)
    from mov3d.store.manifest import FAILURES_SCHEMA, write_manifest

    write_manifest(out / "failures.parquet", sorted(failures, key=lambda r: r["path"]), FAILURES_SCHEMA)
    aug = {"translate_frac": float(fc["aug_translate_frac"]), "yaw_deg": float(fc["aug_yaw_deg"])} if fc["augment"] else None
    if progress is not None:
        progress.set_total(stop)
        progress.update(step)
    batch = int(fc["batch_size"])
    model.train()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    commit = git_commit()  # the code this sitting runs: HEAD can move while it trains
    start, this = step, sitting_inputs(demos_info, commit)  # what this sitting trains on and where: fixed while it runs

    def sittings() -> list[dict]:  # every sitting so far, this one included: what the checkpoint carries on
        return earlier + [{"steps": [int(start), int(step)], "wall_s": round(time.perf_counter() - wall0, 3),
                           "cpu_s": round(time.process_time() - cpu0, 3), **this}]

    while step < stop:
        rng = np.random.default_rng([int(fc["seed"]), step])
        idx = rng.choice(len(train), size=min(batch, len(train)), replace=len(train) < batch)
        bt = model.make_batch(train, idx, rng, aug)
        base_lr = lr_at(step, total, warmup, float(fc["lr"]))
        for g in opt.param_groups:
            g["lr"] = base_lr * g["lr_mult"]
        terms = model(bt)  # the kind's loss terms, summed in their order
        loss = None
        for v in terms.values():
            loss = v if loss is None else loss + v
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        step += 1
        lv = float(loss.detach())
        summary.losses.append((step, lv))
        writer.add_scalar("train/loss", lv, step)
        for name, v in terms.items():
            writer.add_scalar(f"train/{LOSS_TAGS.get(name, name)}", float(v.detach()), step)
        writer.add_scalar("train/lr", base_lr, step)
        if progress is not None:
            progress.update(1)
            progress.set_postfix_str(f"loss={lv:.3f}")
        if step % int(fc["ckpt_every"]) == 0 or step == stop:
            write_checkpoint(out, model, opt, step, CHECKPOINT_KIND, extra={"sittings": sittings()})
    summary.steps = step
    train_time = {"wall_s": round(time.perf_counter() - wall0, 1), "cpu_s": round(time.process_time() - cpu0, 1),
                  "steps": step - summary.start_step, "torch_threads": torch.get_num_threads()}
    summary.offline = offline_metrics(model, val, tasks) if val else {}
    for k, v in summary.offline.items():
        if isinstance(v, (int, float)):
            writer.add_scalar(f"val/{k}", v, step)
    writer.close()
    save_policy(out, model, enc_info, recipe, demos_info)
    atomic_write_bytes(out / "metrics.json", json.dumps({"steps": step, "offline": summary.offline,
                                                         "train_samples": len(train), "val_samples": len(val),
                                                         "tasks": tasks, "encoder": enc_info,
                                                         "provenance": {"git_commit": commit, "versions": versions(),
                                                                        "machine": machine()},
                                                         "train_time_this_sitting": train_time,
                                                         "sittings": sittings()}, indent=2,
                                                        default=str).encode())
    return summary


def sitting_inputs(demos_info: dict, commit: str | None) -> dict:
    """What one sitting of a run (a start or a resume) trains on and where: the demonstrations (``demos_info``'s
    sha256 and a digest of its episodes' seeds), the machine and the code. With the sitting's steps [from, to] and its
    wall and CPU seconds it is the sitting's record; a run's checkpoint carries every sitting's, so metrics.json can
    say what each part of a resumed run was trained on, where and at what cost."""
    return {"demos_sha256": demos_info["sha256"], "demos_seeds_sha256": seeds_digest(demos_info),
            "machine": machine(), "git_commit": commit}


def seeds_digest(demos_info: dict) -> str:
    """The sha256 of the demonstrations' episodes, by their seeds (``demo_seeds``): which episodes, not their bytes."""
    from mov3d.store.hashing import sha256_text

    return sha256_text(json.dumps(demos_info["seeds"], sort_keys=True))


def check_resumed_demos(earlier: list[dict], demos_info: dict, step: int) -> list[str]:
    """Compare the demonstrations a run resumes on with those of its last recorded sitting: other episodes (their
    seeds differ) are refused — the run would be a mix of two datasets; the same episodes in other bytes (a software
    renderer's pixels differ between CPUs: docs/simulators.md, "Rendering and the CPU") continue, with a warning
    that the summary repeats and metrics.json's ``sittings`` keep. Returns the warnings."""
    last = next((s for s in reversed(earlier) if s.get("demos_sha256")), None)
    if last is None:
        if step:
            msg = (f"resuming at step {step} from a checkpoint that records no demonstrations fingerprint (written "
                   f"before mov3d recorded one): not compared with {demos_info['sha256'][:12]}…")
            log.warning(msg)
            return [msg]
        return []
    if last.get("demos_seeds_sha256") not in (None, seeds_digest(demos_info)):
        raise Mov3dError(f"--resume: steps {last['steps'][0]}–{last['steps'][1]} of this run were trained on other "
                         f"demonstration episodes (their seeds differ from {demos_info['path']}'s): pass the "
                         f"demonstrations it was trained on, --rebuild to start again, or --out for a new run")
    if last["demos_sha256"] != demos_info["sha256"]:
        msg = (f"resuming at step {step} on the same demonstration episodes in other bytes (sha256 "
               f"{last['demos_sha256'][:12]}… for steps {last['steps'][0]}–{last['steps'][1]}, "
               f"{demos_info['sha256'][:12]}… now; regenerated on another machine? metrics.json's sittings keep both)")
        log.warning(msg)
        return [msg]
    return []


@torch.no_grad()
def offline_metrics(model, samples: list[Sample], names: list[str]) -> dict:
    """On held-out samples: mean translation error (m) of the predicted next keyframe, gripper accuracy and, with
    a rotation head, the mean geodesic angle (degrees) between the predicted classes' centre rotation and the
    target orientation (the target itself, not its classes: the discretisation's own error counts); and
    ``by_keyframe``: the same per task (``names``, which ``Sample.task`` indexes) and keyframe index (which stage a
    policy misses: the tasks' keyframe stages in order, docs/simulators.md)."""
    model.eval()
    errs, acc, rot = [], [], []
    for i in range(len(samples)):
        bt = model.make_batch(samples, [i], None, None)
        a = model.decide(bt)[0]
        errs.append(float(np.linalg.norm(a.position - bt.target[0].numpy())))
        acc.append(float(a.gripper_open == bool(bt.gripper_open[0])))
        if model.cfg.predicts_rotation:
            rot.append(float(geodesic_deg(a.quaternion, bt.quaternion[0])))
    model.train()
    out = {"translation_error_m": float(np.mean(errs)), "gripper_accuracy": float(np.mean(acc)),
           "samples": len(samples)}
    if rot:
        out["rotation_error_deg"] = float(np.mean(rot))
    out["by_keyframe"] = by_keyframe(samples, names, errs, acc, rot)
    return out


def by_keyframe(samples: list[Sample], names: list[str], errs, acc, rot) -> list[dict]:
    """Per (task, keyframe index), in that order: samples, mean translation error (m), gripper accuracy and (with
    ``rot``) mean and median rotation error (deg): one dict per group. ``errs``, ``acc``, ``rot``: per sample."""
    groups: dict[tuple[str, int], list[int]] = {}
    for i, s in enumerate(samples):
        groups.setdefault((names[s.task], s.keyframe), []).append(i)
    rows = []
    for (task, k), idx in sorted(groups.items()):
        row = {"task": task, "keyframe": k, "samples": len(idx),
               "translation_error_m": float(np.mean([errs[i] for i in idx])),
               "gripper_accuracy": float(np.mean([acc[i] for i in idx]))}
        if rot:
            row["rotation_error_deg"] = float(np.mean([rot[i] for i in idx]))
            row["rotation_error_deg_median"] = float(np.median([rot[i] for i in idx]))
        rows.append(row)
    return rows

"""``mov3d train lerobot``: a LeRobot policy (ACT, Diffusion Policy, ...) trained by LeRobot's own trainer
(``lerobot-train``) on a LeRobotDataset, with what mov3d records of a run: its CPU seconds, its seed, its learning
curve (docs/results.md "Beside LeRobot's policies").

The trainer runs in LeRobot's interpreter (``mov3d.policy.lerobot.lerobot_python``: ``.venv-lerobot``), offline
(``HF_HUB_OFFLINE``), on the CPU, on one thread as mov3d's finetunes run (``OMP_NUM_THREADS=1``, ``MKL_NUM_THREADS=1``),
with LeRobot's defaults for the policy but ``pretrained_backbone_weights=null`` (ImageNet weights cannot download
here, and no policy of the comparison starts from pretrained weights) and ``num_workers=0``:

    lerobot-train --dataset.repo_id=local/NAME --dataset.root=DATASET --policy.type=TYPE --policy.device=cpu
                  --policy.pretrained_backbone_weights=null --policy.push_to_hub=false --steps=N --seed=S
                  --batch_size=B --save_freq=K --log_freq=L --wandb.enable=false --num_workers=0 --output_dir=RUN

A run whose ``RUN/checkpoints/last`` exists resumes (``--resume=true --config_path=...``): LeRobot restores the
optimiser, the scheduler, the RNG and the data order. Each sitting (a start or a resume) is one entry of
``RUN/mov3d-train.json``'s ``sittings`` — its steps, its CPU seconds (the trainer process's user + system time,
``resource.getrusage(RUSAGE_CHILDREN)``), wall seconds, the machine — and ``train_cpu_s`` is their sum: the run's
cost, steps redone after an interruption included. ``curve`` holds the training loss LeRobot logs every L steps.
After each sitting the optimiser states of all but the last checkpoint are removed (their weights stay).
"""

from __future__ import annotations

import json
import logging
import os
import re
import resource
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

from mov3d.errors import Mov3dError
from mov3d.store.atomic import atomic_write_bytes

log = logging.getLogger(__name__)

RECORD = "mov3d-train.json"
LOG_LINE = re.compile(r"step:(\d+)\s.*?\sloss:([0-9.eE+-]+)")
TQDM = re.compile(r"(\d+)/(\d+) \[")


@dataclass
class LeRobotTrainSummary:
    run: Path
    policy: str
    steps: int = 0
    start_step: int = 0
    train_cpu_s: float = 0.0
    curve: list = field(default_factory=list)

    def lines(self) -> list[str]:
        last = f"; loss {self.curve[-1][1]:.3f} at step {self.curve[-1][0]}" if self.curve else ""
        return [f"lerobot {self.policy}: steps {self.start_step} -> {self.steps}, {self.train_cpu_s:,.0f} CPU-s in all"
                f"{last}", f"policy: {self.run} (checkpoints/last/pretrained_model; record {self.run / RECORD})"]


def prune_training_states(run: Path) -> int:
    """Remove the optimiser states of every checkpoint but the last (a resume needs the last one only; the weights,
    ``pretrained_model``, stay for the learning curve): ACT's is 0.4 GB, Diffusion Policy's 2.2 GB. -> removed."""
    import shutil

    ckpts = Path(run) / "checkpoints"
    last = (ckpts / "last").resolve() if (ckpts / "last").exists() else None
    n = 0
    for d in sorted(ckpts.glob("[0-9]*")) if ckpts.exists() else []:
        if d.resolve() != last and (d / "training_state").exists():
            shutil.rmtree(d / "training_state")
            n += 1
    return n


def last_step(run: Path) -> int:
    p = Path(run) / "checkpoints" / "last" / "training_state" / "training_step.json"
    return int(json.loads(p.read_text())["step"]) if p.exists() else 0


def train_lerobot(dataset: Path, run: Path, policy: str, steps: int, seed: int = 0, batch_size: int = 8,
                  save_freq: int = 500, log_freq: int = 50, options: list[str] | None = None,
                  progress=None) -> LeRobotTrainSummary:
    """Train (or resume) the LeRobot policy ``policy`` on ``dataset`` into ``run`` (module docstring); ``options``:
    further ``--key=value`` arguments of lerobot-train (recorded)."""
    from mov3d.policy.lerobot import lerobot_python
    from mov3d.train.provenance import git_commit, machine

    dataset, run = Path(dataset).resolve(), Path(run)
    if not (dataset / "meta" / "info.json").exists():
        raise Mov3dError(f"--dataset {dataset}: not a LeRobotDataset (no meta/info.json)")
    trainer = Path(lerobot_python()).parent / "lerobot-train"
    record_path = run / RECORD
    record = json.loads(record_path.read_text()) if record_path.exists() else {}
    start = last_step(run)
    if record and (record.get("lerobot_policy") != policy or int(record.get("train_seed", -1)) != int(seed)):
        raise Mov3dError(f"{run} holds a {record.get('lerobot_policy')} run of seed {record.get('train_seed')}: "
                         f"pass another --out")
    if start:
        if start >= int(steps):
            return LeRobotTrainSummary(run, policy, start, start, float(record.get("train_cpu_s", 0)),
                                       record.get("curve", []))
        args = [str(trainer), "--resume=true",
                f"--config_path={run / 'checkpoints' / 'last' / 'pretrained_model' / 'train_config.json'}",
                f"--output_dir={run}", f"--steps={int(steps)}"]  # the schedule's length may grow: --steps rules
    else:
        if run.exists() and any(run.iterdir()):
            raise Mov3dError(f"{run} exists without a LeRobot checkpoint to resume: remove it or pass another --out")
        if run.exists():
            run.rmdir()
        args = [str(trainer), f"--dataset.repo_id=local/{dataset.name}", f"--dataset.root={dataset}",
                f"--policy.type={policy}", "--policy.device=cpu", "--policy.pretrained_backbone_weights=null",
                "--policy.push_to_hub=false", f"--steps={int(steps)}", f"--seed={int(seed)}",
                f"--batch_size={int(batch_size)}", f"--save_freq={int(save_freq)}", f"--log_freq={int(log_freq)}",
                "--wandb.enable=false", "--num_workers=0", f"--output_dir={run}", *(options or [])]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "OMP_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1", "TOKENIZERS_PARALLELISM": "false"}
    if progress is not None:
        progress.set_total(int(steps))
        progress.update(start)
    curve = [c for c in record.get("curve", []) if c[0] <= start]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall0, shown = time.perf_counter(), start
    log.info("lerobot-train: %s", " ".join(args))
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True, bufsize=1)
    tail: list[str] = []
    try:
        for line in proc.stdout:
            for part in line.replace("\r", "\n").splitlines():
                m = LOG_LINE.search(part)
                if m:
                    curve.append([int(m.group(1)), float(m.group(2))])
                t = TQDM.search(part)
                if t and progress is not None and int(t.group(1)) > shown:
                    progress.update(int(t.group(1)) - shown)
                    shown = int(t.group(1))
                if part.strip():
                    tail = (tail + [part])[-20:]
        code = proc.wait()
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait()
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        end = last_step(run)
        sittings = record.get("sittings", []) + [{"steps": [start, end], "cpu_s": round(cpu, 1),
                                                  "wall_s": round(time.perf_counter() - wall0, 1),
                                                  "machine": {k: v for k, v in machine().items() if k != "torch_threads"},
                                                  "git_commit": git_commit()}]  # the trainer's threads: 1 (above)
        doc = {"lerobot_policy": policy, "dataset": str(dataset), "train_seed": int(seed), "steps": end,
               "target_steps": int(steps), "batch_size": int(batch_size), "threads": 1,
               "pretrained_backbone_weights": None, "options": list(options or record.get("options", [])),
               "train_cpu_s": round(sum(s["cpu_s"] for s in sittings), 1), "sittings": sittings, "curve": curve}
        if run.exists():
            atomic_write_bytes(record_path, (json.dumps(doc, indent=1) + "\n").encode())
            prune_training_states(run)
    if code != 0:
        raise Mov3dError(f"lerobot-train exited with {code}: {' | '.join(tail[-3:])}")
    return LeRobotTrainSummary(run, policy, end, start, doc["train_cpu_s"], curve)

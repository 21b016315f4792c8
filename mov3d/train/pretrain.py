"""``mov3d train pretrain``: GeoLink on streamed shards — AdamW, warm-up + cosine, AMP, DDP, exact resume.

A run directory holds::

    RUN/run.json                        resolved recipe, package versions, git commit, world size
    RUN/checkpoints/last.safetensors    model, optimiser, step, world size, recipe (mov3d.train.checkpoint:
                                        tensors in safetensors, the rest JSON; atomic; nothing is pickled)
    RUN/checkpoints/rank-R-step-N.json  each rank's own masking generator and torch RNG (their bytes) and
                                        per-worker stream positions at step N (written before
                                        last.safetensors names step N)
    RUN/tb/                             TensorBoard scalars (every loss term, L_corr paper form
                                        ``train/corr_paper``, ``train/curvature``, ``train/alpha``, entailment
                                        cone angles, each term's share of the gradient on the encoder, lr,
                                        samples/s, validation terms and mean hyperbolic norms of CLS vs patches
                                        per source)
    RUN/recon/step-NNNNNNN.png          validation reconstructions: input | masked | intra | inter (anchor view)
    RUN/encoder.safetensors             the encoder, + encoder.json (config, preprocessing, provenance)

Resume (``--resume``) restores the model and optimiser and, on every rank, that rank's own masking
generator, torch RNG and, for the epoch in progress, how many samples each of its loader workers had taken
from its shuffle buffer; the stream is replayed up to there, so N steps + resume + N steps equals 2N steps in
one go (tested with 2 gloo ranks, past warm-up and across an epoch boundary). The learning-rate schedule's
length always comes from the recipe (``pretrain.max_steps``, else ``epochs``); ``--max-steps`` only stops
early, so a run stopped and resumed follows the same schedule (``mov3d.train.schedule``). A run that holds
mov3d's old checkpoint (``checkpoints/last.pt``, a torch pickle) is refused: start it again with ``--rebuild``.

DDP: run under ``torchrun --nproc-per-node N``; gloo on CPU, nccl on GPU. Every rank takes the same number of
steps per epoch (``data.steps_per_epoch``, counted after the source filter), and a stream that runs dry early
(corrupt samples) ends the epoch on every rank together, so an uneven split cannot hang.

Watched: the trainer warns (once each, and in the summary) when the curvature sits at a bound of
[c0/10, 10 c0] or alpha falls below a tenth of its initial value (a flat geometry).
"""

from __future__ import annotations

import datetime
import json
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from mov3d.errors import Mov3dError
from mov3d.train.provenance import git_commit, machine, versions
from mov3d.models.geolink import LOSS_TERMS, GeoLink, GeoLinkConfig
from mov3d.models.preprocess import denormalise, normalise
from mov3d.store.atomic import atomic_write_bytes
from mov3d.train.checkpoint import CHECKPOINT, read_checkpoint, write_checkpoint
from mov3d.train.data import MultiviewStream, ShardList, expand_urls, steps_per_epoch
from mov3d.train.schedule import lr_at

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------- config


def param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict]:
    """No weight decay on norms, biases, tokens, view embeddings, curvature and scale (MAE/MERU)."""
    no_decay_names = ("cls_token", "mask_token", "view_embed", "log_curv", "log_alpha")
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        (no_decay if p.ndim <= 1 or name.split(".")[-1] in no_decay_names else decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


@dataclass
class Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed(device: torch.device, timeout_s: int) -> Dist:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    import torch.distributed as dist

    backend = "nccl" if device.type == "cuda" else "gloo"
    dist.init_process_group(backend, timeout=datetime.timedelta(seconds=timeout_s))
    return Dist(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def pick_device(name: str, dist: Dist | None = None) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    return torch.device(name)


# ---------------------------------------------------------------------------------------------- data


def resolve_shards(shards: str, split: str, samples_per_shard: int) -> ShardList:
    """A folder written by ``mov3d render`` (uses its wids index), or a URL/brace pattern (``pipe:...``)."""
    p = Path(shards)
    if p.is_dir():
        return ShardList.from_dir(p, split)
    if "{" in shards or shards.startswith(("pipe:", "http://", "https://", "s3://", "gs://")) or ";" in shards:
        if samples_per_shard <= 0:
            raise Mov3dError("shard URLs carry no sample counts: set pretrain.samples_per_shard")
        urls = [u for u in expand_urls(shards) if (f"/{split}-" in u or u.startswith(f"{split}-") or split == "train")]
        return ShardList.from_urls(urls, samples_per_shard)
    raise Mov3dError(f"--shards {shards}: not a folder of shards or a shard URL pattern")


def make_loader(shards: ShardList, epoch: int, cfg: dict, dist: Dist, batch: int, img_size: int,
                skip: list[int] | None = None, rotate: int = 0) -> torch.utils.data.DataLoader:
    workers = int(cfg["loader_workers"])
    ds = MultiviewStream(shards, epoch, int(cfg["seed"]), dist.rank, dist.world, workers, batch, img_size,
                         int(cfg["shuffle_buffer"]), tuple(cfg["exclude_sources"]), skip, rotate)
    return torch.utils.data.DataLoader(ds, batch_size=None, num_workers=workers if workers > 1 else 0,
                                       persistent_workers=False)


# ---------------------------------------------------------------------------------------------- checkpoints


CHECKPOINT_KIND = "mov3d-geolink-checkpoint"


def rank_state_path(ckpt_dir: Path, rank: int, step: int) -> Path:
    return ckpt_dir / f"rank-{rank}-step-{step:07d}.json"


def save_checkpoint(run: Path, model, opt, step: int, dist: "Dist", rank_state: dict, recipe: dict) -> None:
    """Every rank writes its own state at ``step`` (JSON: ``rank_state``'s generator states as lists of bytes);
    after a barrier rank 0 writes ``last.safetensors`` naming ``step`` and removes the older rank states. A kill
    at any point leaves a ``last.safetensors`` whose rank states all exist."""
    ckpt_dir = run / CHECKPOINT.parent
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    doc = {"step": step, "world": dist.world, "generator": rank_state["generator"].tolist(),
           "torch_rng": rank_state["torch_rng"].tolist(), "consumed": rank_state["consumed"]}
    atomic_write_bytes(rank_state_path(ckpt_dir, dist.rank, step), json.dumps(doc).encode())
    _barrier(dist)
    if dist.main:
        write_checkpoint(run, model, opt, step, CHECKPOINT_KIND, {"world": dist.world, "recipe": recipe})
        for old in ckpt_dir.glob("rank-*-step-*.json"):
            if not old.name.endswith(f"-step-{step:07d}.json"):
                old.unlink(missing_ok=True)
    _barrier(dist)


def load_checkpoint(run: Path, model, opt, dist: "Dist") -> tuple[int, dict]:
    """-> (step, this rank's state: ``generator`` and ``torch_rng`` uint8 tensors, ``consumed`` {worker: n});
    refuses a checkpoint of another world size."""
    doc = read_checkpoint(run, model, opt, CHECKPOINT_KIND)
    step = int(doc["step"])
    if int(doc.get("world", 1)) != dist.world:
        raise Mov3dError(f"--resume: the checkpoint was written by {doc.get('world', 1)} rank(s), this run has "
                         f"{dist.world}; resume with the same number of processes")
    rank_file = rank_state_path(run / CHECKPOINT.parent, dist.rank, step)
    if not rank_file.exists():
        raise Mov3dError(f"--resume: {rank_file} is missing (the checkpoint at step {step} is incomplete)")
    mine = json.loads(rank_file.read_text())
    return step, {"generator": torch.tensor(mine["generator"], dtype=torch.uint8),
                  "torch_rng": torch.tensor(mine["torch_rng"], dtype=torch.uint8),
                  "consumed": {int(k): int(v) for k, v in mine["consumed"].items()}}


def _barrier(dist: "Dist") -> None:
    if dist.world > 1:
        import torch.distributed as tdist

        tdist.barrier()


def _all_have_batch(have: bool, dist: "Dist", device) -> bool:
    """True when every rank got a batch this step: a stream that ran dry ends the epoch on all ranks together."""
    if dist.world == 1:
        return have
    import torch.distributed as tdist

    flag = torch.tensor([1 if have else 0], device=device)
    tdist.all_reduce(flag, op=tdist.ReduceOp.MIN)
    return bool(flag.item())


# ---------------------------------------------------------------------------------------------- training


@dataclass
class PretrainSummary:
    steps: int = 0
    start_step: int = 0
    schedule_steps: int = 0  # the length of the lr schedule (from the recipe)
    losses: list = field(default_factory=list)  # (step, loss) of this run
    first_loss: float | None = None
    last_loss: float | None = None
    samples_per_s: float = 0.0
    corrupt: int = 0
    run_dir: str = ""
    encoder: str | None = None
    warnings: list = field(default_factory=list)  # what the trainer warned about (curvature at a bound, ...)

    def lines(self) -> list[str]:
        """What ``mov3d train pretrain`` prints at the end."""
        run = Path(self.run_dir)
        out = [f"pretrain: the run is complete ({self.steps} steps); nothing to do" if self.first_loss is None else
               f"pretrain: steps {self.start_step} -> {self.steps}; loss {self.first_loss:.4f} -> {self.last_loss:.4f}; "
               f"{self.samples_per_s:.1f} samples/s; {self.corrupt} corrupt samples skipped"]
        if self.steps < self.schedule_steps:
            out.append(f"pretrain: stopped at step {self.steps} of the schedule's {self.schedule_steps}; rerun to continue it")
        out += [f"warning: {w}" for w in self.warnings]
        return out + [f"run folder: {run}  (TensorBoard: tensorboard --logdir {run / 'tb'})", f"encoder: {self.encoder}"]


#: alpha below this fraction of its initial value is reported as collapsing (a flat geometry)
ALPHA_COLLAPSE = 0.1


class HyperbolicWatch:
    """Warn once when the curvature sits at a bound or alpha collapses (MERU: both tend to drift)."""

    def __init__(self, model: GeoLink, summary: PretrainSummary):
        self.model, self.summary, self.said = model, summary, set()
        self.alpha0 = model.cfg.embed_dim ** -0.5

    def check(self, step: int) -> None:
        m = self.model
        lo, hi = m.curv_bounds()
        c, a = float(m.curv.detach()), float(m.alpha.detach())
        if m.cfg.learn_curv and (c <= lo * 1.01 or c >= hi * 0.99):
            self._warn("curvature", f"step {step}: the curvature c = {c:.4g} sits at its bound "
                                    f"[{lo:.4g}, {hi:.4g}] (MERU's clamp); the geometry is pinned there")
        if a < ALPHA_COLLAPSE * self.alpha0:
            self._warn("alpha", f"step {step}: alpha = {a:.4g} fell below {ALPHA_COLLAPSE} x its initial "
                                f"{self.alpha0:.4g}: the lifted embeddings collapse towards the origin (flat geometry)")

    def _warn(self, key: str, msg: str) -> None:
        if key not in self.said:
            self.said.add(key)
            self.summary.warnings.append(msg)
            log.warning("pretrain: %s", msg)


def gradient_shares(model: GeoLink, out: dict) -> dict[str, float]:
    """Each weighted loss term's gradient norm on the encoder's blocks, as a share of their sum (a term whose
    share sits at 0 does not move the model). Costs one extra backward per term, so it runs every
    ``pretrain.grad_share_every`` steps, in single-process runs (under DDP the reducer owns the backward)."""
    params = [p for n, p in model.named_parameters() if n.startswith(("patch_embed", "blocks")) and p.requires_grad]
    norms = {}
    for k, w in model.loss_weights().items():
        if k in out and w > 0 and out[k].requires_grad:
            gs = torch.autograd.grad(w * out[k], params, retain_graph=True, allow_unused=True)
            norms[k] = float(torch.sqrt(sum((g.float() ** 2).sum() for g in gs if g is not None)))
    total = sum(norms.values()) or 1.0
    return {k: v / total for k, v in norms.items()}


def run_pretrain(shards: str, out: str | Path, recipe: dict, resume: bool = False, progress=None,
                 max_steps: int | None = None) -> PretrainSummary:
    """Pretrain GeoLink (or MAE*) as ``recipe`` says; see the module docstring for what ``out`` holds.

    ``max_steps`` stops the run early (at that global step); the schedule's length stays the recipe's.
    """
    cfg = recipe["pretrain"]
    run = Path(out)
    device = pick_device(cfg["device"])
    dist = init_distributed(device, int(cfg["dist_timeout_s"]))
    if device.type == "cuda":
        device = torch.device("cuda", dist.local_rank)
        torch.cuda.set_device(device)
    seed = int(cfg["seed"])
    batch = int(cfg["batch_size"])
    exclude = tuple(cfg["exclude_sources"])
    train = resolve_shards(shards, "train", int(cfg["samples_per_shard"]))
    has_val = Path(shards).is_dir() and (Path(shards) / "val.wids.json").exists()
    val = ShardList.from_dir(shards, "val") if has_val else None
    workers = max(1, int(cfg["loader_workers"]))
    epochs = int(cfg["epochs"])
    spe = [steps_per_epoch(train, e, seed, dist.world, workers, batch, exclude) for e in range(epochs)]
    total = int(cfg["max_steps"] or sum(spe))  # the schedule's length: the recipe's, never --max-steps
    stop = min(total, int(max_steps)) if max_steps is not None else total
    warmup = int(cfg["warmup_steps"] or round(float(cfg["warmup_epochs"]) * spe[0]))

    torch.manual_seed(seed)
    mcfg = GeoLinkConfig.from_recipe(recipe)
    model = GeoLink(mcfg).to(device)
    opt = torch.optim.AdamW(param_groups(model, float(cfg["weight_decay"])), lr=float(cfg["lr"]),
                            betas=tuple(cfg["betas"]))
    gen = torch.Generator().manual_seed(seed * 1000 + dist.rank)  # masking + anchors (CPU: same on any device)
    step, consumed = 0, {}
    if resume:
        step, mine = load_checkpoint(run, model, opt, dist)
        gen.set_state(mine["generator"])
        torch.set_rng_state(mine["torch_rng"])
        consumed = mine["consumed"]
    ddp_model = model
    if dist.world > 1:
        ddp_model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None,
            find_unused_parameters=True)  # ablations (zero weights, MAE*) leave parts of the graph unused
    amp = cfg["amp"] == "bf16" and (device.type == "cuda" or cfg["amp_on_cpu"])

    commit = git_commit()  # the code this sitting runs: HEAD can move while it trains
    writer = None
    if dist.main:
        run.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(run / "run.json", json.dumps({"recipe": recipe, "versions": versions(), "git_commit": commit, "machine": machine(),
                                                         "world_size": dist.world, "device": str(device),
                                                         "steps": total, "steps_per_epoch": spe[:3]},
                                                        indent=2, sort_keys=True, default=str).encode())
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(run / "tb"), purge_step=step if resume else None)
    summary = PretrainSummary(start_step=step, run_dir=str(run), schedule_steps=total)
    watch = HyperbolicWatch(model, summary) if mcfg.hyperbolic else None
    if progress is not None:
        progress.set_total(stop)
        progress.update(step)

    # position in the epoch schedule
    def locate(s: int) -> tuple[int, int]:
        e = 0
        while e < len(spe) - 1 and s >= spe[e]:
            s -= spe[e]
            e += 1
        return e, s

    t_log, n_log = time.perf_counter(), 0
    log_every, share_every = int(cfg["log_every"]), int(cfg["grad_share_every"])
    ddp_model.train()
    while step < stop:
        epoch, in_epoch = locate(step)
        skip = [int(consumed.get(w, 0)) for w in range(workers)] if in_epoch else None
        # torch's DataLoader takes batches round-robin from its workers starting at worker 0: rotate which
        # stream each worker serves so a resumed epoch continues with the stream that was next
        loader = make_loader(train, epoch, cfg, dist, batch, mcfg.img_size, skip, rotate=in_epoch % workers)
        epoch_end = step + (spe[epoch] - in_epoch if epoch < len(spe) else stop - step)
        it = iter(loader)
        while step < min(epoch_end, stop):
            b = next(it, None)
            if not _all_have_batch(b is not None, dist, device):
                log.warning("pretrain: a loader stream ran dry at step %d of epoch %d (corrupt or filtered samples); "
                            "the epoch ends on every rank", step, epoch)
                step = epoch_end  # the schedule's epoch boundaries stay where steps_per_epoch put them
                break
            consumed[b["worker"]] = b["consumed"]
            summary.corrupt = max(summary.corrupt, b["corrupt"])
            imgs = normalise(b["imgs"].to(device, non_blocking=True))
            for g in opt.param_groups:
                g["lr"] = lr_at(step, total, warmup, float(cfg["lr"]), float(cfg["min_lr"]))
            with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=amp):
                out = ddp_model(imgs, b["views"], generator=gen)
            loss = out["loss"]
            if not torch.isfinite(loss):
                raise Mov3dError(f"loss is {loss.item()} at step {step}: lower pretrain.lr or check the data")
            logging_step = writer is not None and ((step + 1) % log_every == 0 or step + 1 == stop)
            shares = (gradient_shares(model, out) if writer is not None and dist.world == 1 and share_every > 0
                      and (step + 1) % share_every == 0 else {})
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg["clip_grad"] > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), float(cfg["clip_grad"]))
            opt.step()
            step += 1
            n_log += imgs.shape[0] * dist.world
            lv = float(loss.detach())
            summary.losses.append((step, lv))
            summary.first_loss = lv if summary.first_loss is None else summary.first_loss
            summary.last_loss = lv
            if progress is not None:
                progress.update(1)
                progress.set_postfix_str(f"loss={lv:.4f}")
            for k, v in shares.items():
                writer.add_scalar(f"train/grad_share/{k}", v, step)
            if logging_step:
                dt = time.perf_counter() - t_log
                rate = n_log / max(dt, 1e-9)
                _log_scalars(writer, "train", out, step)
                writer.add_scalar("train/lr", opt.param_groups[0]["lr"], step)
                writer.add_scalar("train/samples_per_s", rate, step)
                if mcfg.hyperbolic:
                    writer.add_scalar("train/curvature", float(model.curv.detach()), step)
                    writer.add_scalar("train/alpha", float(model.alpha.detach()), step)
                    watch.check(step)
                summary.samples_per_s = rate
                t_log, n_log = time.perf_counter(), 0
            if dist.main and val is not None and (step % int(cfg["val_every"]) == 0 or step == stop):
                validate(model, val, cfg, mcfg, device, writer, run, step)
            # pretrain.encoder_every: an encoder snapshot (mov3d probe's curve), written before the checkpoint of the
            # same step, so a run killed between the two redoes that step on resume and writes the snapshot again
            if dist.main and int(cfg["encoder_every"]) > 0 and (step % int(cfg["encoder_every"]) == 0 or step == stop):
                from mov3d.models.io import save_encoder

                save_encoder(model, run / "encoders" / f"step-{step:07d}.safetensors",
                             {"recipe": recipe, "git_commit": commit, "trained_steps": step})
            if step % int(cfg["ckpt_every"]) == 0 or step == stop:
                save_checkpoint(run, model, opt, step, dist,
                                {"generator": gen.get_state(), "torch_rng": torch.get_rng_state(),
                                 "consumed": consumed if locate(step)[0] == epoch else {}}, recipe)
        del it, loader
        if locate(step)[0] != epoch:
            consumed = {}
    summary.steps = step
    if dist.main:
        from mov3d.models.io import save_encoder

        summary.encoder = str(save_encoder(model, run / "encoder.safetensors",
                                           {"recipe": recipe, "git_commit": commit, "versions": versions(),
                                            "trained_steps": step}))
        writer.close()
    if dist.world > 1:
        import torch.distributed as tdist

        _barrier(dist)
        tdist.destroy_process_group()
    return summary


LOGGED = (*LOSS_TERMS, "loss", "corr_paper", "etl_aperture", "etl_patch_angle", "etl_mask_angle")


def _log_scalars(writer, prefix: str, out: dict, step: int) -> None:
    for k in LOGGED:
        if k in out:
            writer.add_scalar(f"{prefix}/{k}", float(torch.as_tensor(out[k]).detach()), step)


@torch.no_grad()
def validate(model: GeoLink, val: ShardList, cfg: dict, mcfg: GeoLinkConfig, device, writer, run: Path, step: int) -> dict:
    """Loss terms, paper-form L_corr and mean hyperbolic norms per source on the validation split (fixed masks)."""
    model.eval()
    gen = torch.Generator().manual_seed(12345)
    sums: dict[str, float] = {}
    norms: dict[str, list] = {}
    n = 0
    batch = min(int(cfg["batch_size"]), max(1, sum(val.samples)))
    ds = MultiviewStream(val, 0, 0, 0, 1, 1, batch, mcfg.img_size, 1, tuple(cfg["exclude_sources"]))
    first = None
    for i, b in enumerate(ds):
        if i >= int(cfg["val_batches"]):
            break
        imgs = normalise(b["imgs"].to(device))
        out = model(imgs, b["views"], generator=gen, anchor=0)
        for k in LOGGED:
            if k in out:
                sums[k] = sums.get(k, 0.0) + float(out[k])
        if mcfg.hyperbolic:
            v = imgs.shape[1]
            for j, src in enumerate(b["sources"]):
                nc = out["norm_cls"].reshape(-1, v)[j].mean().item()
                npch = out["norm_patch"].reshape(-1, v)[j].mean().item()
                norms.setdefault(src, []).append((nc, npch))
        n += 1
        if first is None:
            first = (imgs, out)
    model.train()
    if n == 0:
        return {}
    res = {k: v / n for k, v in sums.items()}
    if writer is not None:
        for k, v in res.items():
            writer.add_scalar(f"val/{k}", v, step)
        for src, vals in norms.items():
            a = np.asarray(vals)
            writer.add_scalar(f"val/norm_cls/{src}", float(a[:, 0].mean()), step)
            writer.add_scalar(f"val/norm_patch/{src}", float(a[:, 1].mean()), step)
    if first is not None:
        save_reconstructions(model, *first, run / "recon" / f"step-{step:07d}.png")
    return res


def save_reconstructions(model: GeoLink, imgs: torch.Tensor, out: dict, path: Path, rows: int = 4) -> None:
    """input | masked | intra | inter for the anchor view of up to ``rows`` samples."""
    from PIL import Image

    b, v = imgs.shape[:2]
    a = int(out.get("anchor", 0))
    x = imgs[:, a]  # [B, 3, H, W]
    mask = out["mask"].reshape(b, v, -1)[:, a]  # [B, L]
    p = model.cfg.patch_size
    g = model.grid
    m_img = mask.reshape(b, g, g).repeat_interleave(p, 1).repeat_interleave(p, 2).unsqueeze(1)  # [B, 1, H, W]
    cols = [denormalise(x), denormalise(x) * (1 - m_img)]
    for key in ("pred_intra", "pred_inter"):
        if key in out:
            pred = out[key].reshape(b, v, *out[key].shape[1:])[:, a] if key == "pred_intra" else out[key]
            if model.cfg.norm_pix_loss:  # show the visible pixels with the normalised prediction's structure
                pred = pred.clone()
            rec = model.unpatchify(pred.float())
            cols.append(denormalise(rec) * m_img + denormalise(x) * (1 - m_img))
    grid = torch.cat([torch.cat(list(c[:rows]), dim=1) for c in cols], dim=2)  # [3, rows*H, ncols*W]
    arr = (grid.permute(1, 2, 0).cpu().numpy() * 255).round().astype(np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(arr).save(path)

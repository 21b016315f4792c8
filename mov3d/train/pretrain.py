"""``mov3d train pretrain``: GeoLink on streamed shards — AdamW, warm-up + cosine, AMP, DDP, exact resume.

A run directory holds::

    RUN/run.json                 resolved recipe, package versions, git commit, world size
    RUN/checkpoints/last.pt      model, optimiser, step, RNG states, per-worker stream positions (atomic)
    RUN/tb/                      TensorBoard scalars (every loss term, L_corr paper form, c, alpha, lr, samples/s,
                                 validation terms and mean hyperbolic norms of CLS vs patches per source)
    RUN/recon/step-NNNNNNN.png   validation reconstructions: input | masked | intra | inter (anchor view)
    RUN/encoder.safetensors      the encoder, + encoder.json (config, preprocessing, provenance)

Resume (``--resume``) restores the model, optimiser, masking generator, torch RNG and, for the epoch in
progress, how many samples each loader worker had taken from its shuffle buffer; the stream is replayed up
to there, so N steps + resume + N steps equals 2N steps in one go.

DDP: run under ``torchrun --nproc-per-node N``; gloo on CPU, nccl on GPU. Every rank takes the same number of
steps per epoch (``data.steps_per_epoch``), so an uneven split cannot hang.
"""

from __future__ import annotations

import datetime
import json
import logging
import math
import os
import platform
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from mov3d.errors import Mov3dError
from mov3d.models.geolink import LOSS_TERMS, GeoLink, GeoLinkConfig
from mov3d.models.preprocess import denormalise, normalise
from mov3d.store.atomic import atomic_write_bytes
from mov3d.train.data import MultiviewStream, ShardList, expand_urls, steps_per_epoch

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------- config


def model_config(recipe: dict) -> GeoLinkConfig:
    m, w = recipe["model"], recipe["loss"]
    return GeoLinkConfig(
        img_size=m["img_size"], patch_size=m["patch_size"], embed_dim=m["embed_dim"], depth=m["depth"],
        num_heads=m["num_heads"], mlp_ratio=m["mlp_ratio"], decoder_dim=m["decoder_dim"],
        decoder_depth=m["decoder_depth"], decoder_heads=m["decoder_heads"], cross_depth=m["cross_depth"],
        mask_ratio=m["mask_ratio"], views=tuple(m["views"]), hyperbolic=m["hyperbolic"], curv_init=m["curv_init"],
        learn_curv=m["learn_curv"], topk=m["topk"], corr_tau=m["corr_tau"],
        corr_soft_euclidean=m["corr_soft_euclidean"], min_radius=m["min_radius"], norm_pix_loss=m["norm_pix_loss"],
        w_corr=w["corr"], w_etl_patch=w["etl_patch"], w_etl_mask=w["etl_mask"], w_intra=w["intra"], w_inter=w["inter"])


def param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict]:
    """No weight decay on norms, biases, tokens, view embeddings, curvature and scale (MAE/MERU)."""
    no_decay_names = ("cls_token", "mask_token", "view_embed", "log_curv", "log_alpha")
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        (no_decay if p.ndim <= 1 or name.split(".")[-1] in no_decay_names else decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


def lr_at(step: int, total: int, warmup: int, base: float, minimum: float) -> float:
    """Linear warm-up to ``base`` over ``warmup`` steps, then half-cosine down to ``minimum`` at ``total``."""
    if step < warmup:
        return base * (step + 1) / warmup
    t = (step - warmup) / max(1, total - warmup)
    return minimum + (base - minimum) * 0.5 * (1.0 + math.cos(math.pi * min(1.0, t)))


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


def git_commit() -> str | None:
    try:
        here = Path(__file__).resolve().parent
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                              timeout=5).stdout.strip() or None
    except Exception:
        return None


def versions() -> dict:
    import webdataset

    import mov3d

    return {"mov3d": mov3d.__version__, "torch": torch.__version__, "numpy": np.__version__,
            "webdataset": getattr(webdataset, "__version__", "?"), "python": platform.python_version()}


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


def save_checkpoint(path: Path, model, opt, state: dict) -> None:
    import io

    buf = io.BytesIO()
    torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), **state}, buf)
    atomic_write_bytes(path, buf.getvalue())


# ---------------------------------------------------------------------------------------------- training


@dataclass
class PretrainSummary:
    steps: int = 0
    start_step: int = 0
    losses: list = field(default_factory=list)  # (step, loss) of this run
    first_loss: float | None = None
    last_loss: float | None = None
    samples_per_s: float = 0.0
    corrupt: int = 0
    run_dir: str = ""
    encoder: str | None = None


def run_pretrain(shards: str, out: str | Path, recipe: dict, resume: bool = False, progress=None,
                 max_steps: int | None = None) -> PretrainSummary:
    """Pretrain GeoLink (or MAE*) as ``recipe`` says; see the module docstring for what ``out`` holds."""
    cfg = recipe["pretrain"]
    run = Path(out)
    device = pick_device(cfg["device"])
    dist = init_distributed(device, int(cfg["dist_timeout_s"]))
    if device.type == "cuda":
        device = torch.device("cuda", dist.local_rank)
        torch.cuda.set_device(device)
    seed = int(cfg["seed"])
    batch = int(cfg["batch_size"])
    train = resolve_shards(shards, "train", int(cfg["samples_per_shard"]))
    has_val = Path(shards).is_dir() and (Path(shards) / "val.wids.json").exists()
    val = ShardList.from_dir(shards, "val") if has_val else None
    workers = max(1, int(cfg["loader_workers"]))
    epochs = int(cfg["epochs"])
    spe = [steps_per_epoch(train, e, seed, dist.world, workers, batch) for e in range(epochs)]
    total = int(max_steps if max_steps is not None else (cfg["max_steps"] or sum(spe)))
    warmup = int(cfg["warmup_steps"] or round(float(cfg["warmup_epochs"]) * spe[0]))

    torch.manual_seed(seed)
    mcfg = model_config(recipe)
    model = GeoLink(mcfg).to(device)
    opt = torch.optim.AdamW(param_groups(model, float(cfg["weight_decay"])), lr=float(cfg["lr"]),
                            betas=tuple(cfg["betas"]))
    gen = torch.Generator().manual_seed(seed * 1000 + dist.rank)  # masking + anchors (CPU: same on any device)
    step, consumed = 0, {}
    ckpt = run / "checkpoints" / "last.pt"
    if resume:
        if not ckpt.exists():
            raise Mov3dError(f"--resume: no checkpoint at {ckpt}")
        st = torch.load(ckpt, map_location=device, weights_only=False)
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["optimizer"])
        step = int(st["step"])
        gen.set_state(st["generator"])
        torch.set_rng_state(st["torch_rng"])
        consumed = {int(k): v for k, v in st["consumed"].items()}
    ddp_model = model
    if dist.world > 1:
        ddp_model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None,
            find_unused_parameters=True)  # ablations (zero weights, MAE*) leave parts of the graph unused
    amp = cfg["amp"] == "bf16" and (device.type == "cuda" or cfg["amp_on_cpu"])

    writer = None
    if dist.main:
        run.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(run / "run.json", json.dumps({"recipe": recipe, "versions": versions(), "git_commit": git_commit(),
                                                         "world_size": dist.world, "device": str(device),
                                                         "steps": total, "steps_per_epoch": spe[:3]},
                                                        indent=2, sort_keys=True, default=str).encode())
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(run / "tb"), purge_step=step if resume else None)
    summary = PretrainSummary(start_step=step, run_dir=str(run))
    if progress is not None:
        progress.set_total(total)
        progress.update(step)

    # position in the epoch schedule
    def locate(s: int) -> tuple[int, int]:
        e = 0
        while e < len(spe) - 1 and s >= spe[e]:
            s -= spe[e]
            e += 1
        return e, s

    t_log, n_log = time.perf_counter(), 0
    ddp_model.train()
    while step < total:
        epoch, in_epoch = locate(step)
        skip = [int(consumed.get(w, 0)) for w in range(workers)] if in_epoch else None
        # torch's DataLoader takes batches round-robin from its workers starting at worker 0: rotate which
        # stream each worker serves so a resumed epoch continues with the stream that was next
        loader = make_loader(train, epoch, cfg, dist, batch, mcfg.img_size, skip, rotate=in_epoch % workers)
        epoch_steps = min(spe[epoch] - in_epoch, total - step) if epoch < len(spe) else total - step
        it = iter(loader)
        for _ in range(epoch_steps):
            b = next(it)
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
            if writer is not None and (step % int(cfg["log_every"]) == 0 or step == total):
                dt = time.perf_counter() - t_log
                _log_scalars(writer, "train", out, step)
                writer.add_scalar("train/lr", opt.param_groups[0]["lr"], step)
                writer.add_scalar("train/samples_per_s", n_log / max(dt, 1e-9), step)
                if mcfg.hyperbolic:
                    writer.add_scalar("train/curvature", float(model.curv.detach()), step)
                    writer.add_scalar("train/alpha", float(model.alpha.detach()), step)
                summary.samples_per_s = n_log / max(dt, 1e-9)
                t_log, n_log = time.perf_counter(), 0
            if dist.main and val is not None and (step % int(cfg["val_every"]) == 0 or step == total):
                validate(model, val, cfg, mcfg, device, writer, run, step)
            if step % int(cfg["ckpt_every"]) == 0 or step == total:
                if dist.main:
                    save_checkpoint(ckpt, model, opt, {"step": step, "generator": gen.get_state(),
                                                       "torch_rng": torch.get_rng_state(),
                                                       "consumed": consumed if locate(step)[0] == epoch else {},
                                                       "recipe": recipe})
        del it, loader
        if locate(step)[0] != epoch:
            consumed = {}
    summary.steps = step
    if dist.main:
        from mov3d.models.io import save_encoder

        summary.encoder = str(save_encoder(model, run / "encoder.safetensors",
                                           {"recipe": recipe, "git_commit": git_commit(), "versions": versions(),
                                            "trained_steps": step}))
        writer.close()
    if dist.world > 1:
        import torch.distributed as tdist

        tdist.barrier()
        tdist.destroy_process_group()
    return summary


def _log_scalars(writer, prefix: str, out: dict, step: int) -> None:
    for k in (*LOSS_TERMS, "loss", "corr_paper"):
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
        for k in (*LOSS_TERMS, "loss", "corr_paper"):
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

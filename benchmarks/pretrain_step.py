"""Pretraining cost: GeoLink (all losses) vs plain MAE (hyperbolic off, L_corr/L_etl off), same model size,
same batch, same run; and loader throughput from real shards.

1. Step time (forward + backward + AdamW step), median over ``--steps`` after warm-up, of ``--repeats``
   interleaved rounds, for
   - GeoLink: hyperbolic lift, L_corr (soft full-row ranks), both entailment terms, L_intra, L_inter;
   - GeoLink without L_corr (``w_corr = 0``): L_corr's share of the step is 1 - this / GeoLink;
   - plain MAE: the same network with ``hyperbolic=False`` (MAE*: no lift, no hyperbolic terms), L_intra + L_inter;
   printed in ms with the ratio GeoLink / MAE (goal <= 1.10x), the median of the per-round ratios.
   Default: a reduced size that runs in about a minute on a CPU (width 192, 4 blocks, batch 8, 224 px, 5 views);
   ``--paper`` uses the paper's size (width 768, 8 blocks, decoder 512x2, batch 64) — for a GPU.
2. Loader: samples/s of the streaming loader (tar read + 5 RGB PNGs decoded with cv2 to uint8 tensors) per
   worker process, from the shards in ``--shards`` (default: a demo build made on the fly).

Usage: python benchmarks/pretrain_step.py [--paper] [--steps 5] [--repeats 3] [--batch N] [--device cpu|cuda] [--shards DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from mov3d.models import GeoLink, GeoLinkConfig

VIEWS = ("top", "front", "back", "left", "right")


def step_times(cfgs: list[GeoLinkConfig], batch: int, steps: int, device: str, amp: bool) -> list[float]:
    """Median ms per training step of each config; steps alternate between the models so that machine noise
    (other load, frequency changes) hits both alike."""
    models, opts = [], []
    for cfg in cfgs:
        torch.manual_seed(0)
        models.append(GeoLink(cfg).to(device))
        opts.append(torch.optim.AdamW(models[-1].parameters(), lr=1e-4))
    x = torch.randn(batch, len(VIEWS), 3, cfgs[0].img_size, cfgs[0].img_size, device=device)
    times: list[list[float]] = [[] for _ in cfgs]
    for i in range(steps + 2):
        for k, (model, opt) in enumerate(zip(models, opts)):
            g = torch.Generator().manual_seed(i)
            if device == "cuda":
                torch.cuda.synchronize()
            t = time.perf_counter()
            with torch.autocast(device_type=device, dtype=torch.bfloat16, enabled=amp):
                out = model(x, VIEWS, generator=g, anchor=0)
            opt.zero_grad(set_to_none=True)
            out["loss"].backward()
            opt.step()
            if device == "cuda":
                torch.cuda.synchronize()
            if i >= 2:  # warm-up
                times[k].append(time.perf_counter() - t)
    return [1000 * float(np.median(t)) for t in times]


def loader_throughput(shards: Path, seconds: float = 8.0) -> tuple[float, int]:
    from mov3d.train.data import MultiviewStream, ShardList

    train = ShardList.from_dir(shards, "train")
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for b in MultiviewStream(train, n, 0, 0, 1, 1, 1, 224, 1):
            n += 1
            if time.perf_counter() - t0 > seconds:
                break
    return n / (time.perf_counter() - t0), n


def demo_shards(tmp: Path) -> Path:
    from mov3d.config import load_recipe
    from mov3d.ingest.procedural import ingest_procedural
    from mov3d.render.stage import RenderSpec, run_render
    from mov3d.store import WorkDir

    work = WorkDir(tmp / "work")
    ingest_procedural(work, load_recipe("demo"), n=8)
    run_render(work, RenderSpec(), n_val=1, shard_size=16)
    return work.shards


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--paper", action="store_true")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batch", type=int, default=None)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--shards", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(torch.get_num_threads())
    if args.paper:
        size = dict()
        batch = args.batch or 64
    else:
        size = dict(embed_dim=192, depth=4, num_heads=4, decoder_dim=128, decoder_depth=2, decoder_heads=4,
                    inter_decoder_dim=128, inter_decoder_heads=4, cross_depth=2)
        batch = args.batch or 8
    amp = args.device == "cuda"
    geo = GeoLinkConfig(**size)
    nocorr = GeoLinkConfig(**size, w_corr=0.0)
    mae = GeoLinkConfig(**size, hyperbolic=False)
    print(f"1. step time, {'paper' if args.paper else 'reduced'} size {size or '(768 x 8, decoders 512 x 2)'}, "
          f"batch {batch} x 5 views x 224 px, device {args.device}{' bf16' if amp else ''}, "
          f"{args.repeats} rounds x median of {args.steps}")
    rounds = np.array([step_times([mae, nocorr, geo], batch, args.steps, args.device, amp) for _ in range(args.repeats)])
    t_mae, t_nocorr, t_geo = np.median(rounds, axis=0)
    ratio = float(np.median(rounds[:, 2] / rounds[:, 0]))
    share = float(np.median(1.0 - rounds[:, 1] / rounds[:, 2]))
    print(f"   plain MAE (MAE*, intra + inter)   {t_mae:8.1f} ms/step")
    print(f"   GeoLink without L_corr            {t_nocorr:8.1f} ms/step")
    print(f"   GeoLink (all losses)              {t_geo:8.1f} ms/step")
    print(f"   ratio GeoLink / MAE               {ratio:.2f}x  (goal <= 1.10x; per round: "
          f"{', '.join(f'{r:.2f}' for r in rounds[:, 2] / rounds[:, 0])})")
    print(f"   L_corr's share of the GeoLink step {100 * share:.1f} %")
    with tempfile.TemporaryDirectory() as tmp:
        shards = args.shards or demo_shards(Path(tmp))
        rate, n = loader_throughput(shards)
        print(f"2. loader, one worker process: {rate:.1f} samples/s ({n} samples of 5 RGB views decoded, {shards})")


if __name__ == "__main__":
    main()

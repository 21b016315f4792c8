"""`mov3d train pretrain`: the streaming loader, overfitting, exact resume, ablations, DDP, the encoder product."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from mov3d.config import load_recipe
from mov3d.models import geolink_tiny, load_encoder
from mov3d.models.preprocess import normalise
from mov3d.train.data import MultiviewStream, ShardList, epoch_shards, steps_per_epoch
from mov3d.train.pretrain import run_pretrain

ROOT = Path(__file__).resolve().parents[1]


def _tiny(overrides=()):
    return load_recipe("pretrain_tiny", ["pretrain.loader_workers=1", "pretrain.device='cpu'", *overrides])


def test_shards_are_dealt_to_ranks_and_workers_exactly_once():
    sl = ShardList(tuple(f"s{i}" for i in range(10)), (5,) * 10)
    for world, workers in ((1, 1), (2, 2), (3, 1)):
        dealt = [i for r in range(world) for ws in epoch_shards(sl, 3, 0, r, world, workers) for i in ws]
        assert sorted(dealt) == list(range(10))
    assert epoch_shards(sl, 0, 0, 0, 1, 1) != epoch_shards(sl, 1, 0, 0, 1, 1)  # reshuffled per epoch
    assert steps_per_epoch(sl, 0, 0, 2, 2, 4) >= 1
    with pytest.raises(Exception, match="too few"):
        steps_per_epoch(ShardList(("a",), (3,)), 0, 0, 2, 1, 4)


def test_loader_decodes_views_from_metadata_and_filters_sources(demo_shards):
    train = ShardList.from_dir(demo_shards.shards, "train")
    batches = list(MultiviewStream(train, 0, 0, 0, 1, 1, 2, 112, 16))
    assert batches and batches[0]["imgs"].shape == (2, 5, 3, 112, 112) and batches[0]["imgs"].dtype == torch.uint8
    assert batches[0]["views"] == ("top", "front", "back", "left", "right")
    seen = {s for b in batches for s in b["sources"]}
    assert {"scannet", "toscene", "objaverse"} <= seen
    filtered = list(MultiviewStream(train, 0, 0, 0, 1, 1, 1, 112, 16, exclude_sources=("scannet",)))
    assert filtered and all(b["sources"] != ["scannet"] for b in filtered)
    assert filtered[-1]["filtered"] == sum(1 for b in batches for s in b["sources"] if s == "scannet")


def test_corrupt_samples_are_counted_and_skipped(demo_shards, tmp_path):
    import tarfile

    from mov3d.shards.writer import TarShardWriter

    src = sorted(demo_shards.shards.glob("train-*.tar"))[0]
    with tarfile.open(src) as tf:
        members = [(m.name, tf.extractfile(m).read()) for m in tf.getmembers()]
    w = TarShardWriter(tmp_path / "train-000000.tar")
    for i, (name, data) in enumerate(members):
        w.add(name, data[:20] if name.endswith(".front.png") and i < 30 else data)  # break the first 2-3 samples
    w.close()
    n_samples = len(members) // 11
    sl = ShardList((str(tmp_path / "train-000000.tar"),), (n_samples,))
    out = list(MultiviewStream(sl, 0, 0, 0, 1, 1, 1, 112, 1))
    broken = sum(1 for i, (name, _) in enumerate(members) if name.endswith(".front.png") and i < 30)
    assert len(out) == n_samples - broken and out[-1]["corrupt"] == broken


def test_tiny_model_overfits_16_demo_samples(demo_shards):
    train = ShardList.from_dir(demo_shards.shards, "train")
    batch = next(iter(MultiviewStream(train, 0, 0, 0, 1, 1, 16, 64, 1)))
    imgs = normalise(batch["imgs"])
    torch.manual_seed(0)
    m = geolink_tiny(img_size=64, embed_dim=64, num_heads=4, decoder_dim=64)
    opt = torch.optim.AdamW(m.parameters(), lr=2e-3)
    first = None
    for step in range(150):
        out = m(imgs, batch["views"], generator=torch.Generator().manual_seed(0))  # same masks every step
        first = float(out["intra"]) if first is None else first
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
    assert float(out["intra"]) <= 0.3 * first, (first, float(out["intra"]))


def test_resume_is_exact(demo_shards, tmp_path):
    recipe = _tiny(["pretrain.batch_size=4", "pretrain.shuffle_buffer=8", "pretrain.val_every=1000",
                    "pretrain.ckpt_every=1000", "pretrain.log_every=1"])
    n = 2
    whole = run_pretrain(str(demo_shards.shards), tmp_path / "a", recipe, max_steps=2 * n)
    run_pretrain(str(demo_shards.shards), tmp_path / "b", recipe, max_steps=n)
    resumed = run_pretrain(str(demo_shards.shards), tmp_path / "b", recipe, resume=True, max_steps=2 * n)
    assert resumed.start_step == n
    la, lb = dict(whole.losses), dict(resumed.losses)
    for s in range(n + 1, 2 * n + 1):
        assert abs(la[s] - lb[s]) < 1e-6, (s, la[s], lb[s])
    a = torch.load(tmp_path / "a" / "checkpoints" / "last.pt", weights_only=False)["model"]
    b = torch.load(tmp_path / "b" / "checkpoints" / "last.pt", weights_only=False)["model"]
    for k in a:
        assert torch.allclose(a[k], b[k], atol=1e-6), k


def test_cli_pretrain_writes_run_and_loss_falls(demo_shards, tmp_path):
    from typer.testing import CliRunner

    from mov3d.cli import cli

    run = tmp_path / "run"
    r = CliRunner().invoke(cli, ["train", "pretrain", "--work", str(demo_shards.root), "--config", "pretrain_tiny",
                                 "--out", str(run), "--max-steps", "40", "--set", "pretrain.val_every=20",
                                 "--set", "pretrain.ckpt_every=20", "--set", "pretrain.loader_workers=1"])
    assert r.exit_code == 0, r.output
    assert (run / "checkpoints" / "last.pt").exists()
    assert list((run / "tb").glob("events.out.tfevents.*"))
    assert sorted(p.name for p in (run / "recon").glob("*.png")) == ["step-0000020.png", "step-0000040.png"]
    meta = json.loads((run / "encoder.json").read_text())
    assert meta["preprocessing"]["image_size"] == 112 and meta["config"]["hyperbolic"] is True
    assert meta["schema_version"] == 1 and "recipe" in meta
    info = json.loads((run / "run.json").read_text())
    assert info["versions"]["torch"] == torch.__version__
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(run / "tb"))
    ea.Reload()
    tags = set(ea.Tags()["scalars"])
    for t in ("train/corr", "train/etl_patch", "train/etl_mask", "train/intra", "train/inter", "train/corr_paper",
              "train/curvature", "train/alpha", "train/lr", "train/samples_per_s", "val/loss", "val/corr_paper"):
        assert t in tags, t
    assert any(t.startswith("val/norm_cls/") for t in tags) and any(t.startswith("val/norm_patch/") for t in tags)
    losses = [e.value for e in ea.Scalars("train/loss")]
    assert np.mean(losses[-4:]) < np.mean(losses[:4])
    # the encoder as a product
    enc = load_encoder(run / "encoder.safetensors")
    views = torch.randint(0, 255, (2, 3, 3, 224, 224), dtype=torch.uint8)
    with torch.no_grad():
        f = enc.encode_images(views, ("top", "front", "top_front_left"))
    assert f["patches"].shape == (2, 3, 49, 96) and torch.isfinite(f["patches"]).all()
    r = CliRunner().invoke(cli, ["train", "pretrain", "--work", str(demo_shards.root), "--config", "pretrain_tiny",
                                 "--out", str(run), "--max-steps", "2"])
    assert r.exit_code == 2 and "--resume" in r.output


def test_ablation_recipes_express_the_paper_table():
    for name, check in {
        "pretrain_mae_star": lambda r: r["model"]["hyperbolic"] is False,
        "pretrain_mae_star_no_inter": lambda r: not r["model"]["hyperbolic"] and r["loss"]["inter"] == 0,
        "pretrain_no_corr": lambda r: r["loss"]["corr"] == 0,
        "pretrain_no_inter": lambda r: r["loss"]["inter"] == 0,
        "pretrain_no_etl_patch": lambda r: r["loss"]["etl_patch"] == 0,
        "pretrain_no_etl_mask": lambda r: r["loss"]["etl_mask"] == 0,
        "pretrain_no_scannet": lambda r: r["pretrain"]["exclude_sources"] == ["scannet"],
        "pretrain_no_toscene": lambda r: r["pretrain"]["exclude_sources"] == ["toscene"],
    }.items():
        r = load_recipe(name)
        assert check(r), name
        assert r["model"]["embed_dim"] == 768 and r["pretrain"]["lr"] == 5.12e-4  # the paper otherwise


@pytest.mark.timeout(400)
def test_ddp_two_cpu_processes(demo_shards, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-port", "29517",
           "-m", "mov3d", "train", "pretrain", "--work", str(demo_shards.root), "--config", "pretrain_tiny",
           "--out", str(tmp_path / "ddp"), "--max-steps", "3", "--set", "pretrain.loader_workers=1",
           "--set", "pretrain.batch_size=2", "--set", "pretrain.device='cpu'", "--set", "pretrain.dist_timeout_s=120"]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    assert (tmp_path / "ddp" / "encoder.safetensors").exists()
    assert json.loads((tmp_path / "ddp" / "run.json").read_text())["world_size"] == 2


def test_pretrain_streams_shards_through_pipe_urls(demo_shards, tmp_path):
    n = len(list(demo_shards.shards.glob("train-*.tar")))
    spec = f"pipe:cat {demo_shards.shards}/train-{{000000..{n - 1:06d}}}.tar"
    recipe = _tiny(["pretrain.samples_per_shard=2", "pretrain.batch_size=2", "pretrain.val_every=1000",
                    "pretrain.ckpt_every=1000"])
    s = run_pretrain(spec, tmp_path / "run", recipe, max_steps=3)
    assert s.steps == 3 and s.corrupt == 0 and (tmp_path / "run" / "encoder.safetensors").exists()

"""`mov3d train pretrain`: the streaming loader, overfitting, exact resume, ablations, DDP, the encoder product."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from mov3d.config import load_recipe
from mov3d.errors import Mov3dError
from mov3d.models import geolink_tiny, load_encoder
from mov3d.models.preprocess import normalise
from mov3d.train.data import MultiviewStream, ShardList, epoch_shards, steps_per_epoch
from mov3d.train.pretrain import run_pretrain

ROOT = Path(__file__).resolve().parents[1]


def _tiny(overrides=()):
    return load_recipe("pretrain_tiny", ["pretrain.loader_workers=1", "pretrain.device='cpu'", *overrides])


def _checkpoint(run: Path) -> dict:
    """RUN/checkpoints/last.safetensors as {"model": state dict, **its JSON metadata}."""
    from mov3d.train.checkpoint import read_state

    model, _, doc = read_state(run)
    return {"model": model, **doc}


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


@pytest.mark.slow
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


def test_l_corr_acts_at_initialisation_on_rendered_views(demo_shards):
    """The lift is not norm-equalised (lift_proj after the final LayerNorm): the paper-form correlation between
    Euclidean and hyperbolic Top-K ranks is below 1, and L_corr moves the encoder (>= 1 % of L_intra's gradient)."""
    train = ShardList.from_dir(demo_shards.shards, "train")
    batch = next(iter(MultiviewStream(train, 0, 0, 0, 1, 1, 8, 112, 1)))
    torch.manual_seed(0)
    m = geolink_tiny()
    out = m(normalise(batch["imgs"]), batch["views"], generator=torch.Generator().manual_seed(0))
    assert float(out["corr_paper"]) < 0.99
    enc = [p for n, p in m.named_parameters() if n.startswith(("patch_embed", "blocks"))]
    norm = lambda gs: torch.sqrt(sum((g * g).sum() for g in gs))  # noqa: E731
    g_corr = norm(torch.autograd.grad(out["corr"], enc, retain_graph=True))
    g_intra = norm(torch.autograd.grad(out["intra"], enc, retain_graph=True))
    assert g_corr >= 0.01 * g_intra, (float(g_corr), float(g_intra))


def test_resume_is_exact_past_warm_up_and_across_an_epoch_boundary(demo_shards, tmp_path):
    """2N steps in one go == N steps, then --resume to 2N: the schedule's length is the recipe's (max_steps = 2N
    here), --max-steps only stops early; warm-up is 1 step, and epochs are 4 steps long (16 samples, batch 4)."""
    n = 3
    recipe = _tiny(["pretrain.batch_size=4", "pretrain.shuffle_buffer=8", "pretrain.val_every=1000",
                    "pretrain.ckpt_every=1000", "pretrain.log_every=1", f"pretrain.max_steps={2 * n}",
                    "pretrain.warmup_steps=1"])
    whole = run_pretrain(str(demo_shards.shards), tmp_path / "a", recipe)
    half = run_pretrain(str(demo_shards.shards), tmp_path / "b", recipe, max_steps=n)
    assert half.steps == n and half.schedule_steps == 2 * n
    resumed = run_pretrain(str(demo_shards.shards), tmp_path / "b", recipe, resume=True)
    assert resumed.start_step == n and resumed.steps == whole.steps == 2 * n
    la, lb = dict(whole.losses), dict(resumed.losses)
    for s in range(n + 1, 2 * n + 1):
        assert abs(la[s] - lb[s]) < 1e-6, (s, la[s], lb[s])
    a = _checkpoint(tmp_path / "a")["model"]
    b = _checkpoint(tmp_path / "b")["model"]
    for k in a:
        assert torch.allclose(a[k], b[k], atol=1e-6), k
    assert sorted(p.name for p in (tmp_path / "b" / "checkpoints").iterdir()) == ["last.safetensors",
                                                                                 "rank-0-step-0000006.json"]


def test_a_checkpoint_is_safetensors_and_json_and_the_old_pickle_is_refused(demo_shards, tmp_path):
    """One format for both trainers (mov3d.train.checkpoint): model and optimiser tensors in safetensors, the rest
    JSON; the per-rank states JSON; a run holding the old torch pickle is refused on resume, never unpickled."""
    recipe = _tiny(["pretrain.batch_size=4", "pretrain.val_every=1000", "pretrain.ckpt_every=1000",
                    "pretrain.max_steps=2", "pretrain.warmup_steps=1"])
    run = tmp_path / "run"
    run_pretrain(str(demo_shards.shards), run, recipe)
    ck = _checkpoint(run)
    assert ck["kind"] == "mov3d-geolink-checkpoint" and ck["step"] == 2 and ck["world"] == 1
    assert ck["recipe"]["model"] == recipe["model"] and len(ck["param_groups"]) == 2
    assert set(ck["model"]) == set(geolink_tiny().state_dict())
    rank = json.loads((run / "checkpoints" / "rank-0-step-0000002.json").read_text())
    assert rank["step"] == 2 and len(rank["generator"]) == len(torch.Generator().get_state())
    old = tmp_path / "old"
    (old / "checkpoints").mkdir(parents=True)
    torch.save({"model": {}, "step": 1}, old / "checkpoints" / "last.pt")
    with pytest.raises(Mov3dError, match=r"last\.pt is a checkpoint in mov3d's old format .*--rebuild.*--out"):
        run_pretrain(str(demo_shards.shards), old, recipe, resume=True)
    for f in (ROOT / "mov3d" / "train").glob("*.py"):
        text = f.read_text()
        assert not any(w in text for w in ("torch.load(", "weights_only", "import pickle", "torch.save(")), f


def test_a_pretraining_records_the_commit_it_started_on_in_run_json_and_every_encoder(demo_shards, tmp_path,
                                                                                     monkeypatch):
    """HEAD read once per sitting: run.json, the periodic encoders and encoder.json name the code that trained."""
    import mov3d.train.pretrain as pt

    commits = iter(["started-on"] + ["moved-while-training"] * 16)
    monkeypatch.setattr(pt, "git_commit", lambda: next(commits))
    recipe = _tiny(["pretrain.batch_size=4", "pretrain.val_every=1000", "pretrain.ckpt_every=1000",
                    "pretrain.max_steps=2", "pretrain.warmup_steps=1", "pretrain.encoder_every=1"])
    run = tmp_path / "run"
    run_pretrain(str(demo_shards.shards), run, recipe)
    docs = [run / "run.json", run / "encoder.json", *sorted((run / "encoders").glob("*.json"))]
    assert len(docs) >= 3
    assert [json.loads(d.read_text())["git_commit"] for d in docs] == ["started-on"] * len(docs)


def test_one_schedule_gives_both_old_schedules_to_the_bit():
    """mov3d.train.schedule.lr_at equals, with ==, both formulas it replaces (finetune's ``0.5 * base * (1 + cos)``,
    pretraining's with a floor) at every step of several schedules, and a float64 numpy reference."""
    from mov3d.train.schedule import lr_at

    def old_finetune(step, total, warmup, base):
        if step < warmup:
            return base * (step + 1) / warmup
        return 0.5 * base * (1 + math.cos(math.pi * min(1.0, (step - warmup) / max(1, total - warmup))))

    def old_pretrain(step, total, warmup, base, minimum):
        if step < warmup:
            return base * (step + 1) / warmup
        t = (step - warmup) / max(1, total - warmup)
        return minimum + (base - minimum) * 0.5 * (1.0 + math.cos(math.pi * min(1.0, t)))

    for total, warmup, base, minimum in [(50000, 2000, 2e-3, 0.0), (6, 1, 2e-3, 0.0), (7, 3, 0.1, 0.0),
                                         (1000, 50, 5.12e-4, 1e-6), (10, 0, 1.0, 0.1), (5, 5, 3e-4, 0.0),
                                         (3, 10, 1e-3, 0.0)]:
        steps = np.arange(total + 3)  # past the end: the rate stays at the floor
        got = [lr_at(int(s), total, warmup, base, minimum) for s in steps]
        assert got == [old_pretrain(int(s), total, warmup, base, minimum) for s in steps]
        if minimum == 0.0:
            assert got == [old_finetune(int(s), total, warmup, base) for s in steps]
            assert got == [lr_at(int(s), total, warmup, base) for s in steps]  # the default floor is 0
        t = np.minimum(1.0, (steps - warmup) / max(1, total - warmup))
        ref = np.where(steps < warmup, base * (steps + 1) / max(warmup, 1),
                       minimum + (base - minimum) * 0.5 * (1.0 + np.cos(np.pi * t)))
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-15 * base)
        if 0 < warmup < total:
            assert got[warmup] == base and got[warmup - 1] == pytest.approx(base, rel=1e-15)  # continuous there
        if warmup < total:
            assert got[total] == got[-1] == minimum
            assert all(a >= b for a, b in zip(got[warmup:], got[warmup + 1:]))  # never rises after the warm-up


@pytest.mark.slow
def test_cli_pretrain_writes_run_and_loss_falls(demo_shards, tmp_path):
    from typer.testing import CliRunner

    from mov3d.cli import cli

    run = tmp_path / "run"
    r = CliRunner().invoke(cli, ["train", "pretrain", "--work", str(demo_shards.root), "--config", "pretrain_tiny",
                                 "--out", str(run), "--max-steps", "40", "--set", "pretrain.val_every=20",
                                 "--set", "pretrain.ckpt_every=20", "--set", "pretrain.loader_workers=1"])
    assert r.exit_code == 0, r.output
    assert (run / "checkpoints" / "last.safetensors").exists()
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
              "train/curvature", "train/alpha", "train/lr", "train/samples_per_s", "val/loss", "val/corr_paper",
              "train/etl_aperture", "train/etl_patch_angle", "train/etl_mask_angle", "train/grad_share/corr",
              "train/grad_share/intra"):
        assert t in tags, t
    corr = [e.value for e in ea.Scalars("train/corr_paper")]
    assert max(corr) < 1.0 and max(corr) - min(corr) > 1e-3  # below 1 and moving
    shares = [e.value for e in ea.Scalars("train/grad_share/corr")]
    assert min(shares) > 0.001  # L_corr moves the encoder throughout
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
    assert r.exit_code == 2 and "--rebuild" in r.output and "--out for a new run" in r.output  # other parameters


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


def _torchrun(args, port, timeout=300):
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-port", str(port),
           "-m", "mov3d", "train", "pretrain", *args]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]


@pytest.mark.slow
@pytest.mark.timeout(500)
def test_ddp_resume_is_exact_with_two_gloo_ranks(demo_shards, tmp_path):
    """2 gloo ranks: 2N steps == N + resume + N, past warm-up and across an epoch boundary (each rank's own
    masking generator and stream positions are saved and restored; 16 samples / 2 ranks / batch 2 = 4 steps
    an epoch)."""
    common = ["--work", str(demo_shards.root), "--config", "pretrain_tiny", "--set", "pretrain.loader_workers=1",
              "--set", "pretrain.batch_size=2", "--set", "pretrain.device='cpu'", "--set", "pretrain.dist_timeout_s=120",
              "--set", "pretrain.max_steps=6", "--set", "pretrain.warmup_steps=1", "--set", "pretrain.val_every=1000",
              "--set", "pretrain.ckpt_every=1000", "--set", "pretrain.shuffle_buffer=8"]
    _torchrun([*common, "--out", str(tmp_path / "a")], 29517)
    _torchrun([*common, "--out", str(tmp_path / "b"), "--max-steps", "3"], 29518)
    assert sorted(p.name for p in (tmp_path / "b" / "checkpoints").glob("rank-*")) == \
        ["rank-0-step-0000003.json", "rank-1-step-0000003.json"]
    r0 = json.loads((tmp_path / "b" / "checkpoints" / "rank-0-step-0000003.json").read_text())
    r1 = json.loads((tmp_path / "b" / "checkpoints" / "rank-1-step-0000003.json").read_text())
    assert r0["generator"] != r1["generator"]  # every rank its own masks
    _torchrun([*common, "--out", str(tmp_path / "b"), "--resume"], 29519)
    assert (tmp_path / "a" / "encoder.safetensors").exists()
    assert json.loads((tmp_path / "a" / "run.json").read_text())["world_size"] == 2
    a = _checkpoint(tmp_path / "a")
    b = _checkpoint(tmp_path / "b")
    assert a["step"] == b["step"] == 6
    for k in a["model"]:
        assert torch.allclose(a["model"][k], b["model"][k], atol=1e-6), k


def test_pretrain_streams_shards_through_pipe_urls(demo_shards, tmp_path):
    n = len(list(demo_shards.shards.glob("train-*.tar")))
    spec = f"pipe:cat {demo_shards.shards}/train-{{000000..{n - 1:06d}}}.tar"
    recipe = _tiny(["pretrain.samples_per_shard=2", "pretrain.batch_size=2", "pretrain.val_every=1000",
                    "pretrain.ckpt_every=1000"])
    s = run_pretrain(spec, tmp_path / "run", recipe, max_steps=3)
    assert s.steps == 3 and s.corrupt == 0 and (tmp_path / "run" / "encoder.safetensors").exists()


TINY_MODEL = ["model.img_size=32", "model.patch_size=8", "model.embed_dim=32", "model.depth=1", "model.num_heads=2",
              "model.decoder_dim=32", "model.decoder_depth=1", "model.decoder_heads=2", "model.inter_decoder_dim=32",
              "model.inter_decoder_heads=2", "model.cross_depth=1", "model.topk=3"]


def _training_recipes() -> list[str]:
    from mov3d.config import recipe_names

    return [n for n in recipe_names() if n.startswith("pretrain")]


@pytest.mark.parametrize("name", _training_recipes())
def test_every_pretraining_recipe_runs_past_an_epoch_boundary(demo_shards, tmp_path, name):
    """Every pretraining recipe (the paper's, each ablation, the CPU ones) runs end to end on the demo build at a
    tiny size for two epochs, its source filter counted before training."""
    recipe = load_recipe(name, [*TINY_MODEL, "pretrain.batch_size=2", "pretrain.epochs=2", "pretrain.max_steps=0",
                                "pretrain.warmup_steps=1", "pretrain.loader_workers=1", "pretrain.device='cpu'",
                                "pretrain.val_every=1000", "pretrain.val_batches=1", "pretrain.ckpt_every=1000",
                                "pretrain.grad_share_every=3"])
    train = ShardList.from_dir(demo_shards.shards, "train")
    exclude = tuple(recipe["pretrain"]["exclude_sources"])
    spe = [steps_per_epoch(train, e, 0, 1, 1, 2, exclude) for e in range(2)]
    s = run_pretrain(str(demo_shards.shards), tmp_path / "run", recipe)
    assert s.steps == sum(spe) > spe[0] and np.isfinite(s.last_loss)
    assert (tmp_path / "run" / "encoder.safetensors").exists()


def test_a_source_filter_is_counted_before_training(demo_shards, tmp_path):
    train = ShardList.from_dir(demo_shards.shards, "train")
    assert train.sources is not None and sum(sum(d.values()) for d in train.sources) == sum(train.samples)
    n_scannet = sum(d.get("scannet", 0) for d in train.sources)
    assert 0 < n_scannet < sum(train.samples)
    assert steps_per_epoch(train, 0, 0, 1, 1, 1, ("scannet",)) == sum(train.samples) - n_scannet
    # a filter that leaves a worker without a full batch: one clear error before any step
    recipe = _tiny(["pretrain.exclude_sources=['scannet', 'objaverse']", "pretrain.batch_size=8"])
    with pytest.raises(Exception, match="after excluding scannet, objaverse are too few"):
        run_pretrain(str(demo_shards.shards), tmp_path / "run", recipe)
    assert not (tmp_path / "run" / "checkpoints").exists()

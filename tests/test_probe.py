"""``mov3d probe``: the ridge / R² / CV math against float64 references, the split by episode, the outputs, and
one small end-to-end run in Meta-World with a tiny random encoder."""

import csv
import io

import numpy as np
import pytest

from mov3d.errors import Mov3dError
from mov3d.analysis import probe as P


def _episodes(n_eps: int, per: int, tasks: int = 2):
    """Episode ids [N] (per frames each) and task ids [N] (episodes dealt to tasks in turn)."""
    ep = np.repeat(np.arange(n_eps), per)
    return ep, ep % tasks


def _reference_ridge(X, Y, lam):
    """The normal equations on standardised X, written out (float64): (Xs^T Xs + lam I) w = Xs^T Yc."""
    mu, sd = X.mean(0), X.std(0)
    Xs, Yc = (X - mu) / sd, Y - Y.mean(0)
    w = np.linalg.solve(Xs.T @ Xs + lam * np.eye(X.shape[1]), Xs.T @ Yc)
    return lambda Z: Y.mean(0) + ((Z - mu) / sd) @ w


def test_ridge_matches_normal_equations_and_lstsq():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(120, 25)) * rng.uniform(0.1, 10, 25) + rng.normal(size=25)  # unequal scales and offsets
    Y = rng.normal(size=(120, 3))
    Z = rng.normal(size=(40, 25))
    for lam in (1e-3, 1.0, 100.0):
        np.testing.assert_allclose(P.fit_ridge(X, Y, lam).predict(Z), _reference_ridge(X, Y, lam)(Z), rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(P.ridge_path(X, Y, Z, [lam])[0], _reference_ridge(X, Y, lam)(Z), rtol=1e-8, atol=1e-10)
    # lam -> 0 with n > d: ordinary least squares with an intercept
    A = np.c_[X, np.ones(len(X))]
    coef = np.linalg.lstsq(A, Y, rcond=None)[0]
    np.testing.assert_allclose(P.fit_ridge(X, Y, 1e-10).predict(Z), np.c_[Z, np.ones(len(Z))] @ coef, rtol=1e-6, atol=1e-8)
    # d > n and a constant feature: finite, and the path equals one fit per lam
    Xw = np.c_[rng.normal(size=(30, 80)), np.full(30, 3.0)]
    Yw = rng.normal(size=(30, 2))
    path = P.ridge_path(Xw, Yw, Xw[:5], [0.1, 10.0])
    assert np.isfinite(path).all()
    np.testing.assert_allclose(path[1], P.fit_ridge(Xw, Yw, 10.0).predict(Xw[:5]), rtol=1e-10, atol=1e-12)


def test_r2_reference_and_undefined_columns():
    rng = np.random.default_rng(1)
    Y = rng.normal(size=(50, 2))
    Yh = Y + rng.normal(scale=0.3, size=Y.shape)
    ref = 1 - ((Y - Yh) ** 2).sum(0) / ((Y - Y.mean(0)) ** 2).sum(0)
    np.testing.assert_allclose(P.r2_score(Y, Yh), ref, rtol=1e-12)
    np.testing.assert_allclose(P.r2_score(Y, np.broadcast_to(Y.mean(0), Y.shape)), 0.0, atol=1e-12)  # the mean: 0
    strata = np.arange(50) % 2
    within = 1 - ((Y - Yh) ** 2).sum(0) / sum(((Y[strata == s] - Y[strata == s].mean(0)) ** 2).sum(0) for s in (0, 1))
    np.testing.assert_allclose(P.r2_score(Y, Yh, strata), within, rtol=1e-12)
    const = np.c_[np.full(10, 0.7), np.arange(10.0)]
    r = P.r2_score(const, const + 0.1)
    assert np.isnan(r[0]) and np.isfinite(r[1])


def test_coordinates_that_do_not_vary_are_not_scored():
    rng = np.random.default_rng(2)
    Y = np.c_[rng.normal(scale=0.05, size=40), 0.115 + rng.normal(scale=2e-4, size=40)]  # 5 cm; 0.2 mm (a button's z)
    Yh = Y + rng.normal(scale=0.01, size=Y.shape)
    r = P.r2_score(Y, Yh, min_std=P.MIN_STD_M)
    assert np.isfinite(r[0]) and np.isnan(r[1])
    assert np.isfinite(P.r2_score(Y, Yh)).all()  # without the floor both are (meaninglessly) scored


def _synthetic(n_eps=60, per=5, d=20, seed=0):
    """Features, and targets: object = linear in the features + tiny noise, goal = pure noise, gripper = linear
    + moderate noise."""
    rng = np.random.default_rng(seed)
    ep, task = _episodes(n_eps, per)
    X = rng.normal(size=(len(ep), d)) * rng.uniform(0.5, 5.0, d)
    W = rng.normal(size=(d, 3))
    targets = {"object": X @ W * 0.01 + rng.normal(scale=1e-4, size=(len(ep), 3)),
               "goal": rng.normal(size=(len(ep), 3)),
               "gripper": X @ W * 0.01 + rng.normal(scale=0.05, size=(len(ep), 3))}
    return X, targets, ep, task


def test_probe_reads_linear_targets_and_not_noise():
    X, targets, ep, task = _synthetic()
    test = P.split_episodes(ep, task, 6, seed=0)
    rows = P.probe_features("enc", X, targets, ep, task, test, [1e-2, 1e-1, 1, 10, 100, 1e3, 1e4, 1e5], 5, 0)
    r = {(x.quantity, x.coord): x for x in rows}
    assert r[("object", "mean")].r2 > 0.99 and min(r[("object", c)].r2 for c in "xyz") > 0.99
    assert abs(r[("goal", "mean")].r2) < 0.1 and r[("goal", "mean")].r2 < 0.02  # noise: no better than the mean
    assert 0.5 < r[("gripper", "mean")].r2 < r[("object", "mean")].r2
    assert r[("goal", "mean")].lam > r[("object", "mean")].lam
    one = r[("object", "mean")]
    assert (one.n_train, one.n_test, one.train_episodes, one.test_episodes, one.features) == (240, 60, 48, 12, 20)
    # the reported R² is the float64 reference's: ridge at the chosen lam on the training frames, scored on the test
    ref = _reference_ridge(X[~test], targets["object"][~test], one.lam)(X[test])
    np.testing.assert_allclose(one.r2, np.mean(P.r2_score(targets["object"][test], ref)), rtol=1e-9)


def test_split_is_by_episode():
    ep, task = _episodes(20, 4, tasks=2)
    test = P.split_episodes(ep, task, 3, seed=5)
    assert not set(ep[test]) & set(ep[~test]), "an episode on both sides of the split"
    for t in (0, 1):  # per task, exactly 3 episodes held out, with all their frames
        assert len(set(ep[test & (task == t)])) == 3
    assert all(test[ep == e].all() or not test[ep == e].any() for e in np.unique(ep))
    np.testing.assert_array_equal(test, P.split_episodes(ep, task, 3, seed=5))  # seeded: the same split again
    assert not np.array_equal(test, P.split_episodes(ep, task, 3, seed=6))
    folds = P.group_folds(ep[~test], 5, seed=0)
    for e in np.unique(ep[~test]):
        assert len(set(folds[ep[~test] == e])) == 1, "an episode in two CV folds"
    assert set(folds) == set(range(5))
    with pytest.raises(Mov3dError):
        P.split_episodes(ep, task, 10, seed=0)  # a task would keep no training episode


def test_lambda_grows_with_noise():
    rng = np.random.default_rng(3)
    ep, _ = _episodes(40, 5)
    X = rng.normal(size=(len(ep), 30))
    clean = X @ rng.normal(size=30)
    lambdas = np.logspace(-2, 5, 8)
    chosen = [P.select_lambda(X, clean + s * rng.normal(size=len(ep)), ep, lambdas, 5, 0)[0] for s in (0.01, 3.0, 30.0)]
    assert chosen == sorted(chosen) and chosen[-1] > chosen[0], chosen


def _rows():
    X, targets, ep, task = _synthetic(n_eps=20, per=3, d=8)
    test = P.split_episodes(ep, task, 2, seed=0)
    rows = []
    for name in ("random", "geolink@250", "geolink@500"):
        rows += P.probe_features(name, X + (0.0 if name == "random" else 0.1), targets, ep, task, test,
                                 [0.1, 10.0], 3, 0)
    return rows


def test_outputs_are_deterministic_and_complete(tmp_path):
    rows = _rows()
    meta = {"tasks": ["a-v3", "b-v3"], "seed": 0, "frames_per_episode": 3, "cv_folds": 3, "lambdas": [0.1, 10.0]}
    a = P.write_probe(rows, tmp_path / "a", meta)
    b = P.write_probe(rows, tmp_path / "b", meta)
    for k in ("csv", "md", "png"):
        assert a[k].read_bytes() == b[k].read_bytes(), k
    table = list(csv.DictReader(io.StringIO(a["csv"].read_text())))
    assert tuple(table[0]) == P.CSV_FIELDS
    assert len(table) == 3 * 3 * 4  # encoders x quantities x (mean, x, y, z)
    md = a["md"].read_text()
    assert "| encoder | object | goal | gripper | mean |" in md
    assert "Train: 16 episodes (48 frames); test: 4 held-out episodes (12 frames)" in md
    assert a["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(P.curve_points(rows)) == {"geolink"}
    assert [s for s, _ in P.curve_points(rows)["geolink"]["object"]] == [250, 500]


def test_encoder_specs_and_clear_errors(tmp_path):
    for f in ("x.safetensors", "x.json", "y.json"):
        (tmp_path / f).write_text("{}")
    x, y = tmp_path / "x.safetensors", tmp_path / "y.safetensors"
    assert P.parse_encoder_specs([f"a={x}", f"b=scratch:{y}", f"geolink@250={x}"]) == {
        "a": str(x), "b": f"scratch:{y}", "geolink@250": str(x)}  # parsed once: checked before anything renders
    from mov3d.policy.encoder_spec import EncoderArg, EncoderSpec

    assert EncoderArg.parse(f"geolink@250={x}").step == 250 and EncoderArg.parse(f"a={x}").step is None
    assert (EncoderSpec.parse(f"scratch:{y}").tag, EncoderSpec.parse("scratch").tag, EncoderSpec.parse(str(x)).tag,
            EncoderSpec.parse("none").tag) == ("scratch", "scratch", "pretrained", "none")
    assert EncoderArg.parse(f"scratch:{y}").name == f"random({tmp_path.name})"
    with pytest.raises(Mov3dError, match="twice"):
        P.parse_encoder_specs([f"a={x}", f"a={x}"])
    with pytest.raises(Mov3dError, match="no such file"):
        P.parse_encoder_specs([f"a={tmp_path / 'nope.safetensors'}"])
    with pytest.raises(Mov3dError, match="no such file"):
        P.load_probe_encoder(str(tmp_path / "missing" / "encoder.safetensors"))
    with pytest.raises(Mov3dError, match="scratch"):
        P.load_probe_encoder(f"scratch:{tmp_path / 'missing.safetensors'}")
    (tmp_path / "lonely.safetensors").write_bytes(b"")
    with pytest.raises(Mov3dError, match="encoder.json|lonely.json"):
        P.load_probe_encoder(str(tmp_path / "lonely.safetensors"))


def test_policy_run_spec_gives_the_encoder_inside_the_policy(tmp_path, tiny_encoder):
    import torch

    from mov3d.models.io import load_encoder
    from mov3d.policy.io import save_policy
    from mov3d.policy.rvt import MultiviewPolicy, PolicyConfig

    torch.manual_seed(1)
    model = MultiviewPolicy(PolicyConfig(tasks=("reach-v3",)), load_encoder(tiny_encoder))
    with torch.no_grad():
        model.encoder.cls_token.add_(1.0)  # "finetuned": differs from the pretrained file
    save_policy(tmp_path / "run", model, {"kind": "pretrained"}, {})
    for spec in (tmp_path / "run", tmp_path / "run" / "policy.safetensors"):
        enc = P.load_probe_encoder(str(spec))
        assert not enc.training
        for k, v in model.encoder.state_dict().items():
            assert torch.equal(enc.state_dict()[k], v), k
    rvt = MultiviewPolicy(PolicyConfig(tasks=("reach-v3",)), None)
    save_policy(tmp_path / "rvt", rvt, {"kind": "none"}, {})
    with pytest.raises(Mov3dError, match="no encoder"):
        P.load_probe_encoder(str(tmp_path / "rvt"))


def test_frame_steps():
    assert P.frame_steps(100, 5) == [0, 25, 50, 75, 100]
    assert P.frame_steps(100, 1) == [0]
    assert P.frame_steps(2, 5) == [0, 1, 2]


def test_probe_help_documents_every_option():
    import typer.main
    from typer.testing import CliRunner

    from mov3d.cli import cli

    r = CliRunner().invoke(cli, ["probe", "--help"])
    assert r.exit_code == 0, r.output
    cmd = typer.main.get_command(cli).commands["probe"]
    opts = [p for p in cmd.params if p.param_type_name == "option"]
    assert {o.opts[0] for o in opts} >= {"--encoder", "--tasks", "--episodes", "--frames-per-episode",
                                         "--test-episodes", "--seed", "--out"}
    for o in opts:
        assert o.opts[0] in r.output and o.help and o.help.strip(), o.opts[0]


@pytest.fixture(scope="module")
def tiny_encoder(tmp_path_factory):
    import torch

    from mov3d.models.geolink import geolink_tiny
    from mov3d.models.io import save_encoder

    torch.manual_seed(0)
    return save_encoder(geolink_tiny(), tmp_path_factory.mktemp("enc") / "encoder.safetensors")


def test_probe_end_to_end_in_metaworld(tmp_path, tiny_encoder):
    from mov3d.progress import Progress

    class Count(Progress):
        total = done = 0

        def set_total(self, n):
            self.total = n

        def update(self, n=1):
            self.done += n

    bar = Count()
    specs = {"tiny": str(tiny_encoder), "random@0": f"scratch:{tiny_encoder}"}
    r = P.run_probe(specs, tmp_path / "probe", tasks=["reach-v3"], episodes=3, frames_per_episode=2,
                    test_episodes=1, seed=0, progress=bar)
    assert bar.total == bar.done == 6
    for k in ("csv", "md", "png"):
        assert r.paths[k].exists() and r.paths[k].parent == tmp_path / "probe"
    table = list(csv.DictReader(io.StringIO(r.paths["csv"].read_text())))
    assert [(t["encoder"], t["quantity"]) for t in table if t["coord"] == "mean"] == [
        (e, q) for e in specs for q in P.QUANTITIES]
    assert {(t["n_train_frames"], t["n_test_frames"], t["train_episodes"], t["test_episodes"]) for t in table} == {
        ("4", "2", "2", "1")}
    assert {t["features"] for t in table} == {str(5 * 2 * 96)}  # 5 views x (mean patch + CLS) x width 96
    grip = [t for t in table if t["quantity"] == "gripper" and t["coord"] == "mean"]
    assert all(np.isfinite(float(t["r2"])) for t in grip)  # the gripper moves within the held-out episode
    assert "| tiny |" in r.markdown and "| random@0 |" in r.markdown
    with pytest.raises(Mov3dError, match="unknown Meta-World task"):
        P.run_probe({"tiny": str(tiny_encoder)}, tmp_path / "bad", tasks=["no-such-task-v3"], episodes=2,
                    frames_per_episode=1, test_episodes=1)


def test_pretrain_writes_encoder_snapshots(demo_shards, tmp_path):
    """pretrain.encoder_every = 2 on a 3-step run: RUN/encoders/step-0000002 and step-0000003 (the last step),
    each an encoder file that loads; the last one holds the weights of RUN/encoder.safetensors."""
    import torch

    from mov3d.config import load_recipe
    from mov3d.models.io import load_encoder
    from mov3d.train.pretrain import run_pretrain

    recipe = load_recipe("pretrain_tiny", ["pretrain.loader_workers=1", "pretrain.device='cpu'", "pretrain.batch_size=4",
                                           "pretrain.shuffle_buffer=8", "pretrain.val_every=1000", "pretrain.ckpt_every=1000",
                                           "pretrain.max_steps=3", "pretrain.warmup_steps=1", "pretrain.encoder_every=2"])
    run_pretrain(str(demo_shards.shards), tmp_path / "run", recipe)
    snaps = sorted(p.name for p in (tmp_path / "run" / "encoders").iterdir())
    assert snaps == ["step-0000002.json", "step-0000002.safetensors", "step-0000003.json", "step-0000003.safetensors"]
    last, final = (load_encoder(tmp_path / "run" / p) for p in ("encoders/step-0000003.safetensors", "encoder.safetensors"))
    assert last.meta["trained_steps"] == 3
    for k, v in final.state_dict().items():
        assert torch.equal(last.state_dict()[k], v), k


def test_bootstrap_intervals_are_paired_over_held_out_episodes():
    """The interval holds the point estimate; an encoder's difference from itself is exactly 0; a predictor
    that is clearly better on every episode has a difference interval above 0, a slightly noisier copy one
    that still includes small values; resampling keeps whole episodes within their task."""
    rng = np.random.default_rng(0)
    ep, task = _episodes(40, 5)
    Y = {q: rng.normal(size=(len(ep), 3)) for q in P.QUANTITIES}
    good = {q: Y[q] + 0.1 * rng.normal(size=Y[q].shape) for q in P.QUANTITIES}
    poor = {q: Y[q] + 1.0 * rng.normal(size=Y[q].shape) for q in P.QUANTITIES}
    preds = {"poor": poor, "poor-again": poor, "good": good}
    b = P.bootstrap_within_task(Y, preds, task, ep, reference="poor", n_boot=300, seed=1)
    for name, p in preds.items():
        point = P.within_task_mean_r2(Y, p, task)
        lo, hi = b[name]["r2"]
        assert lo <= point <= hi
    assert b["poor-again"]["diff"] == (0.0, 0.0)
    assert b["good"]["diff"][0] > 0.3  # R² ~0.99 against ~0.5: resolved on every resample
    again = P.bootstrap_within_task(Y, preds, task, ep, reference="poor", n_boot=300, seed=1)
    assert again == b  # deterministic


def test_one_encoder_preprocessing_the_same_features_through_the_encoder_the_policy_and_the_probe(tiny_encoder):
    """One resize (encoder.json's ``resize``: area, as pretraining's loader resizes the shards with cv2 INTER_AREA):
    the same uint8 views give the same patch features through the loaded encoder, through a policy fused with it
    (before the features go onto the policy's token grid) and through the probe."""
    import cv2
    import torch
    import torch.nn.functional as F

    from mov3d.models.io import RESIZE, load_encoder
    from mov3d.models.preprocess import normalise
    from mov3d.policy.rvt import MultiviewPolicy, PolicyConfig

    enc = load_encoder(tiny_encoder)
    assert enc.meta["preprocessing"]["resize"] == RESIZE and enc.cfg.img_size == 112
    g = torch.Generator().manual_seed(0)
    views = ("top", "front")
    u8 = torch.randint(0, 256, (2, 2, 3, 224, 224), dtype=torch.uint8, generator=g)
    with torch.no_grad():
        direct = enc.encode_images(u8, views)["patches"]  # [2, 2, 49, D]
        small = np.stack([[cv2.resize(np.ascontiguousarray(u8[b, v].permute(1, 2, 0).numpy()), (112, 112),
                                      interpolation=cv2.INTER_AREA) for v in range(2)] for b in range(2)])
        by_cv2 = enc.encode(normalise(torch.from_numpy(small).permute(0, 1, 4, 2, 3).contiguous()), views)["patches"]
        assert torch.allclose(direct, by_cv2, atol=0.02)  # cv2's rounding to uint8 against torch's floats
        policy = MultiviewPolicy(PolicyConfig(views=views, dim=32, heads=2, tasks=("a",)), enc).eval()
        fused = policy.encoder_features(u8, views)  # on the policy's 14 x 14 grid
    want = F.interpolate(direct.reshape(4, 7, 7, -1).permute(0, 3, 1, 2), size=14, mode="bilinear",
                         align_corners=False).permute(0, 2, 3, 1).reshape(2, 2, 196, -1)
    assert torch.equal(fused, want)
    feats = P.encoder_features(enc, u8.permute(0, 1, 3, 4, 2).numpy(), views)  # the probe: pooled patches + cls
    with torch.no_grad():
        out = enc.encode_images(u8, views)
    np.testing.assert_allclose(feats, torch.cat([out["patches"].mean(2), out["cls"]], -1).reshape(2, -1).double().numpy())

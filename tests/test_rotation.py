"""Rotation as RVT discretises it (mov3d.policy.rotation), the rot_bins recipe key, and rotation training."""

import json

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from mov3d.policy.rotation import (bin_width, bins_to_euler, bins_to_quat, euler_to_bins, geodesic_deg, quat_to_bins,
                                   quat_to_euler, yaw_quat)


def _ref_euler_xyz(q: np.ndarray) -> np.ndarray:
    """float64 reference, written out: R = Rz(c) Ry(b) Rx(a) from the quaternion's matrix -> (a, b, c) degrees."""
    x, y, z, w = (q / np.linalg.norm(q, axis=-1, keepdims=True)).T
    r00 = 1 - 2 * (y * y + z * z)
    r10 = 2 * (x * y + z * w)
    r20 = 2 * (x * z - y * w)
    r21 = 2 * (y * z + x * w)
    r22 = 1 - 2 * (x * x + y * y)
    return np.degrees(np.stack([np.arctan2(r21, r22), -np.arcsin(np.clip(r20, -1, 1)), np.arctan2(r10, r00)], -1))


def _ref_bins(e: np.ndarray, n: int) -> np.ndarray:
    """RVT's ``quaternion_to_discrete_euler``: round((e + 180) / w), 360 / w -> 0."""
    k = np.round((e + 180.0) / (360.0 / n)).astype(int)
    k[k == n] = 0
    return k


def _wrap(d):
    return (np.asarray(d) + 180.0) % 360.0 - 180.0


def _random_quats(n, seed=0, max_pitch=85.0):
    """Uniform-ish rotations away from gimbal lock (|pitch| <= max_pitch), where xyz angles are unique."""
    rng = np.random.default_rng(seed)
    e = np.stack([rng.uniform(-180, 180, n), rng.uniform(-max_pitch, max_pitch, n), rng.uniform(-180, 180, n)], 1)
    q = Rotation.from_euler("xyz", e, degrees=True).as_quat()
    return q * rng.choice([-1.0, 1.0], (n, 1))  # either sign of a rotation


@pytest.mark.parametrize("bins", [72, 36, 7])
def test_quat_to_bins_matches_a_float64_reference_and_round_trips_within_half_a_bin(bins):
    q = _random_quats(20_000, seed=bins)
    e = _ref_euler_xyz(q)
    np.testing.assert_allclose(_wrap(quat_to_euler(q) - e), 0, atol=1e-9)
    w = bin_width(bins)
    frac = (e + 180.0) / w
    clear = (np.abs(frac - np.floor(frac) - 0.5) > 1e-6).all(axis=1)  # not on a class boundary to float precision
    assert clear.mean() > 0.99
    k = quat_to_bins(q, bins)
    assert k.dtype == np.int64 and k.shape == (20_000, 3) and k.min() >= 0 and k.max() < bins
    np.testing.assert_array_equal(k[clear], _ref_bins(e, bins)[clear])
    # decoding: unit quaternions (x y z w, w >= 0) whose angles are each within half a bin of the encoded ones
    qd = bins_to_quat(k, bins)
    np.testing.assert_allclose(np.linalg.norm(qd, axis=-1), 1.0, atol=1e-12)
    assert (qd[:, 3] >= 0).all()
    assert np.abs(_wrap(_ref_euler_xyz(qd) - e)).max() <= w / 2 + 1e-9
    assert geodesic_deg(qd, q).max() <= 1.5 * w + 1e-9  # the three axes' errors add at most
    # a class centre decodes and re-encodes to itself
    np.testing.assert_array_equal(quat_to_bins(qd[clear], bins), k[clear])


def test_wrap_around_at_plus_minus_180_and_exact_centres():
    w = bin_width(72)
    assert w == 5.0
    # just below +180 and at -180 are the same class (0, centred on -180 = 180); just above -180 + w/2 is class 1
    k = euler_to_bins(np.array([[179.0, 0.0, -180.0], [-177.4, 2.4, 177.6], [-177.6, -2.6, 180.0]]), 72)
    np.testing.assert_array_equal(k, [[0, 36, 0], [1, 36, 0], [0, 35, 0]])
    assert bins_to_euler(np.array([0, 36, 71]), 72).tolist() == [-180.0, 0.0, 175.0]
    # 179 deg about x and -179 deg about x are 2 deg apart, both in class 0, decoded to 180 deg about x
    q = Rotation.from_euler("x", [[179.0], [-179.0]], degrees=True).as_quat()
    assert (quat_to_bins(q, 72)[:, 0] == 0).all()
    assert geodesic_deg(q[0], q[1]) == pytest.approx(2.0)
    np.testing.assert_allclose(geodesic_deg(bins_to_quat(quat_to_bins(q, 72), 72), q), 1.0, atol=1e-9)
    # the orientations demonstrations hold most are centres: identity, a gripper pointing down (180 about x)
    for deg in ([0, 0, 0], [180, 0, 0], [0, 0, 90], [180, 0, -90]):
        q = Rotation.from_euler("xyz", deg, degrees=True).as_quat()
        assert geodesic_deg(bins_to_quat(quat_to_bins(q, 72), 72), q) < 1e-9
    np.testing.assert_allclose(bins_to_quat(np.array([36, 36, 36]), 72), [0, 0, 0, 1], atol=1e-12)
    with pytest.raises(ValueError):
        bins_to_quat(np.array([0, 72, 0]), 72)


def test_yaw_composes_on_the_left_and_augmentation_turns_points_and_orientation_together():
    """R' = Rz(a) R: a gripper's finger point (the pose's position plus 5 cm along its own x axis) augmented as a
    point lands where the augmented pose puts it."""
    from mov3d.policy.views import augment, draw_augmentation

    bounds = (-0.55, 0.25, -0.05, 0.55, 1.05, 0.55)
    q = Rotation.from_euler("xyz", [170.0, 20.0, -60.0], degrees=True).as_quat()
    Rz = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    np.testing.assert_allclose(Rotation.from_quat(yaw_quat(q, np.pi / 2)).as_matrix(),
                               Rz @ Rotation.from_quat(q).as_matrix(), atol=1e-12)
    pos = np.array([0.1, 0.6, 0.2])
    finger = pos + Rotation.from_quat(q).apply([0.05, 0.0, 0.0])
    for seed in range(5):
        a = draw_augmentation(bounds, np.random.default_rng(seed))
        p2, q2 = a.points(pos), a.orientation(q)
        np.testing.assert_allclose(a.points(finger), p2 + Rotation.from_quat(q2).apply([0.05, 0.0, 0.0]), atol=1e-12)
        assert geodesic_deg(q, q2) == pytest.approx(abs(np.degrees(a.yaw)), abs=1e-9)
    # ``augment`` is the same two draws, in the same order, as before the orientation existed
    xyz = np.random.default_rng(9).uniform(-0.3, 0.3, (50, 3)).astype(np.float32)
    r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
    x1, t1 = augment(xyz, pos, bounds, r1)
    a = draw_augmentation(bounds, r2)
    np.testing.assert_array_equal(x1, a.points(xyz).astype(np.float32))
    np.testing.assert_array_equal(t1, a.points(pos))
    assert r1.random() == r2.random()


def test_rot_bins_is_a_recipe_key_and_old_policy_files_load_without_it():
    from mov3d.config import load_recipe
    from mov3d.policy.rvt import MultiviewPolicy, PolicyConfig

    assert load_recipe("base")["policy"]["rot_bins"] == 0 == PolicyConfig().rot_bins
    real = load_recipe("finetune_real")
    assert PolicyConfig.from_recipe(real, ("t",)).rot_bins == 72
    d = PolicyConfig(dim=32, heads=2, tasks=("a",)).to_dict()
    del d["rot_bins"]  # a policy.json written before the key existed
    assert PolicyConfig.from_dict(json.loads(json.dumps(d))).rot_bins == 0
    assert PolicyConfig.from_dict({**d, "rot_bins": 8}).rot_bins == 8
    torch.manual_seed(0)
    m = MultiviewPolicy(PolicyConfig(views=("top", "front"), dim=32, heads=2, tasks=("a",), rot_bins=8))
    o = m.predict(torch.zeros(2, 2, 3, 224, 224, dtype=torch.uint8), torch.zeros(2, 2, 224, 224, dtype=torch.int32),
          torch.tensor([0, 0]), ("top", "front"))
    assert o["rotation"].shape == (2, 3, 8)


def _write_demos(root, n_episodes=3, size=32):
    """Demonstrations without a simulator, whose keyframes turn the gripper (yaw 0, 90, -90 deg about z, gripper
    pointing down): one downward camera over Meta-World's table."""
    from mov3d.demos.format import Episode, Frame, write_episode

    down = [Rotation.from_euler("xyz", [180.0, 0.0, yaw], degrees=True).as_quat() for yaw in (0.0, 90.0, -90.0)]
    for k in range(n_episodes):
        rng = np.random.default_rng(k)
        E = np.eye(4)
        E[:3, 3] = [0.0, 0.65, 1.0]
        f = size / 2
        cams = {"top": {"rgb": rng.integers(0, 255, (size, size, 3), dtype=np.uint8),
                        "depth": np.full((size, size), 0.9, np.float32),
                        "intrinsics": np.array([[f, 0, f], [0, f, f], [0, 0, 1.0]]), "extrinsics": E,
                        "near": 0.01, "far": 5.0}}
        frames = [Frame(cams, np.r_[0.0, 0.6, 0.2, down[0]], 1.0, -1)]
        frames += [Frame(cams, np.r_[0.05 * k, 0.7 + 0.05 * i, 0.15, down[i + 1]], float(i % 2), 10 * (i + 1))
                   for i in range(2)]
        write_episode(root / "turn" / "all_variations" / "episodes" / f"episode{k}",
                      Episode("turn", frames, [1, 2], "turn", {"sim": "synthetic"}))
    return down


def test_finetune_with_rotation_bins_trains_the_head_and_reports_the_rotation_error(tmp_path):
    from mov3d.config import load_recipe
    from mov3d.policy.io import load_policy
    from mov3d.policy.kinds import make_policy
    from mov3d.train.finetune import load_samples, run_finetune

    down = _write_demos(tmp_path / "demos")
    rec = load_recipe("finetune_tiny", ["policy.img_size=32", "policy.dim=32", "policy.heads=2",
                                        "policy.heatmap_size=16", "policy.rot_bins=8", "finetune.steps=3",
                                        "finetune.batch_size=2", "finetune.warmup_steps=1", "finetune.ckpt_every=100"])
    names, train, val = load_samples(tmp_path / "demos", None, rec["policy"]["bounds"], 1, rotation=True)
    np.testing.assert_allclose(train[0].quaternion, down[1])
    aug = {"translate_frac": 0.125, "yaw_deg": 45.0}
    b = make_policy(rec, names).make_batch(train, [0, 1], np.random.default_rng([0, 0]), aug)
    yaw = geodesic_deg(b.quaternion, np.stack([train[0].quaternion, train[1].quaternion]))
    assert (yaw > 0).all() and (yaw <= 45.0 + 1e-9).all()  # the yaw turned the target orientation
    np.testing.assert_array_equal(b.rotation.numpy(), quat_to_bins(b.quaternion, 8))
    s = run_finetune(tmp_path / "demos", tmp_path / "run", rec, "none")
    assert s.steps == 3 and all(np.isfinite(v) for _, v in s.losses)
    assert 0.0 <= s.offline["rotation_error_deg"] <= 180.0 and any("rotation error" in x for x in s.lines())
    # per keyframe (which stage a policy misses): keyframe j's target is the episode's j-th keyframe
    assert [(x.keyframe, tuple(x.quaternion)) for x in val] == [(0, tuple(down[1])), (1, tuple(down[2]))]
    rows = s.offline["by_keyframe"]
    assert [(r["task"], r["keyframe"], r["samples"]) for r in rows] == [("turn", 0, 1), ("turn", 1, 1)]
    assert np.mean([r["rotation_error_deg"] for r in rows]) == pytest.approx(s.offline["rotation_error_deg"])
    assert np.mean([r["translation_error_m"] for r in rows]) == pytest.approx(s.offline["translation_error_m"])
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["offline"]["by_keyframe"] == rows
    m = load_policy(tmp_path / "run")
    assert m.cfg.rot_bins == 8 and m.rot is not None
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(tmp_path / "run" / "tb"))
    ea.Reload()
    assert len(ea.Scalars("train/rotation_ce")) == 3 and "val/rotation_error_deg" in ea.Tags()["scalars"]


def test_rvt_rotation_features_read_the_views_where_the_heatmap_points_against_a_float64_reference():
    """rot_features = "rvt": [task, per view max over tokens, per view tokens weighted by the heatmap's softmax
    summed onto the token grid] (float64 by hand), the heatmap detached; a policy.json without the key loads the
    legacy pooled head, whose weights still fit."""
    from mov3d.policy.rvt import MultiviewPolicy, PolicyConfig, rot_features

    g = torch.Generator().manual_seed(0)
    b, v, G, up, d = 2, 3, 4, 2, 5
    task, tokens = torch.randn(b, d, generator=g), torch.randn(b, v, G * G, d, generator=g).requires_grad_()
    heat = torch.randn(b, v, G * up, G * up, generator=g, requires_grad=True)
    got = rot_features(task, tokens, heat, up).double()
    tokens_ = tokens.detach()
    want = []
    for i in range(b):
        row = [task[i].double()]
        row += [tokens_[i, k].double().max(0).values for k in range(v)]
        for k in range(v):
            p = torch.softmax(heat[i, k].detach().double().flatten(), 0).reshape(G * up, G * up)
            w = torch.stack([p[r * up:(r + 1) * up, c * up:(c + 1) * up].sum() for r in range(G) for c in range(G)])
            row.append((w[:, None] * tokens_[i, k].double()).sum(0))
        want.append(torch.cat(row))
    assert torch.allclose(got.detach(), torch.stack(want), atol=1e-6)
    got.sum().backward()
    assert heat.grad is None and tokens.grad is not None  # the rotation loss moves the tokens, never the heatmap
    cfg = PolicyConfig(views=("top", "front"), dim=32, heads=2, tasks=("a",), rot_bins=8)
    assert cfg.rot_features == "rvt"
    d_old = PolicyConfig(views=("top", "front"), dim=32, heads=2, tasks=("a",), rot_bins=8, rot_features="pooled").to_dict()
    del d_old["rot_features"]  # a policy.json from before the key (the robot protocol's runs)
    old = MultiviewPolicy(PolicyConfig.from_dict(json.loads(json.dumps(d_old))))
    assert old.cfg.rot_features == "pooled" and old.rot.in_features == 64
    assert MultiviewPolicy(cfg).rot.in_features == (1 + 2 * 2) * 32

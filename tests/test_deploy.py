"""Acting on a robot (mov3d.policy.deploy): ROS-convention camera arrays in, the next keyframe out."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from mov3d.geometry import camera_from_ros, look_at
from mov3d.errors import Mov3dError
from mov3d.policy import Action, load
from mov3d.policy.deploy import Policy
from mov3d.policy.rvt import MultiviewPolicy, PolicyConfig
from mov3d.policy.views import frames_to_cloud

ROOT = Path(__file__).resolve().parents[1]
BOUNDS = (-0.55, 0.25, -0.05, 0.55, 1.05, 0.55)  # base.toml's (Meta-World's table), here a robot's base frame
K = np.array([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])  # camera_info K of a 320 x 240 image




def scene_frame(K, T, w=320, h=240, table=0.1, box=((0.05, 0.7), 0.08, 0.25)):
    """A ray-cast RGB-D frame in ROS conventions: a checkered table top at z = ``table`` and a red box top at z =
    box[2]; depth = optical z in metres (NaN where a ray hits nothing). Returns (rgb, depth, base-frame points)."""
    v, u = np.mgrid[0:h, 0:w].astype(float)
    ray = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1) @ T[:3, :3].T
    eye = T[:3, 3]
    depth = np.full((h, w), np.nan)
    for z, region in ((table, None), (box[2], box)):
        t = (z - eye[2]) / ray[..., 2]  # optical depth at which the ray meets the plane
        p = eye + t[..., None] * ray
        hit = t > 0
        if region is not None:
            (bx, by), half, _ = region
            hit &= (np.abs(p[..., 0] - bx) < half) & (np.abs(p[..., 1] - by) < half)
        depth = np.where(hit & ~(depth < t), t, depth)
    p = eye + depth[..., None] * ray
    checker = ((np.floor(p[..., 0] / 0.05) + np.floor(p[..., 1] / 0.05)) % 2).astype(np.uint8)
    rgb = np.stack([60 + 120 * checker, np.full_like(checker, 90), 200 - 100 * checker], -1).astype(np.uint8)
    rgb[np.isclose(p[..., 2], box[2])] = (230, 30, 30)
    return rgb, depth.astype(np.float32), p


CAM = look_at([0.0, 0.2, 0.8], [0.0, 0.7, 0.1])
CAM2 = look_at([0.5, 0.9, 0.7], [0.0, 0.6, 0.1])


def small_policy(tasks=("a", "b"), rot_bins=0, seed=0, **kw) -> Policy:
    torch.manual_seed(seed)
    cfg = PolicyConfig(img_size=64, dim=32, heads=2, per_view_depth=1, joint_depth=1, heatmap_size=16,
                       tasks=tuple(tasks), rot_bins=rot_bins, **kw)
    return Policy(MultiviewPolicy(cfg))


def expected_cloud(rgb, depth, K, T, bounds):
    """The ROS pinhole model, written out: p_base = T (d (u - cx) / fx, d (v - cy) / fy, d), pixels without a
    reading dropped, cropped to the bounds; row-major pixel order."""
    v, u = np.mgrid[0:depth.shape[0], 0:depth.shape[1]]
    ok = np.isfinite(depth) & (depth > 0)
    d = depth[ok].astype(np.float64)
    p = np.stack([d * (u[ok] - K[0, 2]) / K[0, 0], d * (v[ok] - K[1, 2]) / K[1, 1], d], 1) @ T[:3, :3].T + T[:3, 3]
    b = np.asarray(bounds).reshape(2, 3)
    p32, b32 = p.astype(np.float32), b.astype(np.float32)  # frames_to_cloud crops in float32
    keep = ((p32 >= b32[0]) & (p32 <= b32[1])).all(1)
    return p[keep], rgb[ok][keep]


def test_act_builds_the_simulators_cloud_and_takes_the_simulators_action(monkeypatch):
    """(1) The cloud ``act`` builds is frames_to_cloud's on the equivalent mov3d camera dict, and lies where the ROS
    pinhole model puts every pixel (on the table and the box); and the action equals the keyframe the evaluation's
    own decision (``sim.policies.cloud_decision``) takes from the same observation (its own code, with the simulator
    stubbed out)."""
    import mov3d.sim.base as base
    from mov3d.sim.policies import cloud_decision

    rgb, depth, truth = scene_frame(K, CAM)
    pol = small_policy()
    xyz, col = pol.cloud(rgb, depth, K, CAM)
    Km, Em = camera_from_ros(K, CAM)
    mov3d_cams = {"front": {"rgb": rgb, "depth": depth, "intrinsics": Km, "extrinsics": Em}}
    ref_xyz, ref_col = frames_to_cloud(mov3d_cams, BOUNDS)
    np.testing.assert_array_equal(xyz, ref_xyz)
    np.testing.assert_array_equal(col, ref_col)
    want_xyz, want_col = expected_cloud(rgb, depth, K, CAM, BOUNDS)
    assert len(xyz) > 20_000
    np.testing.assert_allclose(xyz, want_xyz, atol=2e-6)
    np.testing.assert_array_equal(col, want_col)
    on_surface = np.isclose(xyz[:, 2], 0.1, atol=1e-5) | np.isclose(xyz[:, 2], 0.25, atol=1e-5)
    assert on_surface.all() and (col == (230, 30, 30)).all(1).sum() > 100  # the box is seen

    for task, ti in (("a", 0), ("b", 1)):
        got = pol.act(rgb, depth, K, CAM, task=task)

        class Sim:
            near, far = 0.0, 10.0

            def observe(self):
                return None

        monkeypatch.setattr(base, "camera_dicts", lambda frames, near, far: mov3d_cams)
        target = cloud_decision(Sim(), pol, ti)()
        np.testing.assert_array_equal(got.position, target.position)
        np.testing.assert_array_equal(got.quaternion, target.quaternion)
        assert got.gripper_open == target.gripper_open


def test_act_is_deterministic_and_a_saved_policy_acts_the_same(tmp_path):
    """(2) The same inputs give the identical Action — again, from a fresh copy loaded from disk, and for several
    cameras at once (a list of each)."""
    from mov3d.config import load_recipe
    from mov3d.policy.io import save_policy

    rgb, depth, _ = scene_frame(K, CAM)
    pol = small_policy(rot_bins=8)
    a1 = pol.act(rgb, depth, K, CAM, task="b")
    a2 = pol.act(rgb.copy(), depth.copy(), K.copy(), CAM.copy(), task="b")
    assert a1 == a2 and a1 is not a2
    save_policy(tmp_path / "run", pol.model, {"kind": "none"}, load_recipe("finetune_tiny"))
    for path in (tmp_path / "run", tmp_path / "run" / "policy.safetensors"):
        loaded = load(path)
        assert loaded.tasks == ("a", "b") and loaded.bounds == BOUNDS and loaded.views == pol.views
        assert loaded.act(rgb, depth, K, CAM, task="b") == a1
    rgb2, depth2, _ = scene_frame(K, CAM2)
    both = pol.act([rgb, rgb2], [depth, depth2], [K, K.ravel().tolist()], (CAM, CAM2), task="b")
    assert both == pol.act([rgb, rgb2], [depth, depth2], [K, K], [CAM, CAM2], task="b")
    xyz, _ = pol.cloud([rgb, rgb2], [depth, depth2], [K, K], [CAM, CAM2])
    assert len(xyz) == len(pol.cloud(rgb, depth, K, CAM)[0]) + len(pol.cloud(rgb2, depth2, K, CAM2)[0])


def test_the_quaternion_is_unit_identity_without_rotation_bins_and_the_class_centres_with_them():
    """(3) rot_bins 0: identity (0, 0, 0, 1). rot_bins > 0: the centres of the winning classes, unit, x y z w."""
    rgb, depth, _ = scene_frame(K, CAM)
    a = small_policy(rot_bins=0).act(rgb, depth, K, CAM, task="a")
    np.testing.assert_array_equal(a.quaternion, [0.0, 0.0, 0.0, 1.0])
    pol = small_policy(rot_bins=8)  # 45-degree classes, centred on -180 + 45 k
    with torch.no_grad():  # make classes (3, 5, 1) win on the x, y, z axes whatever the input
        pol.model.rot.weight.zero_()
        bias = torch.full((3, 8), -5.0)
        bias[0, 3], bias[1, 5], bias[2, 1] = 5.0, 5.0, 5.0
        pol.model.rot.bias.copy_(bias.flatten())
    q = pol.act(rgb, depth, K, CAM, task="a").quaternion
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12 and q[3] >= 0
    want = Rotation.from_euler("xyz", [-45.0, 45.0, -135.0], degrees=True)
    assert (Rotation.from_quat(q).inv() * want).magnitude() < 1e-9


def test_a_missing_or_unknown_task_is_an_error_naming_the_tasks_and_bad_inputs_are_refused():
    """(4) task=None needs a one-task policy; an unknown task lists the known ones. Inputs in the wrong
    convention (millimetre depth, a misaligned depth image, a non-rigid pose) are refused with a reason."""
    rgb, depth, _ = scene_frame(K, CAM)
    pol = small_policy(tasks=("a", "b"))
    with pytest.raises(Mov3dError, match="2 tasks; name one with task=...: a, b"):
        pol.act(rgb, depth, K, CAM)
    with pytest.raises(Mov3dError, match="unknown task 'c'; this policy knows: a, b"):
        pol.act(rgb, depth, K, CAM, task="c")
    one = small_policy(tasks=("only",))
    assert one.act(rgb, depth, K, CAM) == one.act(rgb, depth, K, CAM, task="only")
    with pytest.raises(Mov3dError, match=r"depth_mm \* 0.001"):
        pol.act(rgb, (depth * 1000).astype(np.uint16), K, CAM, task="a")
    with pytest.raises(Mov3dError, match="not aligned"):
        pol.act(rgb, depth[:100], K, CAM, task="a")
    with pytest.raises(Mov3dError, match="rigid"):
        pol.act(rgb, depth, K, CAM * 2, task="a")
    with pytest.raises(Mov3dError, match="one rgb, depth, intrinsics and camera_to_base per camera"):
        pol.act([rgb, rgb], [depth], [K], [CAM], task="a")


def test_pixels_without_a_reading_are_dropped():
    """(5) NaN, 0, inf and negative depth pixels add no point; the rest of the cloud is unchanged."""
    rgb, depth, _ = scene_frame(K, CAM)
    holes = depth.copy()
    holes[::7, ::5] = np.nan
    holes[3::11, :] = 0.0
    holes[:, 2::13] = np.inf
    holes[50:60, 50:60] = -1.0
    pol = small_policy()
    xyz, col = pol.cloud(rgb, holes, K, CAM)
    want_xyz, want_col = expected_cloud(rgb, np.where(np.isinf(holes) | (holes < 0), np.nan, holes), K, CAM, BOUNDS)
    assert np.isfinite(xyz).all() and len(xyz) == len(want_xyz) < len(pol.cloud(rgb, depth, K, CAM)[0])
    np.testing.assert_allclose(xyz, want_xyz, atol=2e-6)
    np.testing.assert_array_equal(col, want_col)
    a = pol.act(rgb, holes, K, CAM, task="a")
    assert np.isfinite(a.position).all()


def test_acting_imports_no_training_simulator_or_recipe_code(tmp_path):
    """(6) In a fresh interpreter, ``import mov3d.policy`` + ``load(RUN).act(...)`` (a policy with a GeoLink
    encoder) imports neither mov3d.train nor mov3d.sim nor the recipes' package, reads no recipe file, and gives
    the Action this process computes."""
    from mov3d.config import load_recipe
    from mov3d.models.geolink import GeoLinkConfig
    from mov3d.models.io import Encoder
    from mov3d.policy.io import save_policy

    torch.manual_seed(0)
    enc = Encoder(GeoLinkConfig(img_size=32, embed_dim=32, depth=1, num_heads=2))
    model = MultiviewPolicy(PolicyConfig(img_size=64, dim=32, heads=2, joint_depth=1, heatmap_size=16,
                                         tasks=("pick", "plug"), rot_bins=72), enc)
    save_policy(tmp_path / "run", model, {"kind": "scratch"}, load_recipe("finetune_real"))
    rgb, depth, _ = scene_frame(K, CAM)
    np.savez(tmp_path / "frame.npz", rgb=rgb, depth=depth, K=K, T=CAM)
    here = load(tmp_path / "run").act(rgb, depth, K, CAM, task="plug")
    code = "\n".join([
        "import json, sys",
        "import numpy as np",
        "import mov3d.config as c",
        "calls = []",
        "read = c._read",
        "c._read = lambda *a, **k: calls.append(a) or read(*a, **k)",
        "import mov3d.policy",
        f"f = np.load({str(tmp_path / 'frame.npz')!r})",
        f"p = mov3d.policy.load({str(tmp_path / 'run')!r})",
        "a = p.act(f['rgb'], f['depth'], f['K'], f['T'], task='plug')",
        "bad = sorted(m for m in sys.modules  # by package: mov3d.client (Action's home) is not mov3d.cli",
        "             if '.'.join(m.split('.')[:2]) in ('mov3d.train', 'mov3d.sim', 'mov3d.pipelines', 'mov3d.cli'))",
        "assert not bad and not calls, (bad, calls)",
        "print(json.dumps(a.as_dict()))",
    ])
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
                       env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads(r.stdout.strip().splitlines()[-1]) == here.as_dict()


def test_as_dict_is_plain_json():
    """(7) JSON-ready: plain floats and a bool, and it reads back to the same Action."""
    rgb, depth, _ = scene_frame(K, CAM)
    a = small_policy(rot_bins=8).act(rgb, depth, K, CAM, task="a")
    d = a.as_dict()
    assert set(d) == {"position", "quaternion", "gripper_open"}
    assert all(type(v) is float for v in d["position"] + d["quaternion"]) and type(d["gripper_open"]) is bool
    back = json.loads(json.dumps(d))
    assert Action(back["position"], back["quaternion"], back["gripper_open"]) == a
    with pytest.raises(ValueError):
        a.position[0] = 1.0  # read-only: an Action is a value

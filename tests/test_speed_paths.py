"""The faster paths of evaluation and act give the same numbers as the plain ones: back-projection against the
per-pixel formula written out (bit for bit), one MuJoCo render pass per camera against mujoco.Renderer's two."""

import numpy as np
import pytest

from mov3d.policy.views import frames_to_cloud


def _reference_cloud(cameras: dict, bounds) -> tuple[np.ndarray, np.ndarray]:
    """Every pixel's ray computed on its own (the formula of frames_to_cloud's docstring, as mov3d computed it up to
    3adb563): a float64 mgrid of pixels, all three coordinates cropped at once after the float32 cast."""
    xyz, rgb = [], []
    for c in cameras.values():
        h, w = c["depth"].shape
        K, E = np.asarray(c["intrinsics"]), np.asarray(c["extrinsics"])
        v, u = np.mgrid[0:h, 0:w]
        z = c["depth"].astype(np.float64)
        ok = (z > c.get("near", 0.0) + 1e-6) & (z < c.get("far", 10.0) - 1e-3)
        cam = np.stack([(u[ok] + 0.5 - K[0, 2]) / K[0, 0] * z[ok], -(v[ok] + 0.5 - K[1, 2]) / K[1, 1] * z[ok], -z[ok]], 1)
        xyz.append(cam @ E[:3, :3].T + E[:3, 3])
        rgb.append(c["rgb"][ok])
    xyz, rgb = np.concatenate(xyz).astype(np.float32), np.concatenate(rgb)
    b = np.asarray(bounds, np.float32).reshape(2, 3)
    keep = ((xyz >= b[0]) & (xyz <= b[1])).all(axis=1)
    return xyz[keep], rgb[keep]


def _random_camera(rng, h, w, near=0.0, far=10.0):
    from mov3d.geometry import look_at

    f = rng.uniform(100, 600)
    K = np.array([[f, 0, w / 2 + rng.uniform(-5, 5)], [0, f * rng.uniform(0.9, 1.1), h / 2], [0, 0, 1]])
    eye = rng.uniform(-1, 1, 3) + [0, 0, 1.5]
    E = look_at(eye, rng.uniform(-0.2, 0.2, 3)) @ np.diag([1.0, -1.0, -1.0, 1.0])  # optical -> OpenGL axes
    depth = rng.uniform(0.2, 3.0, (h, w)).astype(np.float32)
    depth[rng.random((h, w)) < 0.15] = 0.0  # no reading
    depth[rng.random((h, w)) < 0.02] = far + 1.0  # beyond far
    return {"rgb": rng.integers(0, 256, (h, w, 3), dtype=np.uint8), "depth": depth, "intrinsics": K, "extrinsics": E,
            "near": near, "far": far}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_back_projection_is_the_per_pixel_formula_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    cams = {f"c{i}": _random_camera(rng, int(rng.integers(20, 90)), int(rng.integers(20, 120)), near=0.01 * i, far=5.0)
            for i in range(3)}
    bounds = [-0.6, -0.5, -0.3, 0.7, 0.6, 0.9]
    xyz, rgb = frames_to_cloud(cams, bounds)
    want_xyz, want_rgb = _reference_cloud(cams, bounds)
    assert len(xyz) > 100 and len(want_xyz) < sum(c["depth"].size for c in cams.values())  # some kept, some cropped
    assert xyz.dtype == np.float32 and rgb.dtype == np.uint8
    np.testing.assert_array_equal(xyz, want_xyz)
    np.testing.assert_array_equal(rgb, want_rgb)


def test_one_render_pass_gives_the_renderers_colour_and_depth():
    """MujocoCameras renders each camera once and reads colour and depth together: the colour of mujoco.Renderer's
    colour pass to the bit, the depth of its depth pass at every pixel nearer than the simulator's far plane (where
    no surface is, the one pass sees the skybox, the depth pass the far clip: both beyond far)."""
    from mov3d.sim import make_task  # before mujoco: mov3d.sim chooses the headless GL backend (MUJOCO_GL)
    from mov3d.sim.episodes import EVAL_SEED_OFFSET

    import mujoco

    sim = make_task("metaworld", "pick-place-v3", 0, size=96)
    try:
        r = sim.renderer  # the same GL context: the scene's textures as the simulator uploaded them
        d = sim.env.unwrapped.data
        sim.reset(EVAL_SEED_OFFSET)
        expert = sim.expert()
        checked = background = 0
        for t in range(60):
            if t % 30 == 0:
                for f, cid in zip(sim.observe(), sim.camera_ids):
                    r.disable_depth_rendering()
                    r.update_scene(d, camera=cid, scene_option=sim._cameras.option)
                    rgb = r.render().copy()
                    r.enable_depth_rendering()
                    r.update_scene(d, camera=cid, scene_option=sim._cameras.option)
                    depth = r.render().astype(np.float32)
                    r.disable_depth_rendering()
                    np.testing.assert_array_equal(f.rgb, rgb)
                    near = depth < sim.far
                    assert near.mean() > 0.3
                    background += int((~near).sum())
                    np.testing.assert_array_equal(f.depth[near], depth[near])
                    assert (f.depth[~near] >= sim.far).all()
                    checked += 1
            sim.step(expert.action())
        assert checked == 2 * len(sim.cameras) and background > 1000  # the background was compared too
        assert r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] == 0
    finally:
        sim.close()


def test_predict_point_reuses_its_coarse_grid_only_for_the_same_cameras():
    """The coarse candidates' projections are computed once per (bounds, cameras) and reused: the same point as a
    fresh computation, and another workspace gets its own grid (never a stale one)."""
    import torch

    import mov3d.policy.rvt as rvt
    from mov3d.policy.views import render_policy_views

    g = torch.Generator().manual_seed(0)
    results = {}
    for bounds in ([-0.5, -0.5, 0.0, 0.5, 0.5, 0.6], [-0.2, 0.1, 0.7, 0.4, 0.6, 1.2]):
        _, _, cams = render_policy_views(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), bounds, size=32)
        logits = [torch.randn(5, 16, 16, generator=g) * 4 for _ in range(3)]
        rvt._COARSE.clear()
        fresh = []
        for lg in logits:
            rvt._COARSE.clear()
            fresh.append(rvt.predict_point(lg, cams, bounds))
        results[tuple(bounds)] = (cams, logits, fresh)
    for bounds, (cams, logits, fresh) in results.items():  # both workspaces' grids in the cache at once
        for lg, want in zip(logits, fresh):
            assert torch.equal(rvt.predict_point(lg, cams, list(bounds)), want)
    assert len(rvt._COARSE) == 2

"""robosuite behind the simulator interface: calibrated cameras (a known 3D point lands on the pixel mov3d projects it
to, in every camera), seeded layouts with drawn yaws, 6-DoF experts that succeed and turn, the orientation controls,
and demonstrations whose keyframe targets carry the orientation (the conformance test is test_sim_interface's)."""

import numpy as np
import pytest

from mov3d.sim import make_task
from mov3d.sim.episodes import EVAL_SEED_OFFSET, rollout_expert, rollout_keyframes
from mov3d.sim.policies import parse_policy


@pytest.fixture(scope="module")
def lift():
    sim = make_task("robosuite", "LiftBar", 0)
    yield sim
    sim.close()


def _marker_pixel(sim, cid, p, radius) -> tuple[float, float]:
    """The centroid (u = column, v = row) of an unlit magenta sphere added at world point ``p`` to camera ``cid``'s
    render: what MuJoCo draws there, independent of mov3d's projection."""
    import mujoco

    cams = sim._cameras
    r = cams.renderer
    r.update_scene(sim.data, camera=cid, scene_option=cams.option)
    scn = r.scene
    g = scn.geoms[scn.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_SPHERE, np.array([radius, 0, 0]), np.asarray(p, np.float64),
                        np.eye(3).ravel(), np.array([1, 0, 1, 1], np.float32))
    g.emission = 1.0
    scn.ngeom += 1
    r._gl_context.make_current()
    mujoco.mjr_render(r._rect, scn, r._mjr_context)
    rgb = np.empty((sim.size, sim.size, 3), np.uint8)
    mujoco.mjr_readPixels(rgb, None, r._rect, r._mjr_context)
    rgb = np.flipud(rgb).astype(int)
    vs, us = np.nonzero(np.abs(rgb - [255, 0, 255]).sum(-1) < 30)
    assert len(us) > 10, "the marker is not visible"
    return float(us.mean()), float(vs.mean())


def test_a_known_point_projects_to_its_pixel_in_every_camera(lift):
    """mov3d's projection (transforms.project_points, the inverse of frames_to_cloud) of a point 12 cm above the bar
    lands within half a pixel of where MuJoCo draws a marker there; the depth at a visible table point back-projects
    (frames_to_cloud) to within 1 cm of it."""
    from mov3d.geometry import project_points
    from mov3d.policy.views import frames_to_cloud
    from mov3d.sim.base import camera_dicts

    lift.reset(EVAL_SEED_OFFSET + 3)
    frames = lift.observe()
    assert [f.name for f in frames] == ["agentview", "frontview", "birdview", "sideview"]
    p = lift.obj_pos + [0.02, -0.01, 0.12]
    for f, cid in zip(frames, lift.camera_ids):
        (u, v), z = (x[0] for x in project_points(p[None], f.intrinsics, f.extrinsics))
        mu, mv = _marker_pixel(lift, cid, p, radius=4.0 * z / f.intrinsics[0, 0])
        assert np.hypot(mu - u, mv - v) < 0.5, (f.name, (u, v), (mu, mv))
    table = np.array([0.05, -0.25, lift.env.table_offset[2]])  # the table top, clear of the bar
    for f in frames:
        uv, _ = project_points(table[None], f.intrinsics, f.extrinsics)
        iu, iv = (int(round(x)) for x in uv[0])
        cam = {k: (x[iv:iv + 1, iu:iu + 1] if k in ("rgb", "depth") else x)
               for k, x in camera_dicts([f], lift.near, lift.far)[f.name].items()}
        sub = dict(cam, intrinsics=f.intrinsics.copy())
        sub["intrinsics"][0, 2] -= iu  # the one-pixel crop's own principal point
        sub["intrinsics"][1, 2] -= iv
        xyz, _ = frames_to_cloud({f.name: sub}, [-9, -9, -9, 9, 9, 9])
        assert len(xyz) == 1 and np.linalg.norm(xyz[0] - table) < 0.01, (f.name, xyz, table)


def test_layouts_are_seeded_and_draw_the_objects_yaw(lift):
    yaws = []
    for e in range(4):
        lift.reset(EVAL_SEED_OFFSET + e)
        R, _ = lift.object_pose()
        yaws.append(np.degrees(np.arctan2(R[1, 0], R[0, 0])))
    lift.reset(EVAL_SEED_OFFSET + 1)
    again = lift.layout()
    lift.reset(EVAL_SEED_OFFSET + 1)
    assert np.array_equal(again, lift.layout())
    assert np.ptp(np.mod(yaws, 180)) > 20  # the bar's yaw varies between episodes


def test_the_nuts_drawn_yaw_keeps_the_experts_place_heading_on_one_branch():
    """NutAssemblySquare draws the nut's yaw inside NutSpec.YAW_RANGE (robosuite's sampler, seeded), and over that
    range, at the Panda's start heading +-6 deg, the expert's least-turn plan places the nut at one heading: the
    grasp heading (yaw - 90 deg) turns with the nut, the place target never jumps by 180 deg. Over the full circle
    it would (the switch the range avoids)."""
    from types import SimpleNamespace

    from mov3d.sim.robosuite_tasks import NutSpec, plan_headings, top_down, wrap, yaw_of

    sim = make_task("robosuite", "NutAssemblySquare", 0, cameras=("agentview",))
    try:
        lo, hi = NutSpec.YAW_RANGE
        yaws, starts = [], []
        for e in range(12):
            sim.reset(EVAL_SEED_OFFSET + e)
            yaws.append(float(np.mod(yaw_of(sim.object_pose()[0]), 2 * np.pi)))
            starts.append(yaw_of(sim.start_R))
        window = sim.heading_window()
    finally:
        sim.close()
    assert all(lo - 1e-6 <= a <= hi + 1e-6 for a in yaws), np.degrees(yaws)
    assert np.ptp(yaws) > np.radians(90)  # drawn, not fixed

    def place_heading(a, start):
        t = SimpleNamespace(start_R=top_down(start), heading_window=lambda: window)
        mem = {}
        plan_headings(t, mem, [(a + d, NutSpec.PLACE_YAW + d) for d in (-np.pi / 2, np.pi / 2)])
        return float(np.degrees(wrap(mem["psi_p"]))), float(np.degrees(wrap(mem["psi_g"] - a)))

    s0 = float(np.median(starts))
    inside = {place_heading(a, s0 + np.radians(ds)) for a in np.linspace(lo, hi, 91) for ds in (-6, 0, 6)}
    assert {round(p) for p, _ in inside} == {90} and {round(g) for _, g in inside} == {-90}, inside
    circle = {round(place_heading(a, s0)[0]) for a in np.linspace(0, 2 * np.pi, 181)}
    assert circle == {90, -90}


def test_the_expert_turns_succeeds_and_its_keyframes_replay_only_with_their_orientation(lift):
    """LiftBar's expert on three episodes: it succeeds; its grasp turns with the bar (> 20 deg between episodes);
    its keyframe targets replayed through the controller succeed, and with the start orientation instead
    (--fixed-rotation) they fail where the bar lies across the fingers."""
    from mov3d.policy.rotation import quat_to_euler
    from mov3d.sim.episodes import execute_plan, fix_rotation, rollout_plan

    headings, replay, fixed = [], [], []
    for e in range(3):
        r = rollout_expert(lift, EVAL_SEED_OFFSET + e)
        assert r.success is not None and len(r.ee) <= lift.max_steps
        keys = rollout_keyframes(r)
        assert keys == r.keyframes and len(keys) == 3 and r.grip[keys[0]] == 1 and r.grip[keys[1]] == 0
        headings.append(quat_to_euler(r.quat[keys[1]])[2])  # the grasp's heading (xyz Euler z)
        plan = rollout_plan(r, keys)  # what keyframe-expert replays (mov3d.sim.policies.run_keyframe_expert)
        lift.reset(EVAL_SEED_OFFSET + e)
        replay.append(execute_plan(lift, plan))
        assert lift.grasped == replay[-1]  # the grasp stage: held by both fingers and lifted
        lift.reset(EVAL_SEED_OFFSET + e)
        fixed.append(execute_plan(lift, fix_rotation(plan, lift.ee_quat)))
    # a hold counts each finger's body as well as its pad (a bar pinched by a finger's side lifts too)
    assert [sorted(g) for g in lift._fingers] == [sorted(["gripper0_right_finger1_collision",
                                                          "gripper0_right_finger1_pad_collision"]),
                                                  sorted(["gripper0_right_finger2_collision",
                                                          "gripper0_right_finger2_pad_collision"])]
    spread = max(abs((a - b + 90) % 180 - 90) for a in headings for b in headings)  # the gripper's 180-deg symmetry
    assert spread > 20, headings
    assert replay == [True, True, True] and sum(fixed) < 3, fixed


def test_unknown_tasks_and_cameras_are_one_clear_line():
    from mov3d.errors import Mov3dError

    with pytest.raises(Mov3dError, match="unknown robosuite task 'Stack'.*NutAssemblySquare"):
        make_task("robosuite", "Stack")
    with pytest.raises(Mov3dError, match="unknown robosuite camera wristcam .*agentview"):
        make_task("robosuite", "LiftBar", cameras=("wristcam",))


def test_perturbations_change_what_they_name_draw_alike_and_restore_the_clean_scene():
    """robosuite's factors (mov3d.sim.robosuite_perturb): each changes its role's pixels (the object's under
    mo_color, the table's under table_texture, every pixel's under light_color), the same draw alone and inside a
    combination, n/a where the task has no such part (LiftBar has no receiver, no factor resizes), and a clean
    episode after a perturbed one renders as a clean task does."""
    from mov3d.sim.perturb import Perturbation

    clean = make_task("robosuite", "PickPlaceBar", cameras=("agentview",), size=64)
    clean.reset(1_000_003)
    ref = clean.observe()[0].rgb
    for setting, changed in (("mo_color", (0.002, 0.2)), ("table_texture", (0.2, 0.95)), ("light_color", (0.9, 1.0))):
        t = make_task("robosuite", "PickPlaceBar", cameras=("agentview",), size=64, perturbation=Perturbation(setting))
        try:
            t.reset(1_000_003)
            frac = float((np.abs(t.observe()[0].rgb.astype(int) - ref).max(-1) > 8).mean())
            assert changed[0] < frac < changed[1], (setting, frac)
            draw = t.perturbation.last_draw[setting]
            t.perturbation.clear()
            assert np.array_equal(t.observe()[0].rgb, ref)  # the clean scene back, textures re-uploaded
        finally:
            t.close()
        both = make_task("robosuite", "PickPlaceBar", cameras=("agentview",), size=64,
                         perturbation=Perturbation(f"{setting}+camera_pose"))
        try:
            both.reset(1_000_003)
            assert repr(both.perturbation.last_draw[setting]) == repr(draw)  # its own seeded stream
        finally:
            both.close()
    clean.close()
    lift = make_task("robosuite", "LiftBar", cameras=("agentview",), size=32, perturbation=Perturbation("all"))
    try:
        p = lift.perturbation
        assert not p.applies("ro_color") and not p.applies("mo_size") and not p.applies("distractor")
        assert p.applies("mo_texture") and p.applicable
    finally:
        lift.close()


@pytest.mark.slow
def test_robosuite_demonstrations_finetune_and_eval_end_to_end(tmp_path):
    """`demos generate --sim robosuite` writes the default tasks (one a nut assembly) with unit quaternions in
    every keyframe target, the grasp turning between episodes; `train finetune --config finetune_robosuite` learns
    orientation classes (rot_bins > 0); `eval --sim robosuite` runs the policy, as given and at fixed rotation."""
    import json

    from typer.testing import CliRunner

    from mov3d.cli import app

    r = CliRunner()
    demos = tmp_path / "demos"
    res = r.invoke(app, ["demos", "generate", "--sim", "robosuite", "--episodes", "2", "--out", str(demos)])
    assert res.exit_code == 0, res.output
    res = r.invoke(app, ["demos", "info", str(demos), "--json"])
    assert res.exit_code == 0, res.output
    eps = json.loads(res.output)["episodes"]
    assert sorted({e["task"] for e in eps}) == ["LiftBar", "NutAssemblySquare", "PickPlaceBar"] and len(eps) == 6
    for e in eps:
        q = np.array([k["quaternion"] for k in e["keyframes"]])
        assert len(q) >= 3 and np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    from mov3d.policy.rotation import geodesic_deg

    turned = 0
    for task in ("NutAssemblySquare", "LiftBar", "PickPlaceBar"):
        grasp = [np.array(e["keyframes"][1]["quaternion"]) for e in eps if e["task"] == task]  # at the close
        turned += float(geodesic_deg(grasp[0], grasp[1])) > 20
    assert turned >= 2
    run = tmp_path / "run"
    res = r.invoke(app, ["train", "finetune", "--demos", str(demos), "--config", "finetune_robosuite", "--encoder", "none",
                         "--set", "finetune.steps=2", "--out", str(run)])
    assert res.exit_code == 0, res.output
    assert json.loads((run / "policy.json").read_text())["config"]["rot_bins"] == 72
    for extra in ([], ["--fixed-rotation"]):
        out = tmp_path / f"eval{len(extra)}"
        res = r.invoke(app, ["eval", "--sim", "robosuite", "--policy", str(run), "--tasks", "LiftBar", "--episodes", "1",
                             "--no-baselines", "--out", str(out), *extra])
        assert res.exit_code == 0, res.output
        pol = json.loads((out / "results.json").read_text())["policies"][0]
        assert pol["tasks"]["LiftBar"]["episodes"] == 1 and pol.get("fixed_rotation", False) == bool(extra)
        assert json.loads((out / "results.json").read_text())["sim"] == "robosuite"

"""`mov3d demos info --json` and `mov3d demos show`: what an episode holds, and whether its calibration is right."""

import json

import numpy as np
from PIL import Image
from typer.testing import CliRunner

from mov3d.cli import app
from mov3d.demos.format import Episode, Frame, episodes_info, write_episode
from mov3d.demos.show import CLOSED, OPEN, show_episode
from mov3d.geometry import camera_from_ros, make_transform, project_points
from mov3d.policy.views import frames_to_cloud

runner = CliRunner()
K_ROS = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])  # a 64 x 48 camera


def _camera():
    """An optical frame 1 m above the base origin, 0.6 m back, looking down at 45 degrees (mov3d convention)."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_euler("x", -135, degrees=True).as_quat()  # optical z (forward) tilted down towards +y
    return camera_from_ros(K_ROS, make_transform([0.0, -0.6, 1.0], q))


def _episode(targets, grips, task="pick"):
    K, E = _camera()
    rgb = np.full((48, 64, 3), 90, np.uint8)
    cam = {"camera": {"rgb": rgb, "depth": np.full((48, 64), 1.0, np.float32), "intrinsics": K, "extrinsics": E,
                      "near": 0.0, "far": 10.0}}
    frames = [Frame(cam, np.r_[0.0, 0.0, 0.3, 0, 0, 0, 1], 1.0)]
    frames += [Frame(cam, np.r_[p, [0, 0, np.sin(0.1 * i), np.cos(0.1 * i)]], g, i) for i, (p, g) in enumerate(zip(targets, grips))]
    return Episode(task, frames, list(range(1, len(frames))), "pick it", {"source": "test"})


TARGETS = [np.array([0.05, 0.1, 0.1]), np.array([-0.1, 0.2, 0.05]), np.array([0.0, 0.15, 0.2])]
GRIPS = [1.0, 0.0, 0.0]


def test_info_json_lists_every_keyframe(tmp_path):
    for n in range(2):
        write_episode(tmp_path / "pick" / "all_variations" / "episodes" / f"episode{n}", _episode(TARGETS, GRIPS))
    doc = episodes_info(tmp_path)
    assert [e["episode"] for e in doc["episodes"]] == [0, 1]
    e = doc["episodes"][1]
    assert e["task"] == "pick" and e["path"].endswith("episode1")
    assert len(e["keyframes"]) == 3
    np.testing.assert_allclose(e["keyframes"][1]["position"], TARGETS[1])
    np.testing.assert_allclose(e["keyframes"][2]["quaternion"], [0, 0, np.sin(0.2), np.cos(0.2)])
    assert [k["gripper_open"] for k in e["keyframes"]] == [True, False, False]
    r = runner.invoke(app, ["demos", "info", str(tmp_path), "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output) == json.loads(json.dumps(doc))


def test_info_json_names_an_unreadable_episode(tmp_path):
    write_episode(tmp_path / "pick" / "all_variations" / "episodes" / "episode0", _episode(TARGETS, GRIPS))
    bad = tmp_path / "pick" / "all_variations" / "episodes" / "episode1"
    bad.mkdir(parents=True)
    (bad / "low_dim_obs.pkl").write_bytes(b"\x80\x04truncated")
    failures: list = []
    doc = episodes_info(tmp_path, failures)
    assert len(doc["episodes"]) == 1 and len(failures) == 1 and failures[0]["path"].endswith("episode1")
    r = runner.invoke(app, ["demos", "info", str(tmp_path), "--json"])
    assert r.exit_code == 1 and len(json.loads(r.stdout)["episodes"]) == 1


def test_projection_inverts_the_back_projection():
    K, E = _camera()
    depth = np.full((48, 64), 1.3, np.float32)
    cam = {"c": {"rgb": np.zeros((48, 64, 3), np.uint8), "depth": depth, "intrinsics": K, "extrinsics": E, "near": 0, "far": 9}}
    xyz, _ = frames_to_cloud(cam, [-9, -9, -9, 9, 9, 9])
    uv, z = project_points(xyz, K, E)
    v, u = np.mgrid[0:48, 0:64]
    np.testing.assert_allclose(uv, np.stack([u.ravel(), v.ravel()], 1), atol=1e-3)
    np.testing.assert_allclose(z, 1.3, atol=1e-5)


def test_show_draws_targets_where_they_project(tmp_path):
    folder = tmp_path / "pick" / "all_variations" / "episodes" / "episode0"
    write_episode(folder, _episode(TARGETS, GRIPS))
    s = show_episode(folder, tmp_path / "show.png")
    assert s.drawn == 3 and s.behind == 0 and s.camera == "camera"
    img = np.asarray(Image.open(tmp_path / "show.png").convert("RGB"))
    scale = 480 / 48
    assert img.shape == (480, 640, 3)
    K, E = _camera()
    uv, _ = project_points(np.array(TARGETS), K, E)
    for (u, v), g in zip(uv, GRIPS):
        px = img[int((v + 0.5) * scale), int((u + 0.5) * scale)]
        assert tuple(px) == (OPEN if g else CLOSED), (u, v, px)
    origin, _ = project_points(np.zeros((1, 3)), K, E)
    np.testing.assert_allclose(s.origin_pixel, origin[0], atol=1e-6)
    r = runner.invoke(app, ["demos", "show", str(folder), "--out", str(tmp_path / "cli.png")])
    assert r.exit_code == 0 and "3 keyframe targets drawn" in r.output
    r = runner.invoke(app, ["demos", "show", str(folder), "--out", str(tmp_path / "x.png"), "--camera", "wrist"])
    assert r.exit_code == 2 and "no camera 'wrist'" in r.output


def test_show_joins_the_labels_of_targets_at_one_place(tmp_path):
    """A rest's arrival and the last step, and a grasp and the lift that starts there, land on one pixel: one label
    each ("2,3"), not numbers printed over each other; a run of three reads "4-6"."""
    from mov3d.demos.show import target_labels

    targets = [TARGETS[0], TARGETS[1], TARGETS[1] + 1e-4, TARGETS[2], TARGETS[2], TARGETS[2] - 2e-4]
    folder = tmp_path / "pick" / "all_variations" / "episodes" / "episode0"
    write_episode(folder, _episode(targets, [1.0, 0.0, 0.0, 0.0, 1.0, 1.0]))
    s = show_episode(folder, tmp_path / "show.png")
    assert s.drawn == 6 and s.labels == ["1", "2,3", "4-6"]
    assert "6 keyframe targets drawn at 3 places (2,3, 4-6 together)" in s.lines()[0]
    uv = np.array([[0.0, 0.0], [30.0, 0.0], [5.0, 0.0], [31.0, 4.0], [100.0, 0.0]])
    assert target_labels(uv, [1, 2, 3, 4, 5]) == [(0, "1,3"), (1, "2,4"), (4, "5")]

"""LeRobot datasets both ways (mov3d.demos.lerobot): mov3d's writer against the format lerobot 0.6.1's own writer
produces (the committed fixtures of tests/lerobot_fixtures.py), the import of those fixtures against their truth,
and the round trip generate --as-lerobot -> import. Loading mov3d's datasets with lerobot itself is
tests/lerobot_check.py (`make test-lerobot`, in .venv-lerobot)."""

import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

pytest.importorskip("av")

from mov3d.cli import cli  # noqa: E402
from mov3d.demos.format import episode_folders, read_episode  # noqa: E402
from mov3d.demos.keyframes import keyframe_indices  # noqa: E402
from mov3d.demos.lerobot.importer import LeRobotImportOptions, import_lerobot  # noqa: E402
from mov3d.demos.lerobot.layout import CameraSpec, DepthCoding, state_names  # noqa: E402
from mov3d.demos.lerobot.reader import open_dataset  # noqa: E402
from mov3d.demos.lerobot.writer import LeRobotWriter  # noqa: E402
from mov3d.geometry import camera_from_ros  # noqa: E402

FIX = Path(__file__).parent / "data" / "lerobot"
runner = CliRunner()
K_TEST = np.array([[40.0, 0.0, 23.5], [0.0, 40.0, 15.5], [0.0, 0.0, 1.0]])


def tiny_dataset(root: Path, episodes=((("pick", 0), 12), (("pick", 1), 9), (("place", 0), 10)), fail_at=None):
    """A two-task dataset of mov3d's writer: one 32 x 48 RGB-D camera, random images, depth 0.5 + 0.01 t m."""
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.0, 1.0]
    w = LeRobotWriter(root, 20, [CameraSpec("cam", 32, 48, K_TEST, T)], state_names(2), ["dx", "dy", "dz", "gripper"],
                      sidecar={"sim": "test"})
    for (task, n), length in episodes:
        if w.has(task, n):
            continue
        rng = np.random.default_rng([len(task), n])  # each episode its own draws: a resumed run makes the same
        with w.episode(task, n, length, f"{task} it", {"episode_seed": n}) as ep:
            for t in range(length):
                if (task, n, t) == fail_at:
                    raise KeyboardInterrupt
                ep.add({"cam": rng.integers(0, 255, (32, 48, 3), dtype=np.uint8)},
                       {"cam": np.full((32, 48), 0.5 + 0.01 * t, np.float32)}, rng.normal(size=10), rng.normal(size=4))
    return w, w.finalize()


# -- the format ----------------------------------------------------------------------------------------------------

def test_depth_coding_is_lerobots_quantiser_against_float64():
    c = DepthCoding()
    d = np.linspace(0.02, 9.9, 5001)
    lo, hi = math.log(0.01 + 3.5), math.log(10.0 + 3.5)
    ref = np.clip(np.rint((np.log(d + 3.5) - lo) / (hi - lo) * 4095), 0, 4095)
    codes = c.quantize(d)
    assert np.abs(codes.astype(int) - ref).max() <= 1 and (codes == ref).mean() > 0.999
    back = c.dequantize(codes)
    step = (d + 3.5) * (hi - lo) / 4095
    assert (np.abs(back - d) <= 0.5 * step * 1.01 + 1e-6).all()
    assert c.step_m(1.0) == pytest.approx(1.48e-3, abs=0.01e-3) and c.step_m(0.5) == pytest.approx(1.32e-3, abs=0.01e-3)
    assert c.quantize(np.zeros(3)).tolist() == [0, 0, 0]  # no reading -> code 0


def test_writer_matches_lerobots_own_layout(tmp_path):
    """Every file LeRobot's writer makes, with the same schemas, info keys and video settings."""
    root = tmp_path / "ds"
    _, totals = tiny_dataset(root)
    assert totals == {"episodes": 3, "frames": 31, "tasks": 2}
    ref = FIX / "libero_rgbd"
    mine, theirs = json.loads((root / "meta/info.json").read_text()), json.loads((ref / "meta/info.json").read_text())
    assert set(mine) == set(theirs) and mine["codebase_version"] == "v3.0"
    for k in ("chunks_size", "data_path", "video_path", "data_files_size_in_mb", "video_files_size_in_mb"):
        assert mine[k] == theirs[k]
    assert mine["splits"] == {"train": "0:3"} and mine["total_frames"] == 31 and mine["total_tasks"] == 2
    for key in ("observation.images.cam", "observation.images.cam_depth"):
        ref_key = key.replace(".cam", ".agentview")
        mi, ti = mine["features"][key]["info"], theirs["features"][ref_key]["info"]
        assert set(ti) <= set(mi)
        for k in ti:
            if k not in ("video.height", "video.width", "video.fps", "depth_unit"):
                assert mi[k] == ti[k], (key, k)
    for k in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert mine["features"][k] == theirs["features"][k]
    # data and episode parquet: the same columns and types (the features' columns named alike)
    d_mine = pq.read_schema(root / "data/chunk-000/file-000.parquet")
    d_theirs = pq.read_schema(ref / "data/chunk-000/file-000.parquet")
    assert [(f.name, str(f.type).split("[")[0]) for f in d_mine] == [(f.name, str(f.type).split("[")[0]) for f in d_theirs]
    e_mine = pq.read_schema(root / "meta/episodes/chunk-000/file-000.parquet")
    e_theirs = pq.read_schema(ref / "meta/episodes/chunk-000/file-000.parquet")
    norm = lambda s: {(f.name.replace(".cam", ".agentview"), str(f.type)) for f in s}  # noqa: E731
    assert norm(e_mine) == norm(e_theirs)
    tasks = pq.read_table(root / "meta/tasks.parquet").to_pandas()
    assert tasks.index.name == "task" and list(tasks.index) == ["pick it", "place it"]
    assert list(tasks["task_index"]) == [0, 1]
    # indices: global and contiguous; the statistics' shapes LeRobot expects
    rows = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [(r["episode_index"], r["dataset_from_index"], r["dataset_to_index"], r["data/chunk_index"],
             r["data/file_index"]) for r in rows] == [(0, 0, 12, 0, 0), (1, 12, 21, 0, 1), (2, 21, 31, 1, 0)]
    d2 = pq.read_table(root / "data/chunk-001/file-000.parquet").to_pydict()
    assert d2["episode_index"] == [2] * 10 and d2["index"] == list(range(21, 31)) and d2["task_index"] == [1] * 10
    stats = json.loads((root / "meta/stats.json").read_text())
    assert np.asarray(stats["observation.images.cam"]["mean"]).shape == (3, 1, 1)
    dm = stats["observation.images.cam_depth"]
    assert np.asarray(dm["mean"]).shape == (1, 1, 1) and 0.5 <= dm["min"][0][0][0] <= dm["max"][0][0][0] <= 0.62
    assert stats["observation.state"]["count"] == [31] and len(stats["observation.state"]["q50"]) == 10


def test_writer_resumes_to_the_same_bytes(tmp_path):
    tiny_dataset(tmp_path / "straight")
    with pytest.raises(KeyboardInterrupt):
        tiny_dataset(tmp_path / "killed", fail_at=("pick", 1, 4))  # killed inside episode 1
    assert not list((tmp_path / "killed").rglob("file-001.mp4"))  # no partial video under its name
    w, _ = tiny_dataset(tmp_path / "killed")
    assert w.has("pick", 1)
    files = sorted(p.relative_to(tmp_path / "straight") for p in (tmp_path / "straight").rglob("*") if p.is_file())
    again = sorted(p.relative_to(tmp_path / "killed") for p in (tmp_path / "killed").rglob("*") if p.is_file())
    assert files == again
    for f in files:
        assert (tmp_path / "straight" / f).read_bytes() == (tmp_path / "killed" / f).read_bytes(), f


def test_reader_gives_back_what_was_written(tmp_path):
    tiny_dataset(tmp_path / "ds")
    src = open_dataset(tmp_path / "ds")
    assert src.cameras() == ["cam"] and src.depth_key("cam") == "observation.images.cam_depth"
    ep = src.episodes[1]
    rows = src.rows(ep, ["observation.state", "action"])
    assert rows["observation.state"].shape == (9, 10) and rows["action"].shape == (9, 4)
    depth = src.frames(ep, "observation.images.cam_depth", [0, 8])
    assert np.abs(depth[8] - 0.58).max() < 1e-3 and np.abs(depth[0] - 0.50).max() < 1e-3


# -- LeRobot's own datasets in ----------------------------------------------------------------------------------------

def _truth(name):
    return json.loads((FIX / f"{name}.truth.json").read_text())


def _check_against_truth(out: Path, truth: dict, rule_keys=True):
    eps = [read_episode(f) for f in episode_folders(out)]
    assert len(eps) == truth["episodes"]
    K_mov3d, E = camera_from_ros(np.array(truth["K"]), np.array(truth["T_base_optical"]))
    for e, ep in enumerate(eps):
        poses, is_open = np.array(truth["poses"][e]), np.array(truth["open"][e])
        stored = [0] + [k + 1 for k in keyframe_indices(poses[1:, :3, 3], is_open[1:])]
        assert ep.meta["frame_indices"] == stored and len(stored) >= 3
        for fr, i in zip(ep.frames, stored):
            np.testing.assert_allclose(fr.gripper_pose[:3], poses[i, :3, 3], atol=2e-6)
            from scipy.spatial.transform import Rotation

            R = Rotation.from_quat(fr.gripper_pose[3:]).as_matrix()
            np.testing.assert_allclose(R, poses[i, :3, :3], atol=2e-6)
            assert fr.gripper_open == is_open[i]
            cam = fr.cameras["camera"]
            np.testing.assert_allclose(cam["intrinsics"], K_mov3d, atol=1e-9)
            np.testing.assert_allclose(cam["extrinsics"], E, atol=1e-6)
            v, u = np.mgrid[0:24, 0:32]
            want = (600 + 2 * u + v + 10 * i) / 1000.0
            assert np.abs(cam["depth"] - want).max() < 2.1e-3  # 12-bit log codes: half a code, 1.1 mm at 1 m
            want_rgb = np.stack([np.full((24, 32), 5 * i), 40 + 6 * u, 30 + 8 * v], -1)
            assert np.abs(cam["rgb"].astype(int) - want_rgb).mean() < 6.0  # AV1 at CRF 30, or PNG exactly
    return eps


def test_import_libero_port_with_depth_calibration_and_intrinsics(tmp_path):
    truth = _truth("libero_rgbd")
    o = LeRobotImportOptions(pose="pos-axisangle", gripper="gripper_left", intrinsics="30 30 15.5 11.5",
                             calibration=FIX / "libero_rgbd.calib")
    s = import_lerobot(FIX / "libero_rgbd", tmp_path / "out", "cube", options=o)
    assert s.episodes == 3 and s.failures == [] and s.frames == 120
    assert "easy_handeye2: base_link -> camera_link" in s.header and "pos-axisangle" in s.header
    eps = _check_against_truth(tmp_path / "out", truth)
    assert eps[0].description == truth["task"] and eps[0].meta["source"] == "lerobot"
    again = import_lerobot(FIX / "libero_rgbd", tmp_path / "out", "cube", options=o)  # a rerun imports nothing
    assert again.episodes == 0 and len(again.skipped) == 3


def test_import_images_dataset_with_a_quaternion_pose(tmp_path):
    o = LeRobotImportOptions(pose="pos-quat-wxyz", intrinsics="30 30 15.5 11.5", calibration=FIX / "libero_rgbd.calib")
    s = import_lerobot(FIX / "images_rgbd", tmp_path / "out", "cube", options=o)
    assert s.episodes == 2 and "gripper: observation.state gripper" in s.header
    _check_against_truth(tmp_path / "out", _truth("images_rgbd"))


@pytest.mark.parametrize("args, names", [
    (["rgb_only"], ["depth"]),
    (["libero_rgbd"], ["--pose"]),
    (["libero_rgbd", "--pose", "pos-axisangle"], ["--gripper", "gripper_left", "gripper_right"]),
    (["libero_rgbd", "--pose", "pos-axisangle", "--gripper", "gripper_left"], ["--intrinsics"]),
    (["libero_rgbd", "--pose", "pos-axisangle", "--gripper", "gripper_left", "--intrinsics", "30 30 15.5 11.5"],
     ["--calibration"]),
    (["libero_rgbd", "--camera", "wrist"], ["wrist", "agentview"]),
    (["libero_rgbd", "--pose", "pos-axisangle", "--pose-at", "4"], ["--pose-at 4", "8"]),
    (["libero_rgbd", "--color-topic", "/x"], ["--color-topic"]),
])
def test_what_cannot_be_read_is_one_line(tmp_path, args, names):
    r = runner.invoke(cli, ["demos", "import", str(FIX / args[0]), *args[1:], "--out", str(tmp_path / "o"), "--task", "t"])
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error: "), r.output
    assert all(n in lines[0] for n in names), lines[0]
    assert not (tmp_path / "o").exists()


def test_unreadable_episode_is_a_failure_row_and_the_others_import(tmp_path):
    tiny_dataset(tmp_path / "ds")
    bad = tmp_path / "ds/videos/observation.images.cam_depth/chunk-000/file-001.mp4"
    bad.write_bytes(bad.read_bytes()[: len(bad.read_bytes()) // 3])  # truncated
    s = import_lerobot(tmp_path / "ds", tmp_path / "out", "t", options=LeRobotImportOptions(gripper="action:3"))
    assert [n for _, n, _, _ in s.imported] == [0, 1] and len(s.failures) == 1
    assert s.failures[0]["path"].endswith("episode_000001") and s.failures[0]["stage"] == "import"
    rows = pq.read_table(tmp_path / "out/failures.parquet").to_pylist()
    assert len(rows) == 1 and rows[0]["source"] == "lerobot"
    assert any("1 recordings failed" in ln for ln in s.lines())


# -- the round trip ------------------------------------------------------------------------------------------------

def _base_origin(ep_folder: Path, camera: str | None, tmp: Path) -> tuple:
    from mov3d.demos.show import show_episode

    return show_episode(ep_folder, tmp / f"{ep_folder.name}-{camera}.png", camera).origin_pixel


@pytest.mark.parametrize("sim, task", [("metaworld", "reach-v3"), pytest.param("robosuite", "LiftBar", marks=pytest.mark.slow)])
def test_round_trip_generate_as_lerobot_then_import(tmp_path, sim, task):
    if sim == "robosuite":
        pytest.importorskip("robosuite")
    from mov3d.sim.generate import generate_demos

    D, L = tmp_path / "D", tmp_path / "L"
    s = generate_demos([task], 2, D, seed=0, sim=sim, as_lerobot=L, size=64)
    assert s.lerobot_episodes == 2 and s.lerobot_totals["episodes"] == 2
    info = json.loads((L / "meta/info.json").read_text())
    native = [read_episode(f) for f in episode_folders(D)]
    from mov3d.sim.episodes import SETTLE_STEPS

    lengths = [r["length"] for r in pq.read_table(L / "meta/episodes/chunk-000/file-000.parquet").to_pylist()]
    assert lengths == [ep.meta["success_step"] + SETTLE_STEPS + 2 for ep in native]  # every step, and the end state
    assert info["total_frames"] == sum(lengths) >= 10 * sum(len(ep.keyframes) for ep in native)
    assert info["features"]["observation.images.corner_depth" if sim == "metaworld" else
                            "observation.images.agentview_depth"]["info"]["is_depth_map"] is True
    assert len(info["features"]["observation.state"]["names"]) >= 8
    rerun = generate_demos([task], 2, D, seed=0, sim=sim, as_lerobot=L, size=64)  # resumable: nothing rewritten
    assert rerun.lerobot_episodes == 0 and rerun.skipped == 2
    if sim == "metaworld":  # the keyframe episodes are those of a run without --as-lerobot, byte for byte
        generate_demos([task], 2, tmp_path / "plain", seed=0, sim=sim, size=64)
        for f in sorted(p for p in D.rglob("*") if p.is_file()):
            assert f.read_bytes() == (tmp_path / "plain" / f.relative_to(D)).read_bytes(), f
    cams = native[0].meta["cameras"]
    for camera in cams:
        out = tmp_path / f"B-{camera}"
        imp = import_lerobot(L, out, task, options=LeRobotImportOptions(camera=camera))
        assert imp.episodes == 2 and imp.failures == []
        for ep_d, folder in zip(native, episode_folders(out)):
            ep_b = read_episode(folder)
            P = np.array([ep_d.frames[k].gripper_pose[:3] for k in ep_d.keyframes])
            Q = np.array([ep_b.frames[k].gripper_pose[:3] for k in ep_b.keyframes])
            assert len(P) == len(Q) and np.abs(P - Q).max() < 5e-3
            assert [ep_d.frames[k].gripper_open for k in ep_d.keyframes] == [ep_b.frames[k].gripper_open for k in ep_b.keyframes]
            a, b = _base_origin(ep_d.folder, camera, tmp_path), _base_origin(folder, None, tmp_path)
            assert a is not None and np.abs(np.subtract(a, b)).max() <= 2.0, (camera, a, b)
    # the keyframe rule over the dense frames (no declared keyframes): Meta-World's native keyframes are the rule's
    ruled = import_lerobot(L, tmp_path / "R", task, options=LeRobotImportOptions(keyframes="pause"))
    for ep_d, folder in zip(native, episode_folders(tmp_path / "R")):
        ep_b = read_episode(folder)
        assert abs(len(ep_b.keyframes) - len(ep_d.keyframes)) <= 1
        if sim == "metaworld":
            assert ep_b.meta["keyframe_steps"] == ep_d.meta["keyframe_steps"]


def test_export_of_a_camera_subset_resized_without_depth(tmp_path):
    """--lerobot-cameras / --lerobot-size / --no-lerobot-depth: the peers' dataset. The intrinsics scale with the
    image (a point's pixel in the resized image is its pixel in the full one, scaled), depth features are gone."""
    from mov3d.geometry import camera_to_ros
    from mov3d.sim.generate import LeRobotExport, generate_demos

    export = LeRobotExport(("corner2",), 32, False)
    generate_demos(["reach-v3"], 1, tmp_path / "D", seed=0, as_lerobot=tmp_path / "L", size=64, lerobot_export=export)
    info = json.loads((tmp_path / "L/meta/info.json").read_text())
    cams = [k for k in info["features"] if k.startswith("observation.images.")]
    assert cams == ["observation.images.corner2"] and info["features"][cams[0]]["shape"] == [32, 32, 3]
    ep = read_episode(next(episode_folders(tmp_path / "D")))
    K_full, T_full = camera_to_ros(ep.frames[0].cameras["corner2"]["intrinsics"], ep.frames[0].cameras["corner2"]["extrinsics"])
    K_small = np.array(info["features"][cams[0]]["info"]["camera.intrinsics"])
    np.testing.assert_allclose(info["features"][cams[0]]["info"]["camera.extrinsics"], T_full, atol=1e-9)
    p = np.array([0.3, 0.2, 1.5])  # a point in the optical frame
    uv_full, uv_small = (K_full @ p)[:2] / p[2], (K_small @ p)[:2] / p[2]
    np.testing.assert_allclose((uv_small + 0.5), (uv_full + 0.5) * 32 / 64, atol=1e-9)  # pixel edges scale
    src = open_dataset(tmp_path / "L")
    img = src.frames(src.episodes[0], cams[0], [0])[0]
    full = ep.frames[0].cameras["corner2"]["rgb"].astype(float)
    area = full.reshape(32, 2, 32, 2, 3).mean(axis=(1, 3))
    assert img.shape == (32, 32, 3) and np.abs(img - area).mean() < 8.0  # area resize, then AV1
    with pytest.raises(Exception, match="--lerobot-cameras nosuch"):
        generate_demos(["reach-v3"], 1, tmp_path / "D", seed=0, as_lerobot=tmp_path / "L2", size=64,
                       lerobot_export=LeRobotExport(("nosuch",)))


# -- the lerobot policy kind (its worker runs in LeRobot's venv: make test-lerobot trains and evaluates one) --------

def test_worker_messages_round_trip_without_pickle():
    import io as _io

    from mov3d.policy.lerobot_worker import read_message, write_message

    buf = _io.BytesIO()
    arrays = {"observation.images.cam": np.arange(24, dtype=np.uint8).reshape(2, 4, 3),
              "observation.state": np.linspace(0, 1, 10).astype(np.float32)}
    write_message(buf, {"op": "act", "task": "pick it"}, arrays)
    write_message(buf, {"op": "close"})
    buf.seek(0)
    header, got = read_message(buf)
    assert header["op"] == "act" and header["task"] == "pick it" and list(got) == list(arrays)
    for k in arrays:
        assert got[k].dtype == arrays[k].dtype and (got[k] == arrays[k]).all()
    assert read_message(buf)[0]["op"] == "close" and read_message(buf)[0] is None
    bad = _io.BytesIO()
    np.save(bad, np.array([{"a": 1}], dtype=object), allow_pickle=True)  # an object array: refused on read
    framed = _io.BytesIO()
    head = json.dumps({"op": "act", "arrays": [["x", len(bad.getvalue())]]}).encode()
    framed.write(len(head).to_bytes(4, "big") + head + bad.getvalue())
    framed.seek(0)
    with pytest.raises(ValueError):
        read_message(framed)


def _fake_lerobot_run(root: Path, dataset: Path, state: bool = True) -> Path:
    """What lerobot-train writes, as far as mov3d reads it: checkpoints/last/pretrained_model/{config.json,
    train_config.json, model.safetensors}."""
    pm = root / "checkpoints" / "last" / "pretrained_model"
    pm.mkdir(parents=True)
    inputs = {"observation.images.cam": {"type": "VISUAL", "shape": [3, 32, 32]}}
    if state:
        inputs["observation.state"] = {"type": "STATE", "shape": [10]}
    (pm / "config.json").write_text(json.dumps({"type": "act", "input_features": inputs,
                                                "output_features": {"action": {"type": "ACTION", "shape": [4]}}}))
    (pm / "train_config.json").write_text(json.dumps({"dataset": {"root": str(dataset)}}))
    (pm / "model.safetensors").write_bytes(b"weights")
    (root / "mov3d-train.json").write_text(json.dumps({"train_seed": 2, "train_cpu_s": 123.0, "steps": 5}))
    return root


def test_lerobot_policy_reads_what_it_was_trained_on(tmp_path):
    from mov3d.errors import Mov3dError
    from mov3d.policy.lerobot import LeRobotPolicy, pretrained_dir
    from mov3d.sim.base import CameraFrame
    from mov3d.sim.policies import parse_policy

    tiny_dataset(tmp_path / "ds")
    run = _fake_lerobot_run(tmp_path / "run", tmp_path / "ds")
    p = LeRobotPolicy(run)
    assert p.control == "dense" and p.cameras == ("cam",) and p.size == 32 and p.type == "act"
    assert p.tasks == ("pick", "place") and p.task_text("place") == "place it" and p.run == run
    assert p.meta["demos"]["seeds"] == {"pick": [[None, 0], [None, 1]], "place": [[None, 0]]}
    assert pretrained_dir(run / "checkpoints" / "last") == pretrained_dir(run) == p.pretrained
    frame = CameraFrame("cam", np.full((64, 64, 3), 7, np.uint8), np.ones((64, 64), np.float32), np.eye(3), np.eye(4))
    obs = p.observation([frame], np.arange(10))
    assert obs["observation.images.cam"].shape == (32, 32, 3) and obs["observation.state"].dtype == np.float32
    with pytest.raises(Mov3dError, match="renders"):
        p.observation([CameraFrame("other", frame.rgb, frame.depth, np.eye(3), np.eye(4))], np.arange(10))
    assert parse_policy(f"lerobot:{run}").kind == "lerobot" and not parse_policy(f"lerobot:{run}").control
    with pytest.raises(Mov3dError, match="no LeRobot policy"):
        LeRobotPolicy(tmp_path)
    (run / "checkpoints/last/pretrained_model/train_config.json").write_text(json.dumps({"dataset": {"root": "/nowhere"}}))
    with pytest.raises(Mov3dError, match="does not name a dataset"):
        LeRobotPolicy(run)


def test_a_lerobot_spec_sets_config_fields_before_the_policy_loads(tmp_path, monkeypatch):
    """``lerobot:RUN:F=V+F=V``: the fields (JSON values where they parse) reach the worker's load request; a malformed
    field is one line; a plain ``lerobot:RUN`` (a path with colons too) has none."""
    import mov3d.policy.lerobot as lr
    from mov3d.errors import Mov3dError
    from mov3d.sim.policies import parse_policy

    spec = parse_policy("lerobot:/a/run:num_inference_steps=10+noise_scheduler_type=DDIM+clip_sample=true")
    assert spec.run == Path("/a/run") and spec.overrides == (
        ("num_inference_steps", 10), ("noise_scheduler_type", "DDIM"), ("clip_sample", True))
    plain = parse_policy("lerobot:/a/b:c/run")
    assert plain.overrides == () and plain.run == Path("/a/b:c/run")
    with pytest.raises(Mov3dError, match="takes config fields"):
        parse_policy("lerobot:/a/run:num steps=10")
    tiny_dataset(tmp_path / "ds")
    p = lr.LeRobotPolicy(_fake_lerobot_run(tmp_path / "run", tmp_path / "ds"), {"num_inference_steps": 10})
    sent = []
    monkeypatch.setenv("MOV3D_LEROBOT_PYTHON", sys.executable)  # no .venv-lerobot needed: Popen is faked
    monkeypatch.setattr(lr.subprocess, "Popen", lambda *a, **k: object())  # no worker: the request is recorded
    monkeypatch.setattr(p, "_call", lambda header, arrays=None: (sent.append(header), ({"ok": True}, {}))[1])
    p._start()
    p._proc = None  # nothing to close
    assert sent[0]["op"] == "load" and sent[0]["overrides"] == {"num_inference_steps": 10}


def test_the_worker_answers_its_cpu_time_and_an_unknown_op_without_dying():
    """The worker (run here by mov3d's own interpreter: these ops import no lerobot) answers ``cpu`` with its CPU
    seconds, an unknown op with one error line, and ends on ``close``."""
    import subprocess
    import sys

    from mov3d.policy import lerobot_worker as lw

    proc = subprocess.Popen([sys.executable, lw.__file__], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    try:
        lw.write_message(proc.stdin, {"op": "cpu"})
        reply, _ = lw.read_message(proc.stdout)
        assert reply["ok"] and 0 < reply["cpu_s"] < 60
        lw.write_message(proc.stdin, {"op": "fly"})
        reply, _ = lw.read_message(proc.stdout)
        assert not reply["ok"] and "unknown op 'fly'" in reply["error"]
        lw.write_message(proc.stdin, {"op": "close"})
        assert proc.wait(timeout=30) == 0
    finally:
        proc.kill()

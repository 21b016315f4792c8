"""ROS bag recordings -> mov3d episodes (mov3d.demos.ros), on bags written by mov3d.demos.bagfile: the synthetic
recordings of tests/recordings.py, whose truth is computed independently of mov3d's camera conventions."""

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from recordings import (DT, H, K_ROS, N, T0, T_BASE_LINK, W, WAYPOINTS, check_episode, depth_of,  # noqa: E402
                        episode, frame_numbers, record, recorded_rests, rgb_of)
from scipy.spatial.transform import Rotation  # noqa: E402

from mov3d.demos.bagfile import RecordingWriter  # noqa: E402
from mov3d.demos.format import read_episode  # noqa: E402
from mov3d.demos.keyframes import keyframe_indices  # noqa: E402
from mov3d.demos.ros import ImportOptions, TfBuffer, import_recordings, pair_stamps, read_frame  # noqa: E402
from mov3d.geometry import make_transform  # noqa: E402
from mov3d.errors import Mov3dError  # noqa: E402


# -- containers ------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("storage", ["mcap", "sqlite3", "ros1"])
def test_import_reproduces_keyframes_poses_and_world_points(tmp_path, storage):
    rec = tmp_path / ("rec.bag" if storage == "ros1" else "rec")
    truth = record(rec, storage)
    s = import_recordings([rec], tmp_path / "out", "pick")
    assert [(r, n, f) for r, n, f, _ in s.imported] == [(str(rec), 0, N)]
    assert s.failures == [] and sum(s.dropped.values()) == 0
    ep, meta = check_episode(tmp_path / "out", truth)
    assert meta["source"] == "rosbag" and meta["recording"] == str(rec) and meta["recording_name"] == rec.name
    assert meta["camera_pose"] == "tf" and meta["gripper"] == "joint panda_finger_joint1"
    assert meta["counts"]["frames"] == N and meta["options"]["ee_frame"] == "tool0"
    K = ep.frames[0].cameras["camera"]["intrinsics"]
    np.testing.assert_allclose(K, K_ROS + [[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]])  # mov3d: pixel centres at +0.5
    assert any("episode0" in line and f"{N} frames" in line for line in s.lines())


def test_writer_is_deterministic(tmp_path):
    for parent in ("a", "b"):
        record(tmp_path / parent / "rec", n=5)
    for name in ("rec.mcap", "metadata.yaml"):
        assert (tmp_path / "a" / "rec" / name).read_bytes() == (tmp_path / "b" / "rec" / name).read_bytes()


# -- images ----------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("enc", ["bgr8", "png", "jpeg"])
def test_colour_encodings(tmp_path, enc):
    truth = record(tmp_path / "rec", color_enc=enc, n=30)
    import_recordings([tmp_path / "rec"], tmp_path / "out", "pick")
    ep, meta = episode(tmp_path / "out")
    assert meta["color_topic"].endswith("/compressed") == (enc != "bgr8")
    for fr, k in zip(ep.frames, frame_numbers(meta)):
        err = np.abs(fr.cameras["camera"]["rgb"].astype(int) - rgb_of(k))
        assert (err.max(), err.mean()) <= ((12, 2.0) if enc == "jpeg" else (0, 0)), (enc, err.max(), err.mean())
    np.testing.assert_array_equal(read_frame(tmp_path / "rec").rgb.shape, (H, W, 3))
    assert truth["stamps"][frame_numbers(meta)[0]] == meta["stamps_ns"][0]


@pytest.mark.parametrize("enc", ["16UC1", "32FC1"])
def test_depth_encodings_and_holes(tmp_path, enc):
    truth = record(tmp_path / "rec", depth_enc=enc, holes=True)
    import_recordings([tmp_path / "rec"], tmp_path / "out", "pick")
    ep, meta = check_episode(tmp_path / "out", truth, holes=True)
    d = ep.frames[0].cameras["camera"]["depth"]
    assert (d[::5, ::7] == 0).all() and np.isfinite(d).all()
    raw = read_frame(tmp_path / "rec").depth  # decoded, before the episode's depth packing
    assert (raw[::5, ::7] == 0).all() and np.isfinite(raw).all()
    np.testing.assert_allclose(d[1:, 1:][d[1:, 1:] > 0], depth_of(0)[1:, 1:][d[1:, 1:] > 0], atol=2e-6)


def test_depth_scale_for_other_units(tmp_path):
    record(tmp_path / "rec", n=30)  # 16UC1 millimetres, read as if in units of 0.5 mm
    fr = read_frame(tmp_path / "rec", options=ImportOptions(depth_scale=0.0005))
    np.testing.assert_allclose(fr.depth, depth_of(0) / 2, atol=1e-6)


def test_size_mismatch_suggests_aligned_depth(tmp_path):
    with RecordingWriter(tmp_path / "rec") as w:
        w.camera_info(T0, K_ROS, W, H)
        w.color(T0, rgb_of(0))
        w.depth(T0, np.ones((H + 2, W + 4)))
        w.tf(T0, "base_link", "camera_color_optical_frame", np.eye(4), static=True)
    with pytest.raises(Mov3dError, match=r"36x26.*32x24.*aligned_depth_to_color"):
        read_frame(tmp_path / "rec")


# -- time ------------------------------------------------------------------------------------------------------------

def test_header_stamps_not_receipt_times(tmp_path):
    """Every message arrives 0.3-0.31 s late; tf, gripper and pairing must follow the header stamps. Joint states
    are stamped 10 ms before their image: a frame's gripper state is the latest reading at or before its stamp."""
    truth = record(tmp_path / "rec", receipt_delay_ns=300_000_000, gripper_offset_ns=-10_000_000)
    s = import_recordings([tmp_path / "rec"], tmp_path / "out", "pick")
    assert s.dropped["unpaired"] == s.dropped["no_pose"] == 0
    check_episode(tmp_path / "out", truth)


def test_skew_pairing_drops_and_tf_range_are_counted(tmp_path):
    """Depth 5 ms after colour pairs; frames 3 and 7 have no depth, one depth image has no colour, frames 0-1
    precede the first tool0 transform: 2 + 1 unpaired, 2 without a pose; the rest pair with their own depth."""
    truth = record(tmp_path / "rec", skip_depth=(3, 7), extra_depth=(T0 + N * DT + 10**9,), tf_from=2)
    s = import_recordings([tmp_path / "rec"], tmp_path / "out", "pick")
    assert (s.dropped["unpaired"], s.dropped["no_pose"], s.dropped["no_gripper"]) == (3, 2, 0)
    kept = [k for k in range(N) if k not in (0, 1, 3, 7)]
    assert s.imported[0][2] == len(kept)
    ep, meta = check_episode(tmp_path / "out", truth, kept=kept)  # depth of frame k (600 + 10k mm) with colour k
    assert meta["counts"]["unpaired_color"] == 2 and meta["counts"]["unpaired_depth"] == 1
    assert "3 unpaired colour/depth images" in "\n".join(s.lines())
    # too tight a tolerance pairs nothing: no usable frame is a failure row, not a crash
    s = import_recordings([tmp_path / "rec"], tmp_path / "out2", "pick", options=ImportOptions(max_skew=0.001))
    assert s.imported == [] and s.failures[0]["error_type"] == "empty"


def test_pair_stamps_nearest_one_to_one():
    a = np.array([0, 100, 200, 300])
    b = np.array([205, 95, 10, 1000, 110])
    assert pair_stamps(a, b, 20) == [(0, 2), (1, 1), (2, 0)]  # 110 loses 100 to 95, nearer


def test_tf_buffer_interpolates_and_walks_up_the_tree():
    tf = TfBuffer()
    tf.add("world", "base_link", make_transform([1, 0, 0], [0, 0, 0, 1]), static=True)
    tf.add("base_link", "tool0", make_transform([0, 0, 0], [0, 0, 0, 1]), stamp=0)
    tf.add("base_link", "tool0", make_transform([0, 0, 1], Rotation.from_euler("z", 90, degrees=True).as_quat()),
           stamp=100)
    T = tf.lookup("world", "tool0", 25)
    np.testing.assert_allclose(T[:3, 3], [1, 0, 0.25], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_matrix(T[:3, :3]).as_euler("zyx", degrees=True), [22.5, 0, 0],
                               atol=1e-9)
    np.testing.assert_allclose(tf.lookup("tool0", "world", 25) @ T, np.eye(4), atol=1e-12)  # the inverse direction
    assert tf.lookup("world", "tool0", 101) is None and tf.lookup("world", "tool0", -1) is None
    assert "camera" in tf.gap("world", "camera")


def test_wrist_camera_is_looked_up_per_frame(tmp_path):
    truth = record(tmp_path / "rec", wrist=True)
    import_recordings([tmp_path / "rec"], tmp_path / "out", "pick")
    ep, _ = check_episode(tmp_path / "out", truth)
    assert not np.allclose(ep.frames[0].cameras["camera"]["extrinsics"], ep.frames[-1].cameras["camera"]["extrinsics"])


# -- rests -----------------------------------------------------------------------------------------------------------

def test_a_jittered_recording_resting_at_each_waypoint_gives_one_keyframe_per_rest(tmp_path):
    """As a Franka FR3 with a D435 records it: JPEG colour, depth stamped 7 ms after colour, tool0 jittering by
    0.2 mm per axis, at rest 0.5 s at the start and 0.3-0.6 s at each of 4 waypoints, the gripper closing in the
    second rest and opening in the fourth: 4 or 5 keyframes, none at the start pose, each waypoint within 5 mm of one,
    the gripper's changes where it acted."""
    pos, grip, spans = recorded_rests((0.3, 0.6), ("normal", 2e-4), seed=3, waypoints=WAYPOINTS[:4], close=(1, 3))
    truth = record(tmp_path / "rec", color_enc="jpeg", depth_offset_ns=7_000_000, path_of=(pos, grip))
    s = import_recordings([tmp_path / "rec"], tmp_path / "out", "pick")
    ep, meta = episode(tmp_path / "out")
    targets = np.array([fr.gripper_pose[:3] for fr in ep.frames[1:]])  # [K, 3] the keyframes' positions
    assert len(targets) in (4, 5) and s.imported[0][3] == len(targets) and sum(s.dropped.values()) == 0
    assert np.linalg.norm(targets - pos[0], axis=1).min() > 0.005  # none at the start pose
    assert max(np.linalg.norm(targets - w, axis=1).min() for w in WAYPOINTS[:4]) < 0.005
    states = [ep.frames[0].gripper_open] + [fr.gripper_open for fr in ep.frames[1:]]
    assert states[:5] == [1.0, 1.0, 0.0, 0.0, 1.0]  # closed at the second rest, open again at the fourth
    np.testing.assert_allclose(targets[:4], truth["ee"][[k + 1 for k in meta["keyframe_steps"][:4]], :3, 3], atol=1e-9)


# -- gripper ---------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("gripper,options", [
    ("robotiq", ImportOptions(gripper_closes_increasing=True)),
    ("bool", ImportOptions(gripper_topic="/gripper/closed")),
    ("joint", ImportOptions(gripper_joint="panda_finger_joint1", gripper_threshold=0.01)),
])
def test_gripper_sources(tmp_path, gripper, options):
    truth = record(tmp_path / "rec", gripper=gripper)
    import_recordings([tmp_path / "rec"], tmp_path / "out", "pick", options=options)
    check_episode(tmp_path / "out", truth, points=False)


def test_noisy_finger_reads_as_the_truth_and_an_idle_one_as_open(tmp_path):
    """panda_finger_joint1 with 0.5 mm of encoder noise: the states (and so the keyframes) are the truth's, one close;
    a finger resting at 0.02 m with the same noise is one state for the whole recording, no gripper keyframe."""
    truth = record(tmp_path / "rec", gripper_noise=5e-4)
    import_recordings([tmp_path / "rec"], tmp_path / "out", "pick")
    _, meta = check_episode(tmp_path / "out", truth, points=False)
    assert meta["gripper_flips"] == 1 and not meta["gripper_idle"] and len(meta["gripper_band"]) == 2
    truth = record(tmp_path / "idle", gripper="idle", gripper_noise=5e-4)
    import_recordings([tmp_path / "idle"], tmp_path / "out2", "pick")
    ep, meta = episode(tmp_path / "out2")
    assert meta["gripper_idle"] and meta["gripper_flips"] == 0 and meta["gripper_threshold"] is None
    assert all(fr.gripper_open == 1.0 for fr in ep.frames)
    assert meta["keyframe_steps"] == keyframe_indices(truth["ee"][1:, :3, 3], np.ones(N - 1))


def test_gripper_joint_ambiguous_or_absent(tmp_path):
    with RecordingWriter(tmp_path / "rec") as w:
        for k in range(3):
            w.camera_info(T0 + k, K_ROS, W, H)
            w.color(T0 + k, rgb_of(0))
            w.depth(T0 + k, depth_of(0))
            w.tf(T0 + k, "base_link", "camera_color_optical_frame", np.eye(4), static=True)
            w.tf(T0 + k, "base_link", "tool0", np.eye(4))
            w.joint_state(T0 + k, ["panda_finger_joint1", "panda_finger_joint2", "panda_joint1"], [0.04, 0.04, 0])
    with pytest.raises(Mov3dError, match="several.*panda_finger_joint1, panda_finger_joint2.*--gripper-joint"):
        import_recordings([tmp_path / "rec"], tmp_path / "out", "pick")
    with pytest.raises(Mov3dError, match="no joint hand.*panda_joint1"):
        import_recordings([tmp_path / "rec"], tmp_path / "out", "pick", options=ImportOptions(gripper_joint="hand"))


# -- placing the camera ----------------------------------------------------------------------------------------------

def test_no_camera_pose_names_the_missing_frames(tmp_path):
    record(tmp_path / "rec", camera_tf="none", n=5)
    with pytest.raises(Mov3dError, match=r"camera_color_optical_frame is not in the tf tree.*--calibration FILE"):
        import_recordings([tmp_path / "rec"], tmp_path / "out", "pick")
    record(tmp_path / "rec2", camera_tf="link_only", n=5)  # camera_link -> optical, but nothing joins base_link
    with pytest.raises(Mov3dError, match=r"separate tf trees.*--calibration FILE"):
        read_frame(tmp_path / "rec2")
    with pytest.raises(Mov3dError, match=r"end effector flange: flange is not in the tf tree"):
        import_recordings([tmp_path / "rec2"], tmp_path / "o", "pick",
                          options=ImportOptions(ee_frame="flange", calibration=_calibration_file(tmp_path)))


def _calibration_file(tmp_path):
    cal = tmp_path / "cal.txt"
    np.savetxt(cal, T_BASE_LINK)
    return cal


# -- bad input -------------------------------------------------------------------------------------------------------

def test_missing_topic_names_it_and_lists_the_topics(tmp_path):
    record(tmp_path / "rec", topics=("color", "info"), n=5)
    with pytest.raises(Mov3dError) as e:
        import_recordings([tmp_path / "rec"], tmp_path / "out", "pick")
    msg = str(e.value)
    assert "/camera/camera/aligned_depth_to_color/image_raw is not in the recording" in msg
    assert "/camera/camera/color/image_raw (sensor_msgs/msg/Image)" in msg and "/joint_states" in msg
    assert "--depth-topic" in msg
    with pytest.raises(Mov3dError, match="colour topic /cam/rgb is not in the recording"):
        read_frame(tmp_path / "rec", options=ImportOptions(color_topic="/cam/rgb"))


def test_truncated_recording_is_a_failure_row_and_reruns_resume(tmp_path):
    import pyarrow.parquet as pq

    recs = tmp_path / "recs"
    for name in ("a", "b", "c"):
        record(recs / name, n=30)
    with open(recs / "b" / "b.mcap", "r+b") as f:
        f.truncate((recs / "b" / "b.mcap").stat().st_size // 2)
    out = tmp_path / "out"
    given = [recs / "c", recs / "b", recs / "a"]
    s = import_recordings(given, out, "pick")
    assert [(Path(r).name, n) for r, n, *_ in s.imported] == [("a", 0), ("c", 1)]  # sorted order
    rows = pq.read_table(out / "failures.parquet").to_pylist()
    assert [(r["path"], r["source"], r["stage"]) for r in rows] == [(str(recs / "b"), "rosbag", "import")]
    assert rows[0]["error_type"] and rows[0]["message"]
    lines = "\n".join(s.lines())
    assert f"failed: {recs / 'b'}" in lines and "failures.parquet" in lines

    s = import_recordings(given, out, "pick")  # a rerun: nothing new
    assert s.imported == [] and sorted(n for _, n in s.skipped) == [0, 1] and len(s.failures) == 1
    assert "2 already imported" in "\n".join(s.lines())
    assert sorted(p.name for p in (out / "pick" / "all_variations" / "episodes").iterdir()) == ["episode0", "episode1"]

    shutil.rmtree(recs / "b")
    record(recs / "b", n=30)  # repaired: the next episode number, and its failure row goes
    s = import_recordings(given, out, "pick")
    assert [(Path(r).name, n) for r, n, *_ in s.imported] == [("b", 2)] and s.failures == []
    assert pq.read_table(out / "failures.parquet").num_rows == 0


def test_progress_counts_messages(tmp_path):
    class Count:
        total = done = 0

        def set_total(self, n):
            self.total = n

        def update(self, n=1):
            self.done += n

    record(tmp_path / "rec", n=10)
    p = Count()
    import_recordings([tmp_path / "rec"], tmp_path / "out", "pick", progress=p)
    assert p.total == p.done == 2 + 10 * 5  # 2 static tf + per frame: info, colour, depth, tf, joints


def test_read_frame(tmp_path):
    truth = record(tmp_path / "rec")
    fr = read_frame(tmp_path / "rec", at=0.5)  # frame 15 is 0.5 s after frame 0
    assert fr.stamp_ns == truth["stamps"][15]
    np.testing.assert_array_equal(fr.rgb, rgb_of(15))
    np.testing.assert_allclose(fr.depth, depth_of(15), atol=1e-6)
    np.testing.assert_allclose(fr.intrinsics, K_ROS)
    np.testing.assert_allclose(fr.camera_to_base, truth["cam"][15], atol=1e-9)
    assert fr.camera_frame == "camera_color_optical_frame" and fr.depth.dtype == np.float32
    assert read_frame(tmp_path / "rec").stamp_ns == truth["stamps"][0]


# -- Meta-World: demos generate --as-bags, then import ---------------------------------------------------------------

@pytest.mark.parametrize("task", ["reach-v3", pytest.param("pick-place-v3", marks=pytest.mark.slow)])
def test_metaworld_bags_import_to_the_native_keyframes(tmp_path, task):
    """reach-v3 as the issue asks; pick-place-v3 (8 s) because its gripper closes."""
    from mov3d.sim.generate import generate_demos

    bags = tmp_path / "bags"
    s = generate_demos([task], 1, tmp_path / "demos", cameras=("corner",), size=32, as_bags=bags)
    assert s.bags == 1 and any("1 ROS 2 bags written" in line for line in s.lines(tmp_path / "demos"))
    native = read_episode(tmp_path / "demos" / task / "all_variations" / "episodes" / "episode0")
    rec = bags / task / "episode0"
    assert (rec / "metadata.yaml").exists() and not [p for p in (bags / task).iterdir() if p.name.startswith(".")]
    imp = import_recordings([rec], tmp_path / "imported", task)
    assert imp.failures == [] and imp.dropped["unpaired"] == imp.dropped["no_pose"] == 0
    got, meta = episode(tmp_path / "imported", 0, task)
    assert meta["keyframe_steps"] == native.meta["keyframe_steps"]
    assert len(got.frames) == len(native.frames)
    for a, b in zip(got.frames, native.frames):
        assert a.gripper_open == b.gripper_open
        assert np.abs(a.gripper_pose[:3] - b.gripper_pose[:3]).max() < 2e-3
        np.testing.assert_allclose(a.cameras["camera"]["extrinsics"], b.cameras["corner"]["extrinsics"], atol=1e-6)
        np.testing.assert_allclose(a.cameras["camera"]["intrinsics"], b.cameras["corner"]["intrinsics"], atol=1e-9)
    # the bag itself: one frame per step, tool0 at the expert's positions, the finger at its commanded state
    from mov3d.sim import make_task
    from mov3d.sim.episodes import rollout_expert

    sim = make_task("metaworld", task, native.meta["seed"], ("corner",), 32)
    r = rollout_expert(sim, native.meta["episode_seed"])
    ee, grip = r.ee, r.grip
    sim.close()
    finger, tool = bag_series(rec)
    np.testing.assert_array_equal(finger, np.r_[0.04, 0.04 * grip])
    np.testing.assert_allclose(tool[1:], ee, atol=1e-12)
    # resumable: a native episode without its bag gets the bag written from its episode seed
    shutil.rmtree(rec)
    s = generate_demos([task], 1, tmp_path / "demos", cameras=("corner",), size=32, as_bags=bags)
    assert s.skipped == 1 and s.bags == 1 and (rec / "metadata.yaml").exists()
    assert math.isclose(imp.imported[0][2], native.meta["keyframe_steps"][-1] + 2)  # every step is a frame


def bag_series(rec):
    """(gripper_finger_joint [T], tool0 positions [T, 3]) of a bag, in header-stamp order."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    finger, tool = [], []
    with AnyReader([rec], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        for conn, _, raw in r.messages([c for c in r.connections if c.topic in ("/joint_states", "/tf")]):
            m = r.deserialize(raw, conn.msgtype)
            if conn.topic == "/joint_states":
                assert list(m.name) == ["gripper_finger_joint"]
                finger.append((m.header.stamp.sec, m.header.stamp.nanosec, m.position[0]))
            else:
                t = m.transforms[0]
                assert (t.header.frame_id, t.child_frame_id) == ("base_link", "tool0")
                v = t.transform.translation
                tool.append((t.header.stamp.sec, t.header.stamp.nanosec, v.x, v.y, v.z))
    finger, tool = sorted(finger), sorted(tool)
    stamps = [s * 10**9 + ns for s, ns, *_ in finger]
    assert np.all(np.diff(stamps) > 0) and abs((stamps[-1] - stamps[0]) / (len(stamps) - 1) - 1e9 / 30) < 1  # 30 Hz
    return np.array([f[2] for f in finger]), np.array([t[2:] for t in tool])


def test_unknown_bag_camera_is_a_user_error(tmp_path):
    from mov3d.sim.generate import generate_demos

    with pytest.raises(Mov3dError, match="--bag-camera nope"):
        generate_demos(["reach-v3"], 1, tmp_path / "demos", cameras=("corner",), size=32, as_bags=tmp_path / "bags",
                       bag_camera="nope")


def test_recordings_are_numbered_in_natural_order(tmp_path):
    """episode2 before episode10: a folder of recordings imports in the order it was recorded."""
    recs = tmp_path / "recs"
    for name in ("episode10", "episode2", "episode1"):
        record(recs / name, n=12)
    s = import_recordings(sorted(recs.iterdir()), tmp_path / "out", "pick")
    assert [(Path(r).name, n) for r, n, *_ in s.imported] == [("episode1", 0), ("episode2", 1), ("episode10", 2)]

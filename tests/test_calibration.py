"""Hand-eye calibration files as labs have them (mov3d.demos.ros.calibration): every layout places the camera where
the truth says — the imported episode's points, `read_frame`'s pose and `demos show`'s base origin pixel — and a file
that is wrong or cannot be composed with the recording's tf is refused in one line naming it.

The truth: the synthetic recordings of tests/recordings.py, a camera_link at T_BASE_LINK (or T_TOOL_LINK on the wrist)
and realsense2_camera's fixed camera_link -> camera_color_optical_frame rotation."""

import json

import numpy as np
import pytest

pytest.importorskip("rosbags")

from recordings import T_BASE_LINK, T_TOOL_LINK, check_episode, episode, record  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from mov3d.cli import app  # noqa: E402
from mov3d.demos.format import episode_dir  # noqa: E402
from mov3d.demos.ros import ImportOptions, import_recordings, load_calibration, read_frame  # noqa: E402
from mov3d.demos.show import show_episode  # noqa: E402
from mov3d.geometry import T_LINK_OPTICAL, invert  # noqa: E402
from mov3d.errors import Mov3dError  # noqa: E402

runner = CliRunner()


def _tq(T):
    return [float(v) for v in T[:3, 3]], [float(v) for v in Rotation.from_matrix(T[:3, :3]).as_quat()]


def _easy_handeye_old(T, parent="base_link", child="camera_link", in_hand=False):
    """easy_handeye (ROS 1) <= 0.3: the frames at the top level (HandeyeCalibration.to_dict)."""
    t, q = _tq(T)
    doc = {"eye_on_hand": in_hand, "tracking_base_frame": child,
           "transformation": dict(zip(["x", "y", "z", "qx", "qy", "qz", "qw"], t + q))}
    doc["robot_effector_frame" if in_hand else "robot_base_frame"] = parent
    return doc


def _easy_handeye_parameters(T, parent="base_link", child="camera_link"):
    """easy_handeye 0.4: the frames under parameters, with every key it writes."""
    t, q = _tq(T)
    return {"parameters": {"eye_on_hand": False, "freehand_robot_movement": False, "move_group": "manipulator",
                           "move_group_namespace": "/", "namespace": "/my_eob_calib/", "robot_base_frame": parent,
                           "robot_effector_frame": "tool0", "tracking_base_frame": child,
                           "tracking_marker_frame": "aruco_marker_frame"},
            "transformation": dict(zip(["x", "y", "z", "qx", "qy", "qz", "qw"], t + q))}


def _easy_handeye2_text(T, base="base_link", effector="tool0", child="camera_link", kind="eye_on_base"):
    """easy_handeye2's .calib as it writes it (yaml.dump of parameters + transform: block style, keys in order)."""
    t, q = _tq(T)
    return (f"parameters:\n  name: my_calib\n  calibration_type: {kind}\n  robot_base_frame: {base}\n"
            f"  robot_effector_frame: {effector}\n  tracking_base_frame: {child}\n"
            f"  tracking_marker_frame: tracking_marker_frame\n  freehand_robot_movement: false\n"
            f"  move_group_namespace: /\n  move_group: manipulator\n"
            f"transform:\n  translation:\n    x: {t[0]!r}\n    y: {t[1]!r}\n    z: {t[2]!r}\n"
            f"  rotation:\n    x: {q[0]!r}\n    y: {q[1]!r}\n    z: {q[2]!r}\n    w: {q[3]!r}\n")


def _yaml(doc) -> str:
    import io

    from ruamel.yaml import YAML

    buf = io.StringIO()
    YAML(typ="safe", pure=True).dump(doc, buf)
    return buf.getvalue()


T_BASE_OPTICAL = T_BASE_LINK @ T_LINK_OPTICAL
#: name -> (file name, its text, the recording's camera tf (record's camera_tf), wrist camera, layout read)
FORMATS = {
    "4x4 matrix": ("base_T_optical.txt", None, "none", False, "matrix"),
    "4x4 matrix, commas": ("T.csv", None, "none", False, "matrix"),
    "mov3d json": ("cal.json", json.dumps({"parent_frame": "base_link", "child_frame": "camera_link",
                                           "translation": _tq(T_BASE_LINK)[0], "rotation": _tq(T_BASE_LINK)[1]}),
                   "link_only", False, "mov3d"),
    "mov3d yaml, no frames": ("cal.yaml", _yaml({"translation": _tq(T_BASE_OPTICAL)[0],
                                                 "rotation": _tq(T_BASE_OPTICAL)[1]}), "none", False, "mov3d"),
    "easy_handeye old": ("eob.yaml", _yaml(_easy_handeye_old(T_BASE_LINK)), "link_only", False, "easy_handeye"),
    "easy_handeye old, eye on hand": ("eih.yaml", _yaml(_easy_handeye_old(T_TOOL_LINK, "tool0", in_hand=True)),
                                      "link_only", True, "easy_handeye"),
    "easy_handeye parameters": ("eob.yaml", _yaml(_easy_handeye_parameters(T_BASE_LINK)), "link_only", False,
                                "easy_handeye (parameters)"),
    "easy_handeye2": ("my_calib.calib", _easy_handeye2_text(T_BASE_LINK), "link_only", False, "easy_handeye2"),
    "easy_handeye2 renamed .yaml": ("my_calib.yaml", _easy_handeye2_text(T_BASE_LINK), "link_only", False,
                                    "easy_handeye2"),
    "easy_handeye2 eye in hand": ("eih.calib", _easy_handeye2_text(T_TOOL_LINK, kind="eye_in_hand"), "link_only",
                                  True, "easy_handeye2"),
    "easy_handeye2 optical frame": ("opt.calib", _easy_handeye2_text(T_BASE_OPTICAL,
                                                                     child="camera_color_optical_frame"),
                                    "none", False, "easy_handeye2"),
}


def _write(tmp_path, name, text):
    path = tmp_path / name
    if text is None:  # the matrices
        np.savetxt(path, T_BASE_OPTICAL, delimiter="," if name.endswith(".csv") else " ")
    else:
        path.write_text(text)
    return path


def _origin_pixel(T_base_optical):
    """Where the base frame's origin lands in the image, ROS's pinhole: u = fx x / z + cx (float64)."""
    from recordings import K_ROS

    x, y, z = (invert(T_base_optical) @ [0.0, 0.0, 0.0, 1.0])[:3]
    return np.array([K_ROS[0, 0] * x / z + K_ROS[0, 2], K_ROS[1, 1] * y / z + K_ROS[1, 2]])


@pytest.mark.parametrize("form", list(FORMATS))
def test_every_layout_places_the_camera_where_the_truth_is(tmp_path, form):
    name, text, camera_tf, wrist, layout = FORMATS[form]
    truth = record(tmp_path / "rec", camera_tf=camera_tf, wrist=wrist, n=30)
    cal = _write(tmp_path, name, text)
    assert load_calibration(cal).layout == layout
    s = import_recordings([tmp_path / "rec"], tmp_path / "out", "pick", options=ImportOptions(calibration=cal))
    _, meta = check_episode(tmp_path / "out", truth)  # every frame's back-projected points where the truth has them
    assert meta["camera_pose"] == "calibration" and layout in meta["camera_placed_by"]
    assert f"camera placed by calibration {cal} ({layout}" in s.lines()[0]
    np.testing.assert_allclose(read_frame(tmp_path / "rec", options=ImportOptions(calibration=cal)).camera_to_base,
                               truth["cam"][0], atol=1e-9)
    shown = show_episode(episode_dir(tmp_path / "out", "pick", 0), tmp_path / "show.png")
    assert np.abs(np.asarray(shown.origin_pixel) - _origin_pixel(truth["cam"][0])).max() < 2.0
    np.testing.assert_allclose(shown.origin_pixel, _origin_pixel(truth["cam"][0]), atol=1e-6)


def test_camera_link_is_composed_with_the_recordings_tf_not_taken_for_the_optical_frame(tmp_path):
    """The issue's easy_handeye file (tracking_base_frame: camera_link at the top level): read as base -> optical it
    puts the base origin far off; composed with camera_link -> optical it is where the truth is."""
    truth = record(tmp_path / "rec", camera_tf="link_only", n=30)
    cal = _write(tmp_path, "eob.yaml", _yaml(_easy_handeye_old(T_BASE_LINK)))
    import_recordings([tmp_path / "rec"], tmp_path / "out", "pick", options=ImportOptions(calibration=cal))
    _, meta = episode(tmp_path / "out")
    assert "base_link -> camera_link; tf: camera_link -> camera_color_optical_frame" in meta["camera_placed_by"]
    wrong = _origin_pixel(T_BASE_LINK)  # camera_link's pose taken for the optical frame's
    right = _origin_pixel(truth["cam"][0])
    assert np.abs(wrong - right).max() > 20  # the misreading is visible: the test can tell them apart
    shown = show_episode(episode_dir(tmp_path / "out", "pick", 0), tmp_path / "show.png")
    np.testing.assert_allclose(shown.origin_pixel, right, atol=1e-6)


def test_a_file_that_cannot_be_composed_names_the_frames(tmp_path):
    """easy_handeye2's base_link -> camera_link on a recording without the driver's camera_link -> optical edge."""
    record(tmp_path / "rec", camera_tf="none", n=5)
    cal = _write(tmp_path, "my_calib.calib", _easy_handeye2_text(T_BASE_LINK))
    with pytest.raises(Mov3dError, match=r"my_calib.calib \(easy_handeye2: base_link -> camera_link\) does not complete "
                                         r"the chain from base_link to the camera frame camera_color_optical_frame"):
        import_recordings([tmp_path / "rec"], tmp_path / "out", "pick", options=ImportOptions(calibration=cal))
    r = runner.invoke(app, ["demos", "import", str(tmp_path / "rec"), "--out", str(tmp_path / "o"), "--task", "t",
                            "--calibration", str(cal)])
    assert r.exit_code == 2 and "camera_link" in r.output and "camera_color_optical_frame" in r.output
    assert len(r.output.strip().splitlines()) == 1 and "Traceback" not in r.output


BAD = {
    "no w": ("bad.calib", _easy_handeye2_text(T_BASE_LINK).replace("    w:", "    v:"), "transform.rotation lacks w"),
    "unknown layout": ("cal.yaml", "camera:\n  pose: [1, 2, 3]\n", r"no transform in it \(keys: camera\)"),
    "not yaml": ("cal.yaml", "parameters: [unclosed\n", "not valid YAML"),
    "not json": ("cal.json", "{'translation': [0, 0, 0]}", "not valid JSON"),
    "not a unit quaternion": ("cal.json", json.dumps({"translation": [0, 0, 1], "rotation": [0, 0, 0, 2]}),
                              "not a unit quaternion"),
    "translation alone": ("cal.json", json.dumps({"translation": [0, 0, 1]}), "rotation is missing"),
    "3 x 3": ("cal.txt", "1 0 0\n0 1 0\n0 0 1\n", "3 x 3 matrix, expected 4 x 4"),
    "not rigid": ("cal.txt", "2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "not a rigid transform"),
    "words": ("cal.txt", "base_link camera_link\n", "neither a mapping nor a matrix"),
    "empty": ("cal.calib", "", "neither a mapping nor a matrix|empty"),
    "no camera placement": ("cal.calib", _easy_handeye2_text(T_BASE_LINK).replace("  calibration_type: eye_on_base\n",
                                                                                   ""),
                            "does not say where the camera is: no parameters.calibration_type"),
    "bad calibration_type": ("cal.calib", _easy_handeye2_text(T_BASE_LINK, kind="eye_somewhere"),
                             "calibration_type 'eye_somewhere': eye_in_hand or eye_on_base"),
    "no tracking frame": ("cal.yaml", _yaml({k: v for k, v in _easy_handeye_old(T_BASE_LINK).items()
                                             if k != "tracking_base_frame"}), "tracking_base_frame missing"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_a_malformed_file_exits_2_in_one_line_naming_it(tmp_path, case):
    name, text, why = BAD[case]
    cal = tmp_path / name
    cal.write_text(text)
    with pytest.raises(Mov3dError, match=why):
        load_calibration(cal)
    record(tmp_path / "rec", camera_tf="none", n=3)
    for cmd in (["demos", "import", str(tmp_path / "rec"), "--out", str(tmp_path / "o"), "--task", "t"],
                ["predict", str(tmp_path / "rec"), "--policy", str(tmp_path / "no-policy")]):
        r = runner.invoke(app, cmd + ["--calibration", str(cal)])
        lines = r.output.strip().splitlines()
        assert r.exit_code == 2 and len(lines) == 1, (cmd, r.output)
        assert lines[0].startswith(f"error: --calibration {cal}: ") and "Traceback" not in r.output
    assert not (tmp_path / "o").exists()  # refused before any recording is read

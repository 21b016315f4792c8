"""Hand-eye calibration files: the camera's pose when a recording's tf tree does not place it (``--calibration``).

A calibration is one rigid transform ``T_parent_child`` (p_parent = T p_child, metres; quaternions x, y, z, w) that
enters the recording's tf tree as a static edge, so a calibration of ``base_link -> camera_link`` and the driver's
static ``camera_link -> camera_color_optical_frame`` compose into the camera's pose (``place_camera``). Layouts are
told apart by content, whatever the file's extension: JSON (``.json``) through ``json``, everything else through a
YAML parser (ruamel.yaml, a dependency of rosbags; JSON is YAML too); a document that is not a mapping is read as a
4 x 4 text matrix (``numpy.loadtxt``).

| layout | written by | transform | frames (parent -> child) |
|---|---|---|---|
| ``matrix`` | ``numpy.savetxt``, MATLAB, by hand | four rows of four numbers, the last 0 0 0 1 | none: the base frame -> camera_info's optical frame |
| ``mov3d`` | this project | ``translation: [x, y, z]``, ``rotation: [x, y, z, w]`` | ``parent_frame``, ``child_frame`` (optional; defaults as for the matrix) |
| ``easy_handeye`` | easy_handeye (ROS 1) <= 0.3 | ``transformation: {x, y, z, qx, qy, qz, qw}`` | top level: ``eye_on_hand``, ``robot_base_frame`` or ``robot_effector_frame``, ``tracking_base_frame`` |
| ``easy_handeye (parameters)`` | easy_handeye 0.4, early easy_handeye2 | the same | under ``parameters:`` the same keys (``eye_on_hand``, or ``eye_in_hand``) |
| ``easy_handeye2`` | easy_handeye2 (ROS 2), ``~/.ros2/easy_handeye2/calibrations/<name>.calib`` | ``transform: {translation: {x, y, z}, rotation: {x, y, z, w}}`` | under ``parameters:`` ``calibration_type: eye_on_base`` or ``eye_in_hand``, ``robot_base_frame``, ``robot_effector_frame``, ``tracking_base_frame`` |

easy_handeye's transform is ``robot_base_frame -> tracking_base_frame`` for a camera on the base (eye on base) and
``robot_effector_frame -> tracking_base_frame`` for a camera on the arm (eye in hand); ``tracking_base_frame`` is the
frame the marker tracker reports in — the optical frame, or ``camera_link`` when the tracker is set up that way.
Frames named by the file are used as they are: the chain from the base frame to camera_info's optical frame must
then run through them (else ``place_camera`` refuses, naming the frames). A file that is none of these, or lacks a
key, is refused in one line naming the file and what is missing (``Mov3dError``: the CLI exits 2).
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mov3d.demos.ros.messages import frame_id
from mov3d.demos.ros.tf import TfBuffer
from mov3d.geometry import make_transform
from mov3d.errors import Mov3dError

log = logging.getLogger(__name__)

LAYOUTS = ("matrix", "mov3d", "easy_handeye", "easy_handeye (parameters)", "easy_handeye2")
EXPECTED = ("a 4 x 4 matrix as text; translation [x, y, z] + rotation [x, y, z, w]; easy_handeye's transformation "
            "{x, y, z, qx, qy, qz, qw}; or easy_handeye2's transform {translation {x, y, z}, rotation {x, y, z, w}}")


@dataclass
class Calibration:
    """A calibration file read: ``T`` maps ``child`` coordinates into ``parent``'s (None: the base frame, the
    camera's optical frame)."""

    path: Path
    layout: str  # one of LAYOUTS
    T: np.ndarray  # [4, 4] T_parent_child
    parent: str | None = None
    child: str | None = None

    def frames(self, base_frame: str, camera_frame: str) -> tuple[str, str]:
        """(parent, child) with the defaults filled in."""
        return self.parent or frame_id(base_frame), self.child or frame_id(camera_frame)


class _Refused(ValueError):
    """What is wrong with a calibration file (worded for the one-line error)."""


def load_calibration(path: Path) -> Calibration:
    """Read a calibration file (module docstring) -> ``Calibration``; a file that does not read is a ``Mov3dError``
    of one line naming it and what is missing."""
    path = Path(path)
    try:
        text = path.read_text()
        if not text.strip():
            raise _Refused("the file is empty")
        doc = _parse(path, text)
        cal = _from_mapping(path, doc) if isinstance(doc, dict) else _from_matrix(path, text)
    except OSError as e:
        raise Mov3dError(f"--calibration {path}: cannot read it: {e.strerror or e}") from None
    except (_Refused, ValueError, TypeError) as e:
        raise Mov3dError(f"--calibration {path}: {_one_line(e)}") from None
    if not np.all(np.isfinite(cal.T)):
        raise Mov3dError(f"--calibration {path}: non-finite values in the transform")
    log.info("calibration %s (%s): %s -> %s", path, cal.layout, cal.parent or "the base frame",
             cal.child or "camera_info's optical frame")
    return cal


def _one_line(e: BaseException) -> str:
    return re.sub(r"\s+", " ", str(e)).strip() or type(e).__name__


def _parse(path: Path, text: str):
    """JSON or YAML -> the document (a mapping for every layout but the matrix, whose rows YAML reads as a string)."""
    if path.suffix.lower() == ".json":
        try:
            return json.loads(text)
        except ValueError as e:
            raise _Refused(f"not valid JSON ({e})") from None
    from ruamel.yaml import YAML  # a dependency of rosbags
    from ruamel.yaml.error import YAMLError

    try:
        return YAML(typ="safe", pure=True).load(text)
    except YAMLError as e:
        if _looks_numeric(text):
            return None  # a matrix YAML cannot read (tabs): np.loadtxt decides
        raise _Refused(f"not valid YAML ({e}); expected {EXPECTED}") from None


def _looks_numeric(text: str) -> bool:
    return bool(re.fullmatch(r"[\s0-9eE+\-.,#]*", re.sub(r"#.*", "", text)))


def _from_matrix(path: Path, text: str) -> Calibration:
    if not _looks_numeric(text):
        raise _Refused(f"neither a mapping nor a matrix of numbers; expected {EXPECTED}")
    T = np.loadtxt(path, dtype=np.float64, ndmin=2, delimiter="," if "," in text else None)
    if T.shape != (4, 4):
        raise _Refused(f"a {T.shape[0]} x {T.shape[1]} matrix, expected 4 x 4 (T_base_optical: four rows of four "
                       f"numbers, the last 0 0 0 1)")
    R = T[:3, :3]
    if not (np.allclose(R @ R.T, np.eye(3), atol=1e-4) and np.allclose(T[3], [0, 0, 0, 1]) and np.linalg.det(R) > 0):
        raise _Refused("not a rigid transform (the rotation block is not orthonormal, or the last row is not 0 0 0 1)")
    return Calibration(path, "matrix", T)


def _from_mapping(path: Path, doc: dict) -> Calibration:
    params = doc.get("parameters")
    if "transform" in doc:  # easy_handeye2
        tr = _mapping(doc["transform"], "transform")
        t = _numbers(_mapping(tr.get("translation"), "transform.translation"), "transform.translation", "xyz")
        q = _numbers(_mapping(tr.get("rotation"), "transform.rotation"), "transform.rotation", "xyzw")
        parent, child = _handeye_frames(_mapping(params, "parameters"), "parameters.")
        layout = "easy_handeye2"
    elif "transformation" in doc:  # easy_handeye, either layout
        tr = _mapping(doc["transformation"], "transformation")
        t = _numbers(tr, "transformation", ("x", "y", "z"))
        q = _numbers(tr, "transformation", ("qx", "qy", "qz", "qw"))
        if params is not None:
            parent, child = _handeye_frames(_mapping(params, "parameters"), "parameters.")
            layout = "easy_handeye (parameters)"
        else:
            parent, child = _handeye_frames(doc, "")
            layout = "easy_handeye"
    elif "translation" in doc or "rotation" in doc:
        t = _vector(doc.get("translation"), "translation", 3)
        q = _vector(doc.get("rotation"), "rotation", 4)
        parent, child = (_frame(doc, k) for k in ("parent_frame", "child_frame"))
        layout = "mov3d"
    else:
        raise _Refused(f"no transform in it (keys: {', '.join(map(str, doc)) or 'none'}); expected {EXPECTED}")
    if not abs(np.linalg.norm(q) - 1.0) < 1e-3:
        raise _Refused(f"the rotation {q.tolist()} is not a unit quaternion (x, y, z, w)")
    return Calibration(path, layout, make_transform(t, q), parent, child)


def _mapping(v, key: str) -> dict:
    if not isinstance(v, dict):
        raise _Refused(f"no {key} mapping" if v is None else f"{key} is not a mapping")
    return v


def _numbers(d: dict, key: str, names) -> np.ndarray:
    missing = [n for n in names if n not in d]
    if missing:
        raise _Refused(f"{key} lacks {', '.join(missing)}")
    try:
        return np.array([float(d[n]) for n in names], np.float64)
    except (TypeError, ValueError):
        raise _Refused(f"{key} {', '.join(names)} are not all numbers") from None


def _vector(v, key: str, n: int) -> np.ndarray:
    if v is None:
        raise _Refused(f"translation and rotation go together; {key} is missing")
    try:
        out = np.asarray(v, np.float64).reshape(n)
    except (TypeError, ValueError):
        raise _Refused(f"{key} is not a list of {n} numbers") from None
    return out


def _frame(d: dict, key: str) -> str | None:
    v = d.get(key)
    if v is None:
        return None
    if not isinstance(v, str) or not v.strip("/ "):
        raise _Refused(f"{key} is not a frame name")
    return frame_id(v)


def _handeye_frames(d: dict, prefix: str) -> tuple[str, str]:
    """easy_handeye's (parent, child): robot_base_frame (eye on base) or robot_effector_frame (eye in hand) ->
    tracking_base_frame."""
    if "calibration_type" in d:
        kind = d["calibration_type"]
        if kind not in ("eye_in_hand", "eye_on_base"):
            raise _Refused(f"{prefix}calibration_type {kind!r}: eye_in_hand or eye_on_base")
        in_hand = kind == "eye_in_hand"
    elif "eye_on_hand" in d or "eye_in_hand" in d:
        in_hand = bool(d.get("eye_on_hand", d.get("eye_in_hand")))
    else:
        present = [k for k in ("robot_base_frame", "robot_effector_frame") if d.get(k)]
        if len(present) != 1:
            raise _Refused(f"it does not say where the camera is: no {prefix}calibration_type or {prefix}eye_on_hand")
        in_hand = present[0] == "robot_effector_frame"
    parent_key = "robot_effector_frame" if in_hand else "robot_base_frame"
    parent, child = _frame(d, parent_key), _frame(d, "tracking_base_frame")
    missing = [prefix + k for k, v in ((parent_key, parent), ("tracking_base_frame", child)) if v is None]
    if missing:
        raise _Refused(f"{' and '.join(missing)} missing (the transform's frames)")
    return parent, child


def place_camera(rec, tf: TfBuffer, base_frame: str, camera_frame: str, calibration: Calibration | None) -> str:
    """Make sure ``tf`` places the camera, adding ``calibration``'s edge when the tree alone does not; returns how it
    is placed (for the summary and ``meta.json``): ``"tf"`` or a sentence naming the file and the chain."""
    base, cam = frame_id(base_frame), frame_id(camera_frame)
    if tf.path(base, cam) is not None:
        if calibration is not None:
            log.warning("%s: the tf tree places %s; --calibration %s is not used", rec, cam, calibration.path)
        return "tf"
    if calibration is None:
        raise Mov3dError(f"{rec}: no tf chain from {base} to the camera frame {cam} (camera_info's frame_id): "
                         f"{tf.gap(base, cam)}; pass --calibration FILE (a base -> camera transform) to place the camera")
    parent, child = calibration.frames(base, cam)
    if parent == child:
        raise Mov3dError(f"--calibration {calibration.path}: its transform goes from {parent} to itself")
    tf.add(parent, child, calibration.T, static=True)
    steps = tf.path(base, cam)
    if steps is None:
        raise Mov3dError(f"{rec}: the calibration {calibration.path} ({calibration.layout}: {parent} -> {child}) does "
                         f"not complete the chain from {base} to the camera frame {cam}: {tf.gap(base, cam)}")
    rest = [f"{p} -> {c}" if down else f"{c} -> {p} (inverted)" for p, c, down in steps if {p, c} != {parent, child}]
    return (f"calibration {calibration.path} ({calibration.layout}: {parent} -> {child}"
            + (f"; tf: {', '.join(rest)}" if rest else "") + ")")

"""What to read from a recording: ``ImportOptions`` (``mov3d demos import``'s and ``mov3d predict``'s options)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from mov3d.demos.bagfile import COLOR_TOPIC, DEPTH_TOPIC, INFO_TOPIC, JOINT_STATES_TOPIC
from mov3d.demos.keyframes import rule_options
from mov3d.errors import Mov3dError


@dataclass
class ImportOptions:
    """What to read from a recording (``mov3d.demos.ros``'s docstring has each rule)."""

    color_topic: str = COLOR_TOPIC
    depth_topic: str = DEPTH_TOPIC
    info_topic: str = INFO_TOPIC
    base_frame: str = "base_link"  # the world frame of the episode
    ee_frame: str = "tool0"  # ROS-Industrial's tool frame (a Franka: panda_hand)
    calibration: Path | None = None  # a hand-eye calibration file, used when the tf tree does not place the camera
    gripper_joint: str | None = None  # None: the one joint of /joint_states named *finger* or *gripper*
    gripper_topic: str | None = None  # a std_msgs Bool (True = closed) or Float32/Float64 topic instead
    gripper_threshold: float | None = None  # None: the midpoint of the value's range over the recording
    gripper_closes_increasing: bool = False  # Robotiq 2F-85: True; Franka (grows as it opens): False
    max_skew: float = 0.020  # seconds: colour/depth pairing tolerance
    depth_scale: float | None = None  # metres per depth unit; None: 0.001 for 16UC1, 1.0 for 32FC1
    joint_states_topic: str = JOINT_STATES_TOPIC
    keyframes: str = "pause"  # the keyframe rule (mov3d.demos.keyframes.KEYFRAME_RULES): pause | via

    def as_dict(self) -> dict:
        """The options as JSON values (the calibration path as a string)."""
        d = asdict(self)
        d["calibration"] = None if self.calibration is None else str(self.calibration)
        return d

    def check(self) -> None:
        """Refuse what cannot be right before any recording is read."""
        if not self.max_skew >= 0:
            raise Mov3dError(f"--max-skew {self.max_skew}: a tolerance in seconds, >= 0")
        if self.depth_scale is not None and not self.depth_scale > 0:
            raise Mov3dError(f"--depth-scale {self.depth_scale}: metres per depth unit, > 0")
        rule_options(self.keyframes)  # a named rule
        if self.calibration is not None and not Path(self.calibration).is_file():
            raise Mov3dError(f"--calibration {self.calibration}: no such file")

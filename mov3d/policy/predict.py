"""``mov3d predict``: the action a trained policy gives for one frame of a robot's recording.

The frame is read as ``mov3d demos import`` reads recordings (``mov3d.demos.ros.read_frame``: the colour /
depth pair nearest ``at`` seconds after the first colour frame, the camera placed by tf or a calibration file),
then passed to ``mov3d.policy.load(RUN).act`` exactly as a robot's control loop would pass it.
"""

from __future__ import annotations

from pathlib import Path


def predict_recording(run: Path, recording: Path, at: float = 0.0, task: str | None = None, options=None) -> dict:
    """{"recording", "stamp_ns", "at_s" (the time of the frame used), "requested_at_s", "task", "action":
    {"position", "quaternion", "gripper_open"}} for the frame of ``recording`` nearest ``at`` seconds (``options``: a
    ``mov3d.demos.ros.ImportOptions``); an ``at`` outside the recording is refused, naming its length."""
    from mov3d.demos.ros import read_frame
    from mov3d.policy.deploy import load

    f = read_frame(Path(recording), at, options)  # the recording's and the calibration's errors before the network loads
    policy = load(Path(run))
    action = policy.act(f.rgb, f.depth, f.intrinsics, f.camera_to_base, task=task)
    return {"recording": str(recording), "stamp_ns": int(f.stamp_ns), "at_s": round(float(f.at_s), 6),
            "requested_at_s": float(at), "task": task if task is not None else policy.tasks[0],
            "action": action.as_dict()}

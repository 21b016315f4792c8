"""``mov3d demos show``: an episode's first frame with its keyframe targets and the base frame's axes drawn
through the stored calibration, so a wrong calibration shows at a glance (targets off the gripper's path,
axes not at the robot's base).

Each keyframe target (the end-effector position of that keyframe, base frame) is projected with the first
frame's intrinsics and extrinsics (``mov3d.demos.transforms.project_points``, the inverse of the
back-projection training uses) and drawn as a numbered disc, green where the gripper is open after it, red
where closed, joined in order; the base frame's x, y, z axes (``axis_length`` m) from its origin in red,
green, blue. Points behind the camera are not drawn (the summary counts them).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mov3d.demos.format import read_episode
from mov3d.demos.transforms import project_points
from mov3d.errors import Mov3dError
from mov3d.store.atomic import atomic_write_bytes

AXIS_COLOURS = ((230, 25, 25), (25, 200, 25), (40, 80, 255))  # x, y, z
OPEN, CLOSED = (40, 220, 40), (240, 40, 40)


@dataclass
class ShowSummary:
    out: Path
    camera: str
    drawn: int  # keyframe targets inside the image
    behind: int  # targets behind the camera or outside the image
    origin_pixel: tuple | None  # where the base frame's origin lands (None: behind the camera)

    def lines(self) -> list[str]:
        where = (f"base frame origin at pixel ({self.origin_pixel[0]:.0f}, {self.origin_pixel[1]:.0f})"
                 if self.origin_pixel is not None else "base frame origin behind the camera")
        return [f"{self.out}: camera {self.camera}, {self.drawn} keyframe targets drawn"
                + (f", {self.behind} outside the image" if self.behind else "") + f"; {where}"]


def show_episode(episode: Path, out: Path, camera: str | None = None, axis_length: float = 0.1,
                 min_size: int = 480) -> ShowSummary:
    """Draw ``episode``'s first frame (camera ``camera``, default the first) with its keyframe targets and the
    base frame's axes into the PNG ``out``; images smaller than ``min_size`` px are enlarged first."""
    from PIL import Image, ImageDraw

    ep = read_episode(Path(episode))
    if not ep.frames or not ep.frames[0].cameras:
        raise Mov3dError(f"{episode}: no camera images in the first frame")
    cams = ep.frames[0].cameras
    name = camera or sorted(cams)[0]
    if name not in cams:
        raise Mov3dError(f"{episode}: no camera {name!r} (cameras: {', '.join(sorted(cams))})")
    c = cams[name]
    h, w = c["rgb"].shape[:2]
    s = max(1.0, min_size / min(h, w))
    img = Image.fromarray(c["rgb"]).resize((round(w * s), round(h * s)), Image.NEAREST)
    draw = ImageDraw.Draw(img)
    K, E = c["intrinsics"], c["extrinsics"]

    def pix(points):
        uv, z = project_points(points, K, E)
        return (uv + 0.5) * s, z  # pixel centres -> the enlarged image's coordinates

    axes, z = pix(np.vstack([np.zeros(3), np.eye(3) * axis_length]))
    origin = None
    if z[0] > 0:
        origin = tuple(axes[0] / s - 0.5)
        for k in range(3):
            if z[k + 1] > 0:
                draw.line([tuple(axes[0]), tuple(axes[k + 1])], fill=AXIS_COLOURS[k], width=max(2, round(2 * s)))
    targets = np.array([ep.frames[k].gripper_pose[:3] for k in ep.keyframes], np.float64).reshape(-1, 3)
    uv, z = pix(targets)
    inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w * s) & (uv[:, 1] >= 0) & (uv[:, 1] < h * s)
    r = max(4, round(3 * s))
    pts = [tuple(p) for p, ok in zip(uv, inside) if ok]
    if len(pts) > 1:
        draw.line(pts, fill=(255, 255, 255), width=max(1, round(s)))
    for i, (p, ok) in enumerate(zip(uv, inside)):
        if not ok:
            continue
        colour = OPEN if ep.frames[ep.keyframes[i]].gripper_open > 0.5 else CLOSED
        draw.ellipse([p[0] - r, p[1] - r, p[0] + r, p[1] + r], fill=colour, outline=(0, 0, 0))
        draw.text((p[0] + r + 1, p[1] - r), str(i + 1), fill=(255, 255, 255))
    import io

    buf = io.BytesIO()
    img.save(buf, format="PNG")
    atomic_write_bytes(Path(out), buf.getvalue())
    return ShowSummary(Path(out), name, int(inside.sum()), int((~inside).sum()), origin)

"""``mov3d demos show``: an episode's first frame with its keyframe targets and the base frame's axes drawn
through the stored calibration, so a wrong calibration shows at a glance (targets off the gripper's path,
axes not at the robot's base).

Each keyframe target (the end-effector position of that keyframe, base frame) is projected with the first
frame's intrinsics and extrinsics (``mov3d.demos.transforms.project_points``, the inverse of the
back-projection training uses) and drawn as a numbered disc, green where the gripper is open after it, red
where closed, joined in order; the base frame's x, y, z axes (``axis_length`` m) from its origin in red,
green, blue. Points behind the camera are not drawn (the summary counts them). Targets that land within
``MERGE_PX`` pixels of an earlier one (a rest's arrival and the last step, a grasp and the lift that starts there)
share one label, their numbers joined ("9,10"; runs of three or more as "3-5"), so numbers never overprint.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mov3d.demos.format import read_episode
from mov3d.demos.transforms import project_points
from mov3d.errors import Mov3dError
from mov3d.store.atomic import atomic_write_bytes

AXIS_COLOURS = ((230, 25, 25), (25, 200, 25), (40, 80, 255))  # x, y, z
OPEN, CLOSED = (40, 220, 40), (240, 40, 40)
MERGE_PX = 20.0  # targets closer than this (pixels of the drawn image, about a label's height) share a label


@dataclass
class ShowSummary:
    out: Path
    camera: str
    drawn: int  # keyframe targets inside the image
    behind: int  # targets behind the camera or outside the image
    origin_pixel: tuple | None  # where the base frame's origin lands (None: behind the camera)
    labels: list = field(default_factory=list)  # the labels drawn, one per place ("1", "2", "3,4")

    def lines(self) -> list[str]:
        where = (f"base frame origin at pixel ({self.origin_pixel[0]:.0f}, {self.origin_pixel[1]:.0f})"
                 if self.origin_pixel is not None else "base frame origin behind the camera")
        shared = [lab for lab in self.labels if "," in lab or "-" in lab]
        return [f"{self.out}: camera {self.camera}, {self.drawn} keyframe targets drawn"
                + (f" at {len(self.labels)} places ({', '.join(shared)} together)" if shared else "")
                + (f", {self.behind} outside the image" if self.behind else "") + f"; {where}"]


def target_labels(uv: np.ndarray, numbers: list[int], merge_px: float = MERGE_PX) -> list[tuple[int, str]]:
    """Pixels [N, 2] of targets numbered ``numbers`` -> [(index of the target the label sits at, label)]: each target
    joins the first earlier place within ``merge_px`` of it, a place's numbers joined ("9,10"; "3-5" for a run)."""
    places: list[list[int]] = []
    for i, p in enumerate(np.asarray(uv, np.float64).reshape(-1, 2)):
        for place in places:
            if np.linalg.norm(uv[place[0]] - p) < merge_px:
                place.append(i)
                break
        else:
            places.append([i])
    return [(place[0], _number_list([numbers[i] for i in place])) for place in places]


def _font(px: int):
    """PIL's default font at ``px`` pixels (Pillow >= 10.1), else its fixed bitmap font."""
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=px)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


def _number_list(ns: list[int]) -> str:
    """[3, 4, 5, 9] -> "3-5,9"; [9, 10] -> "9,10"."""
    runs: list[list[int]] = []
    for n in ns:
        if runs and n == runs[-1][-1] + 1:
            runs[-1].append(n)
        else:
            runs.append([n])
    return ",".join(f"{r[0]}-{r[-1]}" if len(r) >= 3 else ",".join(map(str, r)) for r in runs)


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
    shown = np.flatnonzero(inside)
    labels = target_labels(uv[shown], [int(i) + 1 for i in shown])
    font = _font(max(12, round(2 * s)))
    for j, text in labels:
        p = uv[shown[j]]
        draw.text((p[0] + r + 1, p[1] - r), text, fill=(255, 255, 255), font=font, stroke_width=1,
                  stroke_fill=(0, 0, 0))
    import io

    buf = io.BytesIO()
    img.save(buf, format="PNG")
    atomic_write_bytes(Path(out), buf.getvalue())
    return ShowSummary(Path(out), name, int(inside.sum()), int((~inside).sum()), origin, [t for _, t in labels])

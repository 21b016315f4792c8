"""``mov3d demos show``: an episode's first frame with its keyframe targets and the base frame's axes drawn
through the stored calibration, so a wrong calibration shows at a glance (targets off the gripper's path,
axes not at the robot's base).

Each keyframe target (the end-effector position of that keyframe, base frame) is projected with the first
frame's intrinsics and extrinsics (``mov3d.geometry.project_points``, the inverse of the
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
from mov3d.geometry import project_points
from mov3d.errors import Mov3dError
from mov3d.store.atomic import atomic_write_bytes

AXIS_COLOURS = ((230, 25, 25), (25, 200, 25), (40, 80, 255))  # x, y, z
OPEN, CLOSED = (40, 220, 40), (240, 40, 40)
MERGE_PX = 20.0  # targets closer than this (pixels of the drawn image, about a label's height) share a label...
MERGE_M = 0.02  # ... when they are also this close in space (m); else each keeps its own label, offset


@dataclass
class ShowSummary:
    out: Path
    camera: str
    drawn: int  # keyframe targets inside the image
    behind: int  # targets behind the camera or outside the image
    origin_pixel: tuple | None  # where the episode frame's origin lands (None: behind the camera)
    labels: list = field(default_factory=list)  # the labels drawn, one per place ("1", "2", "3,4")
    frame: str = "base frame"  # the frame the episode's poses are in (its meta's ``frame``; else the base frame)
    size: tuple = (0, 0)  # the camera image's (width, height)
    base_pixel: tuple | None = None  # where the robot base's origin lands, when the episode frame is not the base's
    episode: Path | None = None  # the episode drawn (the first of a folder given)

    def lines(self) -> list[str]:
        def place(p, what: str) -> str:
            if p is None:
                return f"{what} origin behind the camera"
            inside = 0 <= p[0] < self.size[0] and 0 <= p[1] < self.size[1]
            return (f"{what} origin at pixel ({round(p[0]) + 0}, {round(p[1]) + 0})"
                    + ("" if inside else f", outside the {self.size[0]} x {self.size[1]} image (its axes drawn where "
                                         f"they enter it)"))
        where = place(self.origin_pixel, self.frame)
        if self.base_pixel is not None:
            where += "; " + place(self.base_pixel, "robot base")
        shared = [lab for lab in self.labels if "," in lab or "-" in lab]
        first = [f"{self.episode}: the first episode of the folder given"] if self.episode is not None else []
        return first + [f"{self.out}: camera {self.camera}, {self.drawn} keyframe targets drawn"
                        + (f" at {len(self.labels)} places ({', '.join(shared)} together)" if shared else "")
                        + (f", {self.behind} outside the image" if self.behind else "") + f"; {where}"]


def target_labels(uv: np.ndarray, numbers: list[int], merge_px: float = MERGE_PX, points=None,
                  merge_m: float = MERGE_M) -> list[tuple[int, str]]:
    """Pixels [N, 2] of targets numbered ``numbers`` -> [(index of the target the label sits at, label)]: each target
    joins the first earlier place within ``merge_px`` of it — and, given their 3D ``points`` [N, 3], within
    ``merge_m`` of it in space: two targets 10 cm apart that one view lines up keep two labels — a place's numbers
    joined ("9,10"; "3-5" for a run)."""
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    pts = None if points is None else np.asarray(points, np.float64).reshape(-1, 3)
    places: list[list[int]] = []
    for i, p in enumerate(uv):
        for place in places:
            near = np.linalg.norm(uv[place[0]] - p) < merge_px
            if near and (pts is None or np.linalg.norm(pts[place[0]] - pts[i]) <= merge_m):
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

    from mov3d.demos.format import EPISODE_LAYOUT, episode_folders

    first = None
    if not (Path(episode) / "low_dim_obs.pkl").exists():
        found = next(iter(episode_folders(Path(episode))), None) if Path(episode).is_dir() else None
        if found is None:
            raise Mov3dError(f"{episode}: not an episode folder (give one, e.g. DEMOS/{EPISODE_LAYOUT} with N = 0, or "
                             f"a demonstrations folder holding episodes)")
        episode = first = found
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

    def axes_at(T: np.ndarray):  # draw a frame's x, y, z axes (PIL clips to the image) -> its origin's pixel
        ends, z = pix(np.vstack([T[:3, 3], T[:3, 3] + T[:3, :3].T * axis_length]))
        if z[0] <= 0:
            return None
        for k in range(3):
            if z[k + 1] > 0:
                draw.line([tuple(ends[0]), tuple(ends[k + 1])], fill=AXIS_COLOURS[k], width=max(2, round(2 * s)))
        return tuple(ends[0] / s - 0.5)

    origin = axes_at(np.eye(4))
    base_pixel = None
    bp = ep.meta.get("robot_base_pose")
    if bp is not None and not np.allclose(bp, [0, 0, 0, 0, 0, 0, 1], atol=1e-6):
        from mov3d.geometry import make_transform

        base_pixel = axes_at(make_transform(bp[:3], bp[3:7]))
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
    labels = target_labels(uv[shown], [int(i) + 1 for i in shown], points=targets[shown])
    font = _font(max(12, round(2 * s)))
    taken: list = []
    for j, text in labels:
        p = uv[shown[j]]
        left = any(np.linalg.norm(q - p) < 2 * MERGE_PX for q in taken)  # lined up by this view, apart in space
        taken.append(p)
        x = p[0] - r - 1 - draw.textlength(text, font=font) if left else p[0] + r + 1  # ... so on the other side
        draw.text((x, p[1] - r), text, fill=(255, 255, 255), font=font, stroke_width=1, stroke_fill=(0, 0, 0))
    import io

    buf = io.BytesIO()
    img.save(buf, format="PNG")
    atomic_write_bytes(Path(out), buf.getvalue())
    frame = ep.meta.get("frame") or "base frame"
    return ShowSummary(Path(out), name, int(inside.sum()), int((~inside).sum()), origin, [t for _, t in labels],
                       frame if frame.endswith("frame") else f"{frame} frame", (w, h), base_pixel, first)

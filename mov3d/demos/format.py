"""Write and read episodes in a layout modelled on RLBench's: the one home of the episode layout.

    DEMOS/<task>/all_variations/episodes/episode<N>/      episode_dir(DEMOS, task, N)
        low_dim_obs.pkl            per frame: gripper_pose [x y z qx qy qz qw], gripper_open, misc (cameras)
        variation_descriptions.pkl ["<task description>"]
        variation_number.pkl       0
        <camera>_rgb/<i>.png       RGB
        <camera>_depth/<i>.png     depth packed in 24-bit RGB, normalised between the camera's near and far
        meta.json                  mov3d's extras: task, seed, episode, cameras, keyframe steps, success
    DEMOS/<task>/frame.json                               generated tasks: the frame the poses are in, the robot
                                                          base's pose in it (read into each episode's meta)

mov3d's own pickles hold plain Python values only; any pickle is read with a restricted unpickler that refuses every
global it does not know (``rlbench.load_pickle``). Real RLBench episodes may also lie under
``<task>/variation<N>/episodes/episode<N>`` (``episode_folders`` finds both).
"""

from __future__ import annotations

import io
import json
import pickle
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mov3d.store.atomic import atomic_write_bytes

DEPTH_SCALE = 2**24 - 1  # RLBench's 24-bit depth packing
EPISODE_LAYOUT = "<task>/all_variations/episodes/episode<N>"  # for messages; the paths: episode_dir


def episodes_dir(out: Path, task: str) -> Path:
    """The folder holding a task's episodes: ``OUT/<task>/all_variations/episodes``."""
    return Path(out) / task / "all_variations" / "episodes"


def frame_record_path(out: Path, task: str) -> Path:
    """``OUT/<task>/frame.json``: the frame a task's generated episodes are in, and the robot base's pose in it."""
    return Path(out) / task / "frame.json"


def episode_dir(out: Path, task: str, n: int) -> Path:
    """Episode ``n`` of ``task`` under the demonstrations folder ``out``: ``OUT/<task>/all_variations/episodes/
    episode<n>`` (what ``demos generate`` and ``demos import`` write, ``episode_folders`` finds)."""
    return episodes_dir(out, task) / f"episode{int(n)}"


def pack_depth(depth_m: np.ndarray, near: float, far: float) -> np.ndarray:
    """Metric depth (H, W) -> (H, W, 3) uint8, RLBench style: d = (depth - near) / (far - near) in [0, 1],
    v = round(d * (2^24 - 1)), R = high byte, G = middle, B = low."""
    d = np.clip((np.asarray(depth_m, np.float64) - near) / (far - near), 0.0, 1.0)
    v = np.floor(d * DEPTH_SCALE + 0.5).astype(np.uint32)
    return np.stack([(v >> 16) & 255, (v >> 8) & 255, v & 255], axis=-1).astype(np.uint8)


def unpack_depth(rgb: np.ndarray, near: float, far: float) -> np.ndarray:
    """Inverse of ``pack_depth`` -> metric depth (H, W) float32."""
    v = rgb[..., 0].astype(np.uint32) << 16 | rgb[..., 1].astype(np.uint32) << 8 | rgb[..., 2].astype(np.uint32)
    return (near + v.astype(np.float64) / DEPTH_SCALE * (far - near)).astype(np.float32)


@dataclass
class Frame:
    """One stored observation: per camera (rgb, depth metres, intrinsics 3x3, extrinsics cam->world 4x4)."""

    cameras: dict  # name -> {"rgb", "depth", "intrinsics", "extrinsics", "near", "far"}
    gripper_pose: np.ndarray  # [7] x y z qx qy qz qw
    gripper_open: float
    step: int = 0


@dataclass
class Episode:
    task: str
    frames: list[Frame]
    keyframes: list[int]  # indices into frames that are keyframes (mov3d demos: all frames after the first)
    description: str = ""
    meta: dict = field(default_factory=dict)
    folder: Path | None = None  # where it was read from (None: not read from disk)


def _png(arr: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def write_episode(folder: Path, ep: Episode) -> None:
    """Write ``ep`` under ``folder`` (= .../episodes/episode<N>)."""
    folder = Path(folder)
    low_dim = []
    for i, fr in enumerate(ep.frames):
        misc = {}
        for cam, c in fr.cameras.items():
            atomic_write_bytes(folder / f"{cam}_rgb" / f"{i}.png", _png(c["rgb"]))
            atomic_write_bytes(folder / f"{cam}_depth" / f"{i}.png", _png(pack_depth(c["depth"], c["near"], c["far"])))
            misc[f"{cam}_camera_intrinsics"] = np.asarray(c["intrinsics"]).tolist()
            misc[f"{cam}_camera_extrinsics"] = np.asarray(c["extrinsics"]).tolist()
            misc[f"{cam}_camera_near"] = float(c["near"])
            misc[f"{cam}_camera_far"] = float(c["far"])
        low_dim.append({"gripper_pose": np.asarray(fr.gripper_pose, float).tolist(),
                        "gripper_open": float(fr.gripper_open), "step": int(fr.step), "misc": misc})
    atomic_write_bytes(folder / "low_dim_obs.pkl", pickle.dumps(low_dim, protocol=4))
    atomic_write_bytes(folder / "variation_descriptions.pkl", pickle.dumps([ep.description], protocol=4))
    atomic_write_bytes(folder / "variation_number.pkl", pickle.dumps(0, protocol=4))
    meta = {"task": ep.task, "keyframes": ep.keyframes, "cameras": sorted(ep.frames[0].cameras), **ep.meta}
    atomic_write_bytes(folder / "meta.json", (json.dumps(meta, indent=1, sort_keys=True) + "\n").encode())


def _read_png(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def read_episode(folder: Path, cameras=None, images: bool = True) -> Episode:
    """An episode folder (mov3d's own or RLBench's) -> ``Episode`` (RLBench pickles via the safe unpickler).
    ``images=False``: poses, gripper states and keyframes only (every frame's ``cameras`` empty)."""
    from mov3d.demos.rlbench import load_pickle, observations_of

    folder = Path(folder)
    meta_path = folder / "meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    low_dim = observations_of(load_pickle(folder / "low_dim_obs.pkl"))
    desc = ""
    if (folder / "variation_descriptions.pkl").exists():
        d = load_pickle(folder / "variation_descriptions.pkl")
        desc = d[0] if isinstance(d, list) and d else str(d)
    cams = cameras or meta.get("cameras") or sorted(p.name[:-4] for p in folder.glob("*_rgb") if p.is_dir())
    n = len(low_dim)
    frames = []
    for i in range(n):
        obs = low_dim[i]
        misc = obs.get("misc", {}) or {}
        cam_data = {}
        for cam in cams:
            rgb_path = folder / f"{cam}_rgb" / f"{i}.png"
            if not images or not rgb_path.exists():
                continue
            near = float(misc.get(f"{cam}_camera_near", 0.0))
            far = float(misc.get(f"{cam}_camera_far", 1.0))
            cam_data[cam] = {"rgb": _read_png(rgb_path),
                             "depth": unpack_depth(_read_png(folder / f"{cam}_depth" / f"{i}.png"), near, far),
                             "intrinsics": np.asarray(misc.get(f"{cam}_camera_intrinsics", np.eye(3)), float),
                             "extrinsics": np.asarray(misc.get(f"{cam}_camera_extrinsics", np.eye(4)), float),
                             "near": near, "far": far}
        frames.append(Frame(cam_data, np.asarray(obs["gripper_pose"], float), float(obs["gripper_open"]),
                            int(obs.get("step", i))))
    if "keyframes" in meta:
        keys = list(range(1, n))  # mov3d stores the initial observation then one frame per keyframe
    else:
        from mov3d.demos.keyframes import keyframe_indices

        keys = keyframe_indices(np.array([f.gripper_pose[:3] for f in frames]),
                                np.array([f.gripper_open for f in frames]))
    task = meta.get("task") or episode_task(folder)
    rec = folder.parent.parent.parent / "frame.json"  # <task>/all_variations/episodes/episodeN -> <task>/frame.json
    if rec.is_file():
        try:
            for k, v in json.loads(rec.read_text()).items():
                meta.setdefault("frame" if k == "frame" else k, v)
        except ValueError:
            pass
    return Episode(task, frames, keys, desc, meta, folder)


def _is_episode(p: Path) -> bool:
    return p.is_dir() and (p / "low_dim_obs.pkl").exists()


def episode_folders(root: Path) -> Iterator[Path]:
    """Every episode folder under ``root``: <task>/all_variations/episodes/episodeN and
    <task>/variationN/episodes/episodeN. ``root`` may also be one task's folder, an ``episodes`` folder, or one
    episode folder (holding ``low_dim_obs.pkl``)."""
    root = Path(root)
    if _is_episode(root):
        yield root
        return
    found: list[Path] = []
    for patterns in (("*/all_variations/episodes/episode*", "*/variation*/episodes/episode*"),  # a demos folder
                     ("all_variations/episodes/episode*", "variation*/episodes/episode*"),  # one task's folder
                     ("episode*",)):  # an episodes folder
        found = [p for pattern in patterns for p in root.glob(pattern) if p.is_dir()]
        if found:
            break

    def key(p: Path):
        m = re.search(r"(\d+)$", p.name)
        return (str(p.parent), int(m.group(1)) if m else -1)

    yield from sorted(found, key=key)


def episode_task(folder: Path) -> str:
    """The task an episode folder belongs to (<task>/<variation>/episodes/episodeN)."""
    parents = Path(folder).resolve().parents
    return parents[2].name if len(parents) > 2 else Path(folder).name


def failure_row(folder: Path, e: BaseException) -> dict:
    """A failures row (the failures-manifest columns) for an episode that does not read."""
    return {"path": str(folder), "source": "demos", "stage": "demos", "error_type": type(e).__name__,
            "message": str(e) or type(e).__name__}


def iter_episodes(root: Path, tasks=None, cameras=None, failures: list | None = None,
                  images: bool = True) -> Iterator[Episode]:
    """The episodes under ``root`` (of ``tasks`` only, when given: other folders are not read; of ``cameras``
    only, when given).

    An episode that does not read (a truncated pickle, a missing image) is skipped with a warning and, when
    ``failures`` is a list, one failures row appended to it; the other episodes still come."""
    import logging

    for folder in episode_folders(root):
        if tasks and episode_task(folder) not in tasks:
            continue
        try:
            ep = read_episode(folder, cameras, images)
        except Exception as e:  # noqa: BLE001 - bad input never stops the other episodes
            logging.getLogger(__name__).warning("episode %s skipped: %s: %s", folder, type(e).__name__, e)
            if failures is not None:
                failures.append(failure_row(folder, e))
            continue
        yield ep


def demo_seeds(root: Path, tasks=None) -> dict[str, list]:
    """Per task, the [seed, episode seed] of every episode under ``root`` (from ``meta.json``, no image read):
    the layouts a policy trained on these demonstrations has seen. RLBench episodes have none ([None, None])."""
    out: dict[str, list] = {}
    for folder in episode_folders(root):
        task = episode_task(folder)
        if tasks and task not in tasks:
            continue
        meta_path = folder / "meta.json"
        meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
        task = meta.get("task", task)
        out.setdefault(task, []).append([meta.get("seed"), meta.get("episode_seed")])
    return out


def demos_sim(root: Path, tasks=None) -> str | None:
    """The simulator the episodes under ``root`` were generated in (their ``meta.json`` ``sim``); None where they
    record none (RLBench's, imported recordings) or disagree."""
    sims = set()
    for folder in episode_folders(root):
        if tasks and episode_task(folder) not in tasks:
            continue
        meta_path = folder / "meta.json"
        meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
        sims.add(meta.get("sim"))
    return next(iter(sims)) if len(sims) == 1 else None


def demos_fingerprint(root: Path, tasks=None) -> str:
    """The sha256 of every file of every episode under ``root`` (of ``tasks`` only, when given): over the sorted
    (path relative to ``root``, file sha256) pairs, so two folders holding the same episodes' bytes agree wherever
    they lie. A policy records it (policy.json ``demos.sha256``): the demonstrations it was trained on."""
    from mov3d.store.hashing import sha256_file, sha256_text

    root = Path(root)
    lines = []
    for folder in episode_folders(root):
        if tasks and episode_task(folder) not in tasks:
            continue
        for f in sorted(p for p in folder.rglob("*") if p.is_file()):
            lines.append(f"{f.relative_to(root).as_posix()} {sha256_file(f)}")
    return sha256_text("\n".join(sorted(lines)))


def target_extent(episodes) -> dict[str, np.ndarray]:
    """Per task, the [min, max] (2 x 3, metres) of every keyframe's gripper position: the targets a policy learns."""
    out: dict[str, list] = {}
    for ep in episodes:
        out.setdefault(ep.task, []).extend(np.asarray(ep.frames[k].gripper_pose[:3], float) for k in ep.keyframes)
    return {t: np.stack([np.min(p, axis=0), np.max(p, axis=0)]) for t, p in out.items() if p}


@dataclass
class DemosSummary:
    tasks: list = field(default_factory=list)  # (task, episodes, mean keyframes, keyframe target extent or None)
    failures: list = field(default_factory=list)  # failures rows
    hint: str = ""  # why nothing was found, and what to pass

    def lines(self) -> list:
        """What ``mov3d demos info`` prints: a line per task, then a table of the episodes that do not read."""
        out: list = []
        for t, n, k, ext in self.tasks:
            span = ", ".join(f"{a} {ext[0][i]:.2f}..{ext[1][i]:.2f}" for i, a in enumerate("xyz")) if ext is not None else "-"
            out.append(f"{t}: {n} episodes, {k:.1f} keyframes each; keyframe targets {span} m")
        if self.failures:
            from mov3d.stats.tables import rich_table

            out.append(rich_table("episodes that do not read", ("episode", "error", "message"),
                                  [(f["path"], f["error_type"], f["message"]) for f in self.failures], numeric=()))
        return out


def demos_summary(root: Path, require: bool = False) -> DemosSummary:
    """Tasks, episodes and keyframes under ``root`` (``mov3d demos info``); unreadable episodes become rows.
    ``require``: nothing readable under ``root`` is an error naming what to pass."""
    from collections import Counter

    root = Path(root)
    s = DemosSummary()
    eps, keys, extent = Counter(), Counter(), {}
    for ep in iter_episodes(root, failures=s.failures):
        eps[ep.task] += 1
        keys[ep.task] += len(ep.keyframes)
        for t, e in target_extent([ep]).items():  # 2 x 3: min, max of the keyframe targets
            extent[t] = e if t not in extent else np.stack([np.minimum(extent[t][0], e[0]), np.maximum(extent[t][1], e[1])])
    s.tasks = [(t, eps[t], keys[t] / eps[t], extent.get(t)) for t in sorted(eps)]
    if not eps and not s.failures:
        if not root.exists():
            s.hint = f"{root} does not exist"
        else:
            s.hint = (f"no episodes under {root}: expected TASK/all_variations/episodes/episodeN/ (or "
                      f"TASK/variationN/episodes/...) holding low_dim_obs.pkl; pass the demonstrations folder, one "
                      f"task's folder, or one episode folder")
    if require and not s.tasks and not s.failures:
        from mov3d.errors import Mov3dError

        raise Mov3dError(s.hint)
    return s


def episode_number(folder: Path) -> int | None:
    """N of an ``episode<N>`` folder (None for another name)."""
    m = re.search(r"(\d+)$", Path(folder).name)
    return int(m.group(1)) if m else None


def episodes_info(root: Path, failures: list | None = None) -> dict:
    """``mov3d demos info --json``: every episode under ``root`` (generated, RLBench or imported) with its
    keyframe targets, read without images:

        {"episodes": [{"task", "episode", "path", "keyframes": [{"position" [3] m, "quaternion" [4] x y z w,
                                                                 "gripper_open" bool}]}]}

    An episode that does not read is left out and, when ``failures`` is a list, one row appended to it."""
    out = []
    for ep in iter_episodes(root, failures=failures, images=False):
        keys = [{"position": [float(v) for v in ep.frames[k].gripper_pose[:3]],
                 "quaternion": [float(v) for v in ep.frames[k].gripper_pose[3:7]],
                 "gripper_open": bool(ep.frames[k].gripper_open > 0.5)} for k in ep.keyframes]
        out.append({"task": ep.task, "episode": episode_number(ep.folder), "path": str(ep.folder), "keyframes": keys})
    return {"episodes": out}

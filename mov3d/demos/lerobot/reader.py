"""A LeRobotDataset v3.0 on disk, read with pyarrow and PyAV: its metadata, each episode's rows and its camera
frames, whether the episodes share files (as lerobot's writer packs them) or not, videos or images.

``open_dataset(ROOT)`` reads ``meta/info.json`` (a folder without it is not a LeRobotDataset; a v2.x dataset is
refused with LeRobot's conversion command), the episode index (``meta/episodes/*/*.parquet``, statistics columns
left out), the tasks and mov3d's sidecar when present. ``LeRobotSource.rows(episode, columns)`` gives an episode's
rows (``dataset_from_index`` .. ``dataset_to_index`` of its data file) in frame order; ``frames(episode, key,
wanted)`` decodes a camera's frames at the wanted frame indices — from its video (``[from_timestamp,
to_timestamp)`` of its file), or, for ``image`` features, from the PNG / TIFF bytes in the data file (a TIFF depth
in ``depth_unit``: metres, or millimetres as a RealSense gives them).
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mov3d.demos.lerobot.layout import (CODEBASE_VERSION, DATA_PATH, DEPTH_SUFFIX, IMAGES_PREFIX, INFO_PATH,
                                        SIDECAR_PATH, TASKS_PATH, VIDEO_PATH, DepthCoding, is_camera, is_depth)
from mov3d.errors import Mov3dError


def is_lerobot_dataset(path: Path) -> bool:
    return (Path(path) / INFO_PATH).is_file()


@dataclass
class LeRobotSource:
    root: Path
    info: dict
    episodes: list[dict]  # the episode index's rows (no statistics), by episode_index
    tasks: list[str] = field(default_factory=list)
    sidecar: dict | None = None

    @property
    def features(self) -> dict:
        return self.info["features"]

    @property
    def fps(self) -> float:
        return float(self.info["fps"])

    def cameras(self) -> list[str]:
        """Colour cameras (``observation.images.<name>`` of 3 channels), in the features' order."""
        return [k[len(IMAGES_PREFIX):] if k.startswith(IMAGES_PREFIX) else k
                for k, s in self.features.items() if is_camera(s) and not is_depth(s) and s["shape"][-1] == 3]

    def color_key(self, camera: str) -> str:
        return IMAGES_PREFIX + camera if IMAGES_PREFIX + camera in self.features else camera

    def depth_keys(self) -> list[str]:
        return [k for k, s in self.features.items() if is_depth(s)]

    def depth_key(self, camera: str) -> str | None:
        """The depth feature of ``camera``: ``<colour key>_depth`` (LeRobot's robots' naming), else the one depth
        feature of a dataset with one colour camera."""
        key = self.color_key(camera) + DEPTH_SUFFIX
        if key in self.features and is_depth(self.features[key]):
            return key
        depths = self.depth_keys()
        return depths[0] if len(depths) == 1 and len(self.cameras()) == 1 else None

    def sidecar_episode(self, episode_index: int) -> dict:
        for e in (self.sidecar or {}).get("episodes", []):
            if int(e.get("episode_index", -1)) == episode_index:
                return e
        return {}

    # -- one episode ------------------------------------------------------------------------------------------
    def data_file(self, ep: dict) -> Path:
        return self.root / self.info.get("data_path", DATA_PATH).format(chunk_index=int(ep["data/chunk_index"]),
                                                                          file_index=int(ep["data/file_index"]))

    def rows(self, ep: dict, columns: list[str]) -> dict:
        """``columns`` of the episode's rows, in frame order: column -> numpy array ([T] or [T, D]), or a list for
        image structs."""
        import pyarrow.compute as pc
        import pyarrow.parquet as pq

        e = int(ep["episode_index"])
        t = pq.read_table(self.data_file(ep), columns=list(dict.fromkeys([*columns, "episode_index", "frame_index"])),
                          filters=[("episode_index", "=", e)])
        t = t.take(pc.sort_indices(t, [("frame_index", "ascending")]))
        if t.num_rows != int(ep["length"]):
            raise ValueError(f"episode {e}: {t.num_rows} rows in {self.data_file(ep).name}, the index says {ep['length']}")
        import pyarrow as pa

        out = {}
        for c in columns:
            col = t.column(c).combine_chunks()
            if self.features.get(c, {}).get("dtype") == "image":
                out[c] = col.to_pylist()
            elif pa.types.is_fixed_size_list(col.type):
                out[c] = np.asarray(col.flatten()).reshape(t.num_rows, col.type.list_size)
            else:
                out[c] = np.asarray(col.to_pylist())
        return out

    def frames(self, ep: dict, key: str, wanted: list[int], rows: dict | None = None) -> dict[int, np.ndarray]:
        """The frames ``wanted`` (indices within the episode) of camera feature ``key``: [H, W, 3] uint8 colour,
        or [H, W] float32 metres depth (0 = no reading)."""
        spec = self.features[key]
        want = set(int(i) for i in wanted)
        depth = is_depth(spec)
        out: dict[int, np.ndarray] = {}
        if spec["dtype"] == "video":
            from mov3d.demos.lerobot.video import read_video

            path = self.root / self.info.get("video_path", VIDEO_PATH).format(
                video_key=key, chunk_index=int(ep[f"videos/{key}/chunk_index"]),
                file_index=int(ep[f"videos/{key}/file_index"]))
            coding = DepthCoding.from_info(spec.get("info")) if depth else None
            for i, img in enumerate(read_video(path, float(ep[f"videos/{key}/from_timestamp"]),
                                               float(ep[f"videos/{key}/to_timestamp"]), coding, self.fps)):
                if i in want:
                    out[i] = img
                if len(out) == len(want):
                    break
        else:
            cells = (rows or self.rows(ep, [key]))[key]
            unit = (spec.get("info") or {}).get("depth_unit")
            for i in sorted(want):
                out[i] = decode_image(cells[i], depth, unit)
        missing = sorted(want - set(out))
        if missing:
            raise ValueError(f"{key}: frames {missing[:5]} of episode {ep['episode_index']} are not in its "
                             f"{'video' if spec['dtype'] == 'video' else 'rows'} ({len(out)} of {len(want)} read)")
        return out


def decode_image(cell, depth: bool, unit: str | None) -> np.ndarray:
    """An ``image`` feature's cell ({"bytes": PNG/TIFF, "path"}) -> [H, W, 3] uint8, or [H, W] float32 metres."""
    from PIL import Image

    data = cell.get("bytes") if isinstance(cell, dict) else cell
    with Image.open(io.BytesIO(data)) as im:
        if not depth:
            return np.asarray(im.convert("RGB"))
        a = np.asarray(im)
    a = a[..., 0] if a.ndim == 3 else a
    if np.issubdtype(a.dtype, np.floating) and unit != "mm":
        return a.astype(np.float32)
    return (a.astype(np.float32) / 1000.0).astype(np.float32)  # integers are millimetres (LeRobot's rule)


def open_dataset(root: Path) -> LeRobotSource:
    """The dataset under ``root`` (module docstring); one clear line when it is not one mov3d reads."""
    import pyarrow.parquet as pq

    root = Path(root)
    info_path = root / INFO_PATH
    if not info_path.is_file():
        raise Mov3dError(f"{root}: not a LeRobotDataset (no {INFO_PATH})")
    try:
        info = json.loads(info_path.read_text())
    except ValueError as e:
        raise Mov3dError(f"{info_path}: not JSON ({e})") from None
    version = str(info.get("codebase_version", ""))
    if version != CODEBASE_VERSION:
        hint = (" (convert it: python -m lerobot.scripts.convert_dataset_v21_to_v30 --repo-id=...)"
                if version.startswith("v2") else "")
        raise Mov3dError(f"{root}: a LeRobotDataset {version or 'without codebase_version'}; mov3d reads "
                         f"{CODEBASE_VERSION}{hint}")
    files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        raise Mov3dError(f"{root}: no episode index (meta/episodes/chunk-*/file-*.parquet)")
    episodes = []
    for f in files:
        schema = pq.read_schema(f)
        cols = [n for n in schema.names if not n.startswith("stats/")]
        episodes.extend(pq.read_table(f, columns=cols).to_pylist())
    episodes.sort(key=lambda e: int(e["episode_index"]))
    tasks: list[str] = []
    if (root / TASKS_PATH).exists():
        t = pq.read_table(root / TASKS_PATH)
        if "task" in t.column_names:
            order = np.argsort(np.asarray(t.column("task_index").to_pylist()))
            tasks = [t.column("task").to_pylist()[i] for i in order]
    sidecar = json.loads((root / SIDECAR_PATH).read_text()) if (root / SIDECAR_PATH).exists() else None
    return LeRobotSource(root, info, episodes, tasks, sidecar)

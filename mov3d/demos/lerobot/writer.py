"""A LeRobotDataset v3.0 written episode by episode, resumable, without lerobot (``layout``'s format; the slow
check ``tests/lerobot_check.py`` loads the result with lerobot 0.6.1's own ``LeRobotDataset``).

Each episode is written when it ends, to files of its own: ``data/chunk-C/file-F.parquet`` and, per camera,
``videos/<feature>/chunk-C/file-F.mp4`` (chunk C: the task's, in the order tasks first came to the dataset; file F:
the episode's number within its task), the videos streamed frame by frame as they come (``VideoWriter``: memory
holds one episode's state and action rows and its sampled statistics frames, never its video), then a record
``meta/mov3d-episodes/chunk-C/file-F.json`` (length, statistics, task, seeds) written last: an episode is complete
when its record exists (``has``), so a killed run redoes at most the episode it was writing. ``finalize`` numbers
the complete episodes in (chunk, file) order, writes each data file's indices (rewriting only files whose bytes
change), and writes the episode index, the tasks, the statistics, ``info.json`` and the sidecar. LeRobot's own
writer packs several episodes into one file up to a size; one file per episode is the same format (every episode
row names its files), which LeRobot reads as it reads its own.
"""

from __future__ import annotations

import io
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mov3d.demos.lerobot import stats as st
from mov3d.demos.lerobot.layout import (ACTION, DATA_PATH, EPISODES_PATH, INFO_PATH, RECORDS_DIR, SIDECAR_PATH, STATE,
                                        STATS_PATH, TASKS_PATH, VIDEO_PATH, CameraSpec, DepthCoding, camera_features,
                                        camera_key, depth_key, index_features, info_json, vector_feature)
from mov3d.demos.lerobot.video import VideoWriter
from mov3d.errors import Mov3dError
from mov3d.store.atomic import atomic_write_bytes, replace_if_changed

log = logging.getLogger(__name__)

SIDECAR_FORMAT = "mov3d-lerobot-sidecar/1"


def _json_bytes(doc) -> bytes:
    return (json.dumps(doc, indent=4) + "\n").encode()


def _parquet_bytes(table, row_group_size: int | None = None) -> bytes:
    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(table, buf, compression="snappy", row_group_size=row_group_size)
    return buf.getvalue()


def hf_metadata(features: dict) -> bytes:
    """The ``huggingface`` schema metadata LeRobot's data files carry (the features as ``datasets`` types)."""
    out = {}
    for key, spec in features.items():
        if spec["dtype"] in ("video", "image"):
            continue
        value = {"dtype": spec["dtype"], "_type": "Value"}
        out[key] = value if key in ("timestamp", "frame_index", "episode_index", "index", "task_index") else \
            {"feature": value, "length": int(spec["shape"][0]), "_type": "List"}
    return json.dumps({"info": {"features": out}}).encode()


@dataclass
class EpisodeRecord:
    """What ``finalize`` needs of one complete episode (its record file)."""

    task: str  # mov3d's task name
    description: str  # the LeRobot task (the task's description)
    chunk: int
    file: int
    length: int
    stats: dict  # feature -> statistics (JSON values)
    meta: dict = field(default_factory=dict)  # seeds, keyframe frames, ... (the sidecar's episode entry)


class LeRobotWriter:
    """A LeRobotDataset under ``root`` (module docstring). ``cameras``: the RGB-D cameras (``CameraSpec``);
    ``state_names``, ``action_names``: the two vectors' element names; ``frame``: the frame poses and extrinsics are
    in; ``sidecar``: dataset-wide entries of ``meta/mov3d.json`` (the simulator, ...)."""

    def __init__(self, root: Path, fps: int, cameras: list[CameraSpec], state_names: list[str],
                 action_names: list[str], robot_type: str | None = None, frame: str = "base",
                 sidecar: dict | None = None, coding: DepthCoding = DepthCoding(), depth: bool = True):
        self.root, self.fps, self.cameras, self.coding = Path(root), int(fps), list(cameras), coding
        self.robot_type, self.frame, self.depth = robot_type, frame, bool(depth)
        features: dict = {}
        for c in self.cameras:
            f = camera_features(c.name, c.height, c.width, self.fps, c.K, c.T_base_camera, frame, coding)
            features.update(f if depth else {camera_key(c.name): f[camera_key(c.name)]})
        features[STATE] = vector_feature(state_names)
        features[ACTION] = vector_feature(action_names)
        features.update(index_features())
        self.features = features
        self.sidecar_extra = dict(sidecar or {})
        self.task_chunks: dict[str, int] = {}
        self._check_existing()

    # -- the dataset already on disk ------------------------------------------------------------------------------
    def _check_existing(self) -> None:
        side = self.root / SIDECAR_PATH
        if side.exists():
            doc = json.loads(side.read_text())
            if doc.get("features") != json.loads(json.dumps(self.features)) or doc.get("fps") != self.fps:
                raise Mov3dError(f"{self.root} already holds a LeRobot dataset with other cameras, state, action or "
                                 f"fps: pass another --as-lerobot folder (or remove it)")
            self.task_chunks = {k: int(v) for k, v in doc.get("task_chunks", {}).items()}
        elif (self.root / INFO_PATH).exists():
            raise Mov3dError(f"{self.root} holds a LeRobot dataset mov3d did not write: pass another --as-lerobot folder")
        for rec in self.records():
            self.task_chunks.setdefault(rec.task, rec.chunk)

    def chunk_of(self, task: str) -> int:
        if task not in self.task_chunks:
            self.task_chunks[task] = max(self.task_chunks.values(), default=-1) + 1
        return self.task_chunks[task]

    def record_path(self, chunk: int, file: int) -> Path:
        return self.root / RECORDS_DIR / f"chunk-{chunk:03d}" / f"file-{file:03d}.json"

    def has(self, task: str, n: int) -> bool:
        """Episode ``n`` of ``task`` is complete."""
        return task in self.task_chunks and self.record_path(self.task_chunks[task], n).exists()

    def records(self) -> list[EpisodeRecord]:
        """Every complete episode, in (chunk, file) order."""
        folder = self.root / RECORDS_DIR
        out = []
        for p in sorted(folder.glob("chunk-*/file-*.json")) if folder.exists() else []:
            d = json.loads(p.read_text())
            out.append(EpisodeRecord(d["task"], d["description"], int(d["chunk"]), int(d["file"]), int(d["length"]),
                                     d["stats"], d.get("meta", {})))
        return sorted(out, key=lambda r: (r.chunk, r.file))

    # -- one episode ----------------------------------------------------------------------------------------------
    def episode(self, task: str, n: int, length: int, description: str, meta: dict | None = None) -> EpisodeWriter:
        """The writer of episode ``n`` of ``task``, ``length`` frames (known in advance: the statistics' samples)."""
        return EpisodeWriter(self, task, self.chunk_of(task), n, length, description, dict(meta or {}))

    # -- the dataset ----------------------------------------------------------------------------------------------
    def finalize(self) -> dict:
        """Number the complete episodes and write every index file (module docstring) -> totals."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        recs = self.records()
        tasks: dict[str, int] = {}
        for r in recs:
            tasks.setdefault(r.description, len(tasks))
        rows, ep_stats, offset = [], [], 0
        for e, r in enumerate(recs):
            path = self.root / DATA_PATH.format(chunk_index=r.chunk, file_index=r.file)
            t = pq.read_table(path)
            n = t.num_rows
            t = t.set_column(t.schema.get_field_index("episode_index"), "episode_index", pa.array(np.full(n, e), pa.int64()))
            t = t.set_column(t.schema.get_field_index("index"), "index", pa.array(np.arange(offset, offset + n), pa.int64()))
            t = t.set_column(t.schema.get_field_index("task_index"), "task_index",
                             pa.array(np.full(n, tasks[r.description]), pa.int64()))
            t = t.replace_schema_metadata({"huggingface": hf_metadata(self.features)})
            replace_if_changed(path, _parquet_bytes(t))
            s = st.from_json(r.stats)
            frames = np.arange(n)
            s["timestamp"] = st.vector_stats((frames / self.fps).astype(np.float32))
            s["frame_index"] = st.vector_stats(frames)
            s["episode_index"] = st.vector_stats(np.full(n, e))
            s["index"] = st.vector_stats(np.arange(offset, offset + n))
            s["task_index"] = st.vector_stats(np.full(n, tasks[r.description]))
            s = {k: s[k] for k in self.features if k in s}
            ep_stats.append(s)
            row = {"episode_index": e, "tasks": [r.description], "length": n, "data/chunk_index": r.chunk,
                   "data/file_index": r.file, "dataset_from_index": offset, "dataset_to_index": offset + n}
            for c in self.cameras:
                for key in (camera_key(c.name), depth_key(c.name)) if self.depth else (camera_key(c.name),):
                    row.update({f"videos/{key}/chunk_index": r.chunk, f"videos/{key}/file_index": r.file,
                                f"videos/{key}/from_timestamp": 0.0, f"videos/{key}/to_timestamp": n / self.fps})
            for key, fs in s.items():
                for k, v in fs.items():
                    row[f"stats/{key}/{k}"] = np.asarray(v).tolist()
            row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = 0, 0
            rows.append(row)
            offset += n
        if rows:
            replace_if_changed(self.root / EPISODES_PATH.format(chunk_index=0, file_index=0),
                               _parquet_bytes(pa.Table.from_pylist(rows, schema=self._episodes_schema(rows[0]))))
        replace_if_changed(self.root / TASKS_PATH, _parquet_bytes(tasks_table(list(tasks))))
        replace_if_changed(self.root / STATS_PATH, _json_bytes(st.to_json(st.aggregate(ep_stats)) if ep_stats else {}))
        replace_if_changed(self.root / INFO_PATH, _json_bytes(info_json(self.features, self.fps, len(recs), offset,
                                                                        len(tasks), self.robot_type)))
        sidecar = {"format": SIDECAR_FORMAT, **self.sidecar_extra, "frame": self.frame, "fps": self.fps,
                   "features": self.features, "task_chunks": self.task_chunks,
                   "episodes": [{"episode_index": e, "task": r.task, "episode": r.file, **r.meta}
                                for e, r in enumerate(recs)]}
        replace_if_changed(self.root / SIDECAR_PATH, _json_bytes(sidecar))
        return {"episodes": len(recs), "frames": offset, "tasks": len(tasks)}

    @staticmethod
    def _episodes_schema(row: dict):
        import pyarrow as pa

        fields = []
        for k, v in row.items():
            if k == "tasks":
                typ = pa.list_(pa.string())
            elif k.endswith("/count"):
                typ = pa.list_(pa.int64())
            elif k.startswith("stats/"):
                depth = np.asarray(v).ndim
                typ = pa.float64()
                for _ in range(depth):
                    typ = pa.list_(typ)
            elif k.endswith("_timestamp"):
                typ = pa.float64()
            else:
                typ = pa.int64()
            fields.append((k, typ))
        return pa.schema(fields)


def tasks_table(tasks: list[str]):
    """``meta/tasks.parquet``: the task strings as a pandas-indexed table (index ``task``, column ``task_index``),
    as LeRobot writes it with pandas and reads it back (``pd.read_parquet(...).index`` = the tasks)."""
    import pyarrow as pa

    pandas_meta = {"index_columns": ["task"],
                   "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode",
                                       "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
                   "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                                "numpy_type": "int64", "metadata": None},
                               {"name": "task", "field_name": "task", "pandas_type": "unicode",
                                "numpy_type": "object", "metadata": None}],
                   "attributes": {}, "creator": {"library": "pyarrow", "version": pa.__version__},
                   "pandas_version": "2.3.3"}
    schema = pa.schema([("task_index", pa.int64()), ("task", pa.string())],
                       metadata={"pandas": json.dumps(pandas_meta)})
    return pa.Table.from_pydict({"task_index": list(range(len(tasks))), "task": tasks}, schema=schema)


class EpisodeWriter:
    """One episode's frames -> its files (``LeRobotWriter.episode``). ``add`` per frame, then ``close``; on an
    exception inside ``with``, the partial videos are removed and no record is written."""

    def __init__(self, ds: LeRobotWriter, task: str, chunk: int, n: int, length: int, description: str, meta: dict):
        self.ds, self.task, self.chunk, self.n, self.length = ds, task, chunk, n, int(length)
        self.description, self.meta = description, meta
        self.sampled = set(st.sample_indices(self.length))
        self.samples: dict[str, list] = {}
        self.states: list = []
        self.actions: list = []
        self.videos: dict[str, VideoWriter] = {}
        self.depth_keys = {depth_key(c.name) for c in ds.cameras}
        for c in ds.cameras:
            for key, coding in ((camera_key(c.name), None), (depth_key(c.name), ds.coding))[:2 if ds.depth else 1]:
                path = ds.root / VIDEO_PATH.format(video_key=key, chunk_index=chunk, file_index=n)
                self.videos[key] = VideoWriter(path, ds.fps, c.width, c.height, coding)

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            for v in self.videos.values():
                v.abort()

    def add(self, rgb: dict, depth: dict, state, action) -> None:
        """One frame: ``rgb`` camera -> [H, W, 3] uint8, ``depth`` camera -> [H, W] float32 metres (0: no reading),
        ``state`` and ``action`` vectors."""
        t = len(self.states)
        if t >= self.length:
            raise ValueError(f"episode declared {self.length} frames; frame {t} added")
        for c in self.ds.cameras:
            self.videos[camera_key(c.name)].write(rgb[c.name])
            if t in self.sampled:
                self.samples.setdefault(camera_key(c.name), []).append(np.asarray(rgb[c.name])[::2, ::2])
            if self.ds.depth:
                self.videos[depth_key(c.name)].write(depth[c.name])
                if t in self.sampled:
                    self.samples.setdefault(depth_key(c.name), []).append(
                        np.asarray(depth[c.name], np.float32)[::2, ::2, None])
        self.states.append(np.asarray(state, np.float32))
        self.actions.append(np.asarray(action, np.float32))

    def close(self) -> None:
        import pyarrow as pa

        if len(self.states) != self.length:
            raise ValueError(f"episode declared {self.length} frames, {len(self.states)} added")
        for v in self.videos.values():
            v.close()
        n = self.length
        S, A = np.stack(self.states), np.stack(self.actions)
        table = pa.table({STATE: pa.FixedSizeListArray.from_arrays(pa.array(S.ravel(), pa.float32()), S.shape[1]),
                          ACTION: pa.FixedSizeListArray.from_arrays(pa.array(A.ravel(), pa.float32()), A.shape[1]),
                          "timestamp": pa.array((np.arange(n) / self.ds.fps).astype(np.float32), pa.float32()),
                          "frame_index": pa.array(np.arange(n), pa.int64()),
                          "episode_index": pa.array(np.zeros(n, np.int64), pa.int64()),  # numbered by finalize
                          "index": pa.array(np.arange(n), pa.int64()),
                          "task_index": pa.array(np.zeros(n, np.int64), pa.int64())})
        atomic_write_bytes(self.ds.root / DATA_PATH.format(chunk_index=self.chunk, file_index=self.n), _parquet_bytes(table))
        stats = {}
        for key in self.ds.features:
            if key in self.samples:
                stats[key] = st.image_stats(np.stack(self.samples[key]), key in self.depth_keys)
        stats[STATE], stats[ACTION] = st.vector_stats(S), st.vector_stats(A)
        record = {"task": self.task, "description": self.description, "chunk": self.chunk, "file": self.n,
                  "length": n, "stats": st.to_json(stats), "meta": self.meta}
        atomic_write_bytes(self.ds.record_path(self.chunk, self.n), _json_bytes(record))

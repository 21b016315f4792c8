"""Streaming multiview samples from WebDataset shards: ``shards -> samples -> views -> tensors``.

Each stage is a small function (webdataset style). The pipeline per (rank, worker):

1. ``epoch_shards``: the split's shard list, shuffled per epoch with a seeded RNG, then dealt to ranks
   (``i % world == rank``) and, inside a rank, to DataLoader workers (``j % workers == worker``);
2. ``wds.tarfile_to_samples``: tar members grouped into samples (a broken tar is skipped and counted);
3. ``wds.shuffle``: a shuffle buffer with a seeded ``random.Random`` (same order on every run);
4. ``skip``: on resume, the samples this worker had already taken out of the shuffle buffer in this epoch
   are replayed (tar reading and shuffling are cheap) and dropped before decoding;
5. ``decode_sample``: JSON + the RGB views (cv2; depth is not decoded for pretraining), resized to the model's
   image size; the number and names of views come from the sample's own metadata; corrupt samples are
   counted and skipped, never fatal; a source filter (``exclude_sources``) drops e.g. ScanNet samples;
6. ``batches``: fixed-size batches of uint8 tensors ``[B, V, 3, H, W]``.

Every batch carries ``consumed`` (samples this worker has taken from its shuffle buffer this epoch) and ``worker``, so a checkpoint
can record exactly where each stream was and ``--resume`` continues with the same data order.

Steps per epoch are fixed in advance from the shard sizes (the wids index), as the minimum over ranks of the
number of full batches, so every rank takes the same number of steps and DDP can never hang on an uneven
split.
"""

from __future__ import annotations

import json
import logging
import random
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from mov3d.errors import Mov3dError
from mov3d.shards.members import META, rgb_member

log = logging.getLogger(__name__)



@dataclass(frozen=True)
class ShardList:
    """A split's shards with their sample counts (from the wids index written by ``mov3d render``) and, where
    the build's manifests are beside the shards, the samples of each source per shard (so that a source filter
    is counted before training, not discovered as an exhausted stream)."""

    urls: tuple[str, ...]
    samples: tuple[int, ...]
    sources: tuple[dict, ...] | None = None  # per shard {source: samples}; None = not known (shard URLs)

    @classmethod
    def from_dir(cls, shards_dir: str | Path, split: str) -> "ShardList":
        folder = Path(shards_dir)
        index = folder / f"{split}.wids.json"
        if not index.exists():
            raise Mov3dError(f"no {index}: point --shards at a folder written by `mov3d render`")
        doc = json.loads(index.read_text())
        entries = [e for e in doc["shardlist"] if e["nsamples"] > 0]
        sources = _sources_per_shard(folder, [e["url"] for e in entries])
        return cls(tuple(str(folder / e["url"]) for e in entries), tuple(int(e["nsamples"]) for e in entries), sources)

    def count(self, i: int, exclude_sources: tuple[str, ...] = ()) -> int:
        """Samples of shard ``i`` that pass the source filter (all of them where sources are not known)."""
        if not exclude_sources or self.sources is None:
            return self.samples[i]
        return sum(n for src, n in self.sources[i].items() if src not in exclude_sources)

    @classmethod
    def from_urls(cls, urls: list[str], samples_per_shard: int) -> "ShardList":
        """Remote / ``pipe:`` shards: sizes are not listed, so every shard counts as ``samples_per_shard``."""
        return cls(tuple(urls), tuple([samples_per_shard] * len(urls)))

    def __len__(self) -> int:
        return len(self.urls)


def _sources_per_shard(folder: Path, shard_names: list[str]) -> tuple[dict, ...] | None:
    """{source: samples} per shard from the build's manifests (``WORK/manifests/splits.parquet`` joined with
    ``clouds.parquet`` on sample_id), when ``folder`` is a work directory's ``shards/``; else None."""
    manifests = folder.parent / "manifests"
    splits, clouds = manifests / "splits.parquet", manifests / "clouds.parquet"
    if not (splits.exists() and clouds.exists()):
        return None
    import pyarrow.parquet as pq

    source_of = dict(zip(*pq.read_table(clouds, columns=["sample_id", "source"]).to_pydict().values()))
    per: dict[str, dict] = {name: {} for name in shard_names}
    t = pq.read_table(splits, columns=["sample_id", "shard"]).to_pydict()
    for sid, shard in zip(t["sample_id"], t["shard"]):
        if shard in per and sid in source_of:
            d = per[shard]
            d[source_of[sid]] = d.get(source_of[sid], 0) + 1
    return tuple(per[name] for name in shard_names)


def expand_urls(spec: str) -> list[str]:
    """``a-{000000..000009}.tar`` brace ranges or ``;``-separated lists (webdataset's own syntax)."""
    import braceexpand

    return [u for part in spec.split(";") for u in braceexpand.braceexpand(part)]


def epoch_shards(shards: ShardList, epoch: int, seed: int, rank: int, world: int, workers: int) -> list[list[int]]:
    """Shard indices per DataLoader worker of ``rank`` for ``epoch`` (deterministic)."""
    order = list(range(len(shards)))
    random.Random(seed * 1_000_003 + epoch).shuffle(order)
    mine = order[rank::world]
    return [mine[w::workers] for w in range(workers)]


def steps_per_epoch(shards: ShardList, epoch: int, seed: int, world: int, workers: int, batch: int,
                    exclude_sources: tuple[str, ...] = ()) -> int:
    """Full batches every rank can take this epoch (the minimum over ranks), counting only the samples that pass
    the source filter where the shards' sources are known."""
    per_rank = []
    for r in range(world):
        per_rank.append(sum(sum(shards.count(i, exclude_sources) for i in ws) // batch
                            for ws in epoch_shards(shards, epoch, seed, r, world, workers)))
    n = min(per_rank) if per_rank else 0
    if n == 0:
        left = f" after excluding {', '.join(exclude_sources)}" if exclude_sources else ""
        raise Mov3dError(f"{len(shards)} shards{left} are too few for {world} rank(s) x {workers} loader worker(s) at "
                         f"batch {batch}: every worker needs at least one full batch (render with a smaller "
                         f"--shard-size, or lower pretrain.batch_size or pretrain.loader_workers{_cpu_hint()})")
    return n


#: the recipes sized for a CPU (named in the shard-count error on a machine without CUDA)
CPU_PRETRAIN_RECIPES = ("pretrain_tiny", "pretrain_metaworld_cpu")


def _cpu_hint() -> str:
    if torch.cuda.is_available():
        return ""
    return "; this machine has no CUDA GPU: use a CPU recipe, --config " + " or --config ".join(CPU_PRETRAIN_RECIPES)


@dataclass
class DecodeStats:
    corrupt: int = 0
    filtered: int = 0
    examples: list = field(default_factory=list)


def decode_sample(sample: dict, img_size: int, exclude_sources: tuple[str, ...], stats: DecodeStats) -> dict | None:
    """Raw tar sample -> {"key", "views", "source", "imgs" uint8 [V, 3, S, S]} or None (filtered/corrupt)."""
    import cv2

    key = sample.get("__key__", "?")
    try:
        meta = json.loads(sample[META])
        source = meta["manifest"]["source"]
        if source in exclude_sources:
            stats.filtered += 1
            return None
        names = [v["name"] for v in meta["views"]]
        views = []
        for n in names:
            img = cv2.imdecode(np.frombuffer(sample[rgb_member(n)], np.uint8), cv2.IMREAD_COLOR)
            if img is None:
                raise ValueError(f"{rgb_member(n)} does not decode")
            if img.shape[0] != img_size:
                img = cv2.resize(img, (img_size, img_size), interpolation=cv2.INTER_AREA)
            views.append(img[:, :, ::-1].transpose(2, 0, 1))  # BGR HWC -> RGB CHW
        return {"key": key, "views": tuple(names), "source": source,
                "imgs": torch.from_numpy(np.ascontiguousarray(np.stack(views)))}
    except Exception as e:  # corrupt JSON / PNG / missing member: count, log, go on
        stats.corrupt += 1
        if len(stats.examples) < 5:
            stats.examples.append(f"{key}: {type(e).__name__}: {e}")
        log.warning("skipping corrupt sample %s: %s: %s", key, type(e).__name__, e)
        return None


class MultiviewStream(torch.utils.data.IterableDataset):
    """One epoch of batches for one rank (use a DataLoader with ``batch_size=None``)."""

    def __init__(self, shards: ShardList, epoch: int, seed: int, rank: int, world: int, workers: int,
                 batch: int, img_size: int, shuffle_buffer: int = 1000, exclude_sources=(),
                 skip: list[int] | None = None, rotate: int = 0):
        self.shards, self.epoch, self.seed = shards, epoch, seed
        self.rank, self.world, self.workers = rank, world, max(1, workers)
        self.batch, self.img_size, self.buffer = batch, img_size, shuffle_buffer
        self.exclude = tuple(exclude_sources)
        self.skip = skip or [0] * self.workers
        self.rotate = rotate

    def _worker(self) -> int:
        """The stream this DataLoader worker serves (rotated on resume, see pretrain.run_pretrain)."""
        info = torch.utils.data.get_worker_info()
        return ((0 if info is None else info.id) + self.rotate) % self.workers

    def __iter__(self) -> Iterator[dict]:
        import webdataset as wds

        w = self._worker()
        mine = epoch_shards(self.shards, self.epoch, self.seed, self.rank, self.world, self.workers)[w]
        stats = DecodeStats()
        raw = wds.tarfile_samples(iter([{"url": self.shards.urls[i]} for i in mine]), handler=wds.warn_and_continue)
        rng = random.Random(((self.seed * 1_000_003 + self.epoch) * 1009 + self.rank) * 101 + w)
        shuffle = wds.filters.shuffle(self.buffer, initial=min(self.buffer, 100), rng=rng)
        stream = shuffle(raw) if self.buffer > 1 else raw
        consumed = 0  # samples that left the shuffle buffer (what a resume replays and drops before decoding)
        buf: list[dict] = []
        for s in stream:
            consumed += 1
            if consumed <= self.skip[w]:
                continue
            d = decode_sample(s, self.img_size, self.exclude, stats)
            if d is None:
                continue
            if buf and d["views"] != buf[0]["views"]:
                stats.corrupt += 1
                log.warning("skipping %s: its views %s differ from the batch's %s", d["key"], d["views"], buf[0]["views"])
                continue
            buf.append(d)
            if len(buf) == self.batch:
                yield {"imgs": torch.stack([b["imgs"] for b in buf]), "views": buf[0]["views"],
                       "sources": [b["source"] for b in buf], "keys": [b["key"] for b in buf],
                       "worker": w, "consumed": consumed, "corrupt": stats.corrupt, "filtered": stats.filtered}
                buf = []

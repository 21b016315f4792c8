"""Numbers about a (possibly partial) build, streamed from the Parquet manifests."""

from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import dataclass, field

import numpy as np
import pyarrow.parquet as pq

from mov3d.store.layout import WorkDir


@dataclass
class BuildSummary:
    clouds: Counter = field(default_factory=Counter)  # (source, variant) -> clouds
    points: dict = field(default_factory=dict)  # (source, variant) -> (min, median, max) points per cloud
    extent: dict = field(default_factory=dict)  # (source, variant) -> median largest bbox extent
    licenses: Counter = field(default_factory=Counter)
    synthetic: int = 0
    failures: Counter = field(default_factory=Counter)  # (stage, error_type) -> count
    failure_examples: dict = field(default_factory=dict)
    splits: Counter = field(default_factory=Counter)  # split -> samples (splits.parquet)
    shards: dict = field(default_factory=lambda: {"count": 0, "samples": 0, "bytes": 0})

    @property
    def total_clouds(self) -> int:
        return sum(self.clouds.values())

    def against_targets(self, targets: dict | None) -> list[dict]:
        """Per (source, variant): clouds, the recipe's target (key ``source`` or ``source_variant``), missing."""
        rows = []
        for (s, v), n in sorted(self.clouds.items()):
            row = {"source": s, "variant": v, "key": f"{s}/{v}".rstrip("/"), "clouds": n}
            t = (targets or {}).get(f"{s}_{v}" if v else s)
            if t is not None:
                row["target"], row["missing"] = int(t), max(0, int(t) - n)
            rows.append(row)
        for key, t in sorted((targets or {}).items()):  # targets of sources not built at all
            s, _, v = key.partition("_")
            if (s, v) not in self.clouds:
                rows.append({"source": s, "variant": v, "key": f"{s}/{v}".rstrip("/"), "clouds": 0,
                             "target": int(t), "missing": int(t)})
        return rows

    def to_dict(self, targets: dict | None = None) -> dict:
        return {
            "clouds": self.against_targets(targets),
            "total_clouds": self.total_clouds,
            "points_per_cloud": {f"{s}/{v}".rstrip("/"): dict(zip(("min", "median", "max"), p))
                                 for (s, v), p in sorted(self.points.items())},
            "median_extent": {f"{s}/{v}".rstrip("/"): e for (s, v), e in sorted(self.extent.items())},
            "licenses": dict(self.licenses),
            "synthetic": self.synthetic,
            "failures": [{"stage": st, "error_type": et, "count": n, "example": self.failure_examples[(st, et)]}
                         for (st, et), n in sorted(self.failures.items())],
            "splits": dict(sorted(self.splits.items())),
            "shards": dict(self.shards),
        }


def summarize(work: WorkDir) -> BuildSummary:
    """Summary of ``work``'s manifests; missing manifests simply contribute nothing."""
    s = BuildSummary()
    pts: dict[tuple, list[int]] = defaultdict(list)
    ext: dict[tuple, list[float]] = defaultdict(list)
    if work.clouds_manifest.exists():
        cols = ["source", "variant", "n_points", "bbox_min", "bbox_max", "license", "synthetic"]
        for batch in pq.ParquetFile(work.clouds_manifest).iter_batches(columns=cols, batch_size=65536):
            d = batch.to_pydict()
            for src, var, n, lo, hi, lic, syn in zip(*(d[c] for c in cols)):
                key = (src, var or "")
                s.clouds[key] += 1
                pts[key].append(n)
                ext[key].append(float(np.max(np.subtract(hi, lo))))
                s.licenses[lic] += 1
                s.synthetic += bool(syn)
    for key, v in pts.items():
        a = np.asarray(v)
        s.points[key] = (int(a.min()), int(np.median(a)), int(a.max()))
        s.extent[key] = round(float(np.median(ext[key])), 3)
    if (work.manifests / "splits.parquet").exists():
        s.splits.update(pq.read_table(work.manifests / "splits.parquet", columns=["split"]).column("split").to_pylist())
    if (work.manifests / "shards.parquet").exists():
        t = pq.read_table(work.manifests / "shards.parquet").to_pydict()
        s.shards = {"count": len(t["shard"]), "samples": int(sum(t["samples"])), "bytes": int(sum(t["bytes"]))}
    if work.failures_manifest.exists():
        for row in pq.read_table(work.failures_manifest).to_pylist():
            k = (row["stage"], row["error_type"])
            s.failures[k] += 1
            s.failure_examples.setdefault(k, f"{row['path']}: {row['message']}")
    return s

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

    @property
    def total_clouds(self) -> int:
        return sum(self.clouds.values())

    def to_dict(self) -> dict:
        return {
            "clouds": [{"source": s, "variant": v, "clouds": n} for (s, v), n in sorted(self.clouds.items(), key=str)],
            "total_clouds": self.total_clouds,
            "points_per_cloud": {f"{s}/{v}".rstrip("/"): dict(zip(("min", "median", "max"), p))
                                 for (s, v), p in sorted(self.points.items())},
            "median_extent": {f"{s}/{v}".rstrip("/"): e for (s, v), e in sorted(self.extent.items())},
            "licenses": dict(self.licenses),
            "synthetic": self.synthetic,
            "failures": [{"stage": st, "error_type": et, "count": n, "example": self.failure_examples[(st, et)]}
                         for (st, et), n in sorted(self.failures.items())],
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
    if work.failures_manifest.exists():
        for row in pq.read_table(work.failures_manifest).to_pylist():
            k = (row["stage"], row["error_type"])
            s.failures[k] += 1
            s.failure_examples.setdefault(k, f"{row['path']}: {row['message']}")
    return s

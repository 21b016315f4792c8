"""Feature statistics as LeRobot keeps them (``meta/stats.json``, the episodes' ``stats/<feature>/<stat>``
columns): min, max, mean, std, count and the quantiles q01, q10, q50, q90, q99 — what ``lerobot-train``
normalises inputs and outputs with.

Per episode (``episode_stats``), as ``lerobot.datasets.compute_stats.compute_episode_stats``: a vector feature over
all its frames (per element); a camera over ``sample_indices(length)`` of its frames (at least 100, or all of a
shorter episode; LeRobot's ``estimate_num_samples``), per channel, shape (C, 1, 1), RGB divided by 255, depth in
metres. Quantiles are numpy's (linear interpolation); LeRobot's own are histogram estimates of the same values.
Over the dataset (``aggregate``): LeRobot's ``aggregate_feature_stats`` — min of mins, max of maxes, the
count-weighted mean, the pooled variance, count-weighted quantiles.
"""

from __future__ import annotations

import numpy as np

from mov3d.demos.lerobot.layout import QUANTILES

QKEYS = tuple(f"q{int(round(q * 100)):02d}" for q in QUANTILES)


def estimate_num_samples(n: int, min_samples: int = 100, max_samples: int = 10_000, power: float = 0.75) -> int:
    if n < min_samples:
        min_samples = n
    return max(min_samples, min(int(n ** power), max_samples))


def sample_indices(n: int) -> list[int]:
    """The frames of an n-frame episode whose images enter its statistics (LeRobot's rule)."""
    return np.round(np.linspace(0, n - 1, estimate_num_samples(n))).astype(int).tolist()


def _stats(x: np.ndarray, axis, keepdims: bool) -> dict:
    x = np.asarray(x, np.float64)
    out = {"min": x.min(axis=axis, keepdims=keepdims), "max": x.max(axis=axis, keepdims=keepdims),
           "mean": x.mean(axis=axis, keepdims=keepdims), "std": x.std(axis=axis, keepdims=keepdims),
           "count": np.array([x.shape[0]])}
    for k, q in zip(QKEYS, QUANTILES):
        out[k] = np.quantile(x, q, axis=axis, keepdims=keepdims)
    return out


def vector_stats(values: np.ndarray) -> dict:
    """[T, D] (or [T]) values of a vector feature -> its statistics, each [D] (or [1])."""
    v = np.asarray(values, np.float64)
    if v.ndim == 1:
        v = v[:, None]
    return _stats(v, 0, False)


def image_stats(images: np.ndarray, depth: bool) -> dict:
    """[N, H, W, C] sampled frames -> per-channel statistics, each (C, 1, 1); RGB scaled to [0, 1]."""
    x = np.moveaxis(np.asarray(images), -1, 1).astype(np.float64)  # [N, C, H, W]
    s = _stats(x, (0, 2, 3), True)
    scale = 1.0 if depth else 255.0
    return {k: v if k == "count" else v[0] / scale for k, v in s.items()}


def aggregate(stats: list[dict]) -> dict:
    """Per-feature statistics of several episodes -> the dataset's (module docstring)."""
    out = {}
    for key in dict.fromkeys(k for s in stats for k in s):
        ss = [s[key] for s in stats if key in s]
        means = np.stack([np.asarray(s["mean"], np.float64) for s in ss])
        var = np.stack([np.asarray(s["std"], np.float64) ** 2 for s in ss])
        counts = np.stack([np.asarray(s["count"], np.float64) for s in ss])
        total = counts.sum(axis=0)
        while counts.ndim < means.ndim:
            counts = counts[..., None]
        mean = (means * counts).sum(axis=0) / total
        variance = ((var + (means - mean) ** 2) * counts).sum(axis=0) / total
        agg = {"min": np.min(np.stack([s["min"] for s in ss]), axis=0),
               "max": np.max(np.stack([s["max"] for s in ss]), axis=0),
               "mean": mean, "std": np.sqrt(variance), "count": total.astype(np.int64)}
        for q in QKEYS:
            agg[q] = (np.stack([np.asarray(s[q], np.float64) for s in ss]) * counts).sum(axis=0) / total
        out[key] = agg
    return out


def to_json(stats: dict) -> dict:
    """Statistics as JSON values (nested lists; count as integers)."""
    return {key: {k: (np.asarray(v).astype(np.int64) if k == "count" else np.asarray(v, np.float64)).tolist()
                  for k, v in s.items()} for key, s in stats.items()}


def from_json(stats: dict) -> dict:
    return {key: {k: np.asarray(v, np.int64 if k == "count" else np.float64) for k, v in s.items()}
            for key, s in stats.items()}

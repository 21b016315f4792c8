"""The paired differences of several experiments in one picture (``mov3d results-figure``): per comparison, the mean
difference of the per-seed success (points, task-averaged) with its 95 % t-interval over training seeds, drawn over
a band of +-MDD (the smallest true difference the paired t-test detects with 80 % power at the observed seed-to-seed
SD), grouped by experiment.

Each experiment is a ``mov3d results`` output folder (its ``paired.csv``: ``a``, ``b``, ``task``, ``n``, ``mean``,
``ci_low``, ``ci_high``, ``p``, ``mdd``; the task-averaged rows are drawn). An interval that crosses 0 with a band
wider than it: no difference detected at what the test resolves; a bar outside its band would be a difference the
test detects. Deterministic: the same CSVs give the same PNG bytes (no timestamp in the file).
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

from mov3d.errors import Mov3dError
from mov3d.store.atomic import atomic_write_bytes


@dataclass
class Difference:
    experiment: str
    a: str
    b: str
    n: int  # paired training seeds
    mean: float  # points, A - B
    low: float
    high: float
    p: float
    mdd: float


def read_differences(name: str, folder: Path) -> list[Difference]:
    """The task-averaged paired rows of ``folder/paired.csv`` (points), in file order."""
    path = Path(folder) / "paired.csv"
    if not path.is_file():
        raise Mov3dError(f"{folder}: no paired.csv (write it with `mov3d results EVAL... --out {folder}`)")
    rows = [r for r in csv.DictReader(path.open()) if r["task"] == "average"]
    if not rows:
        raise Mov3dError(f"{path}: no paired comparison (mov3d results pairs conditions with >= 2 shared seeds)")
    return [Difference(name, r["a"], r["b"], int(r["n"]), 100 * float(r["mean"]), 100 * float(r["ci_low"]),
                       100 * float(r["ci_high"]), float(r["p"]) if r["p"] not in ("", "nan") else float("nan"),
                       100 * float(r["mdd"])) for r in rows]


def parse_experiments(items: list[str]) -> dict[str, Path]:
    """``["NAME=FOLDER", ...]`` (a bare FOLDER is named after itself) -> ``{NAME: FOLDER}``, in order."""
    out: dict[str, Path] = {}
    for item in items:
        name, sep, folder = item.partition("=")
        if not sep:
            name, folder = Path(item).name, item
        if name in out:
            raise Mov3dError(f"results-figure: the name {name!r} is given twice")
        out[name] = Path(folder)
    if not out:
        raise Mov3dError("results-figure: give at least one NAME=RESULTS folder")
    return out


def row_label(d: Difference) -> str:
    """``rvt − geolink [light_color] (3 seeds)``: a setting both sides share is written once."""
    import re

    ta, tb = re.search(r" \[[^\]]+\]$", d.a), re.search(r" \[[^\]]+\]$", d.b)
    if ta and tb and ta.group() == tb.group() and ta.group() not in (" [blank]", " [fixed rotation]"):
        return f"{d.a[:ta.start()]} − {d.b[:tb.start()]}{ta.group()} ({d.n} seeds)"
    return f"{d.a} − {d.b} ({d.n} seeds)"


def write_differences_figure(experiments: dict[str, Path], out: Path) -> tuple[Path, list[Difference]]:
    """Draw every experiment's paired differences into ``out`` (PNG); returns the path and the rows drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [d for name, folder in experiments.items() for d in read_differences(name, folder)]
    fig, ax = plt.subplots(figsize=(10.0, 0.42 * len(rows) + 0.5 * len(experiments) + 1.4), dpi=110)
    y, ticks, labels, last = 0.0, [], [], None
    for d in rows:
        if d.experiment != last:
            if last is not None:
                y -= 0.6
            ax.text(0.005, y + 0.5, d.experiment, transform=ax.get_yaxis_transform(), ha="left", va="bottom",
                    fontsize=9, fontweight="bold")
            y -= 0.35
            last = d.experiment
        ax.add_patch(plt.Rectangle((-d.mdd, y - 0.32), 2 * d.mdd, 0.64, color="0.88", lw=0))
        ax.plot([d.low, d.high], [y, y], color="tab:blue", lw=2)
        ax.plot([d.mean], [y], "o", color="tab:blue", ms=5)
        ticks.append(y)
        labels.append(row_label(d))
        y -= 1.0
    ax.axvline(0.0, color="0.3", lw=0.8)
    ax.set_yticks(ticks, labels, fontsize=8)
    ax.set_ylim(y + 0.3, 1.2)
    ax.set_xlabel("A − B, task-averaged success (points): mean and 95 % t-interval over training seeds; grey: ±MDD "
                  "(80 % power)", fontsize=8)
    ax.tick_params(axis="x", labelsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    atomic_write_bytes(Path(out), buf.getvalue())
    return Path(out), rows

"""The learning-rate schedule of every trainer (pretraining and finetuning): linear warm-up, then half-cosine.

For step ``s`` (0-based) of a schedule of ``T`` steps with ``W`` warm-up steps, peak rate ``base`` and floor
``minimum``::

    lr(s) = base * (s + 1) / W                                        s < W
    lr(s) = minimum + (base - minimum) * (1 + cos(pi * t)) / 2        s >= W,  t = min(1, (s - W) / max(1, T - W))

so the warm-up reaches ``base`` at its last step, the cosine starts there at ``base`` and ends at ``minimum`` at
step ``T`` (and stays there past it). ``minimum = 0`` gives finetuning's schedule, ``0.5 * base * (1 + cos)``, to
the last bit: ``base - 0.0`` and ``0.0 + x`` are exact, and halving is exact in binary floating point.
"""

from __future__ import annotations

import math


def lr_at(step: int, total: int, warmup: int, base: float, minimum: float = 0.0) -> float:
    """The learning rate at ``step`` (see the module docstring): warm-up over ``warmup`` steps to ``base``, then a
    half-cosine down to ``minimum`` at ``total``."""
    if step < warmup:
        return base * (step + 1) / warmup
    t = (step - warmup) / max(1, total - warmup)
    return minimum + (base - minimum) * 0.5 * (1.0 + math.cos(math.pi * min(1.0, t)))

"""What every benchmark here times with: the median wall milliseconds of a call, after one warm-up call."""

from __future__ import annotations

import time

import numpy as np


def median_ms(fn, repeat: int) -> float:
    """Call ``fn()`` once to warm up, then ``repeat`` times; the median wall time in milliseconds."""
    fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1000 * float(np.median(ts))

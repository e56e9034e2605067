"""Timing shared by the benchmarks that measure one thread's work."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def thread_ms(fn: Callable[[], object], repeats: int, reduce: Callable = np.median) -> float:
    """``reduce`` (median, min, ...) of the calling thread's CPU ms per call of ``fn``, after one
    warm-up call. The thread's clock, not the process's: libraries that keep worker threads (Embree's
    TBB pool spins after a BVH build) would otherwise add their time, and on a shared machine the
    waits for a core are left out either way."""
    fn()
    ts = []
    for _ in range(repeats):
        t = time.thread_time()
        fn()
        ts.append(time.thread_time() - t)
    return float(reduce(ts) * 1000)

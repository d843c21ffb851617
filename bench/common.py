"""Timing helper shared by the benchmarks: median wall time of `fn` after warm-up calls."""

from __future__ import annotations

import statistics
import time


def median_time(fn, n: int = 5, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)

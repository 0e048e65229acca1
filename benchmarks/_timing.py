"""Timing helpers shared by the benchmark scripts (``from _timing import best_time``: the
scripts run as ``python benchmarks/<name>.py``, which puts this folder on ``sys.path``)."""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

__all__ = ["best_time", "median_time"]


def best_time(fn: Callable[[], object], repeats: int) -> float:
    """Best wall time in seconds of ``repeats`` calls (the least-disturbed run)."""
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def median_time(fn: Callable[[], object], n: int) -> float:
    """Median wall time in seconds of ``n`` calls (per-call latency)."""
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))

"""How the benchmarks time a call: the best of several means, after a warm-up (the least disturbed timing)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


def best_mean(fn: Callable[[], Any], repeats: int, calls: int = 1) -> float:
    """Seconds per call of ``fn``: the best of ``repeats`` means over ``calls`` calls, after one warm-up call."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - start) / calls)
    return best


def calls_in(fn: Callable[[], Any], seconds: float) -> int:
    """How many calls of ``fn`` take about ``seconds`` (measured over a third of it; at least one)."""
    start, calls = time.perf_counter(), 0
    while time.perf_counter() - start < seconds / 3:
        fn()
        calls += 1
    return max(calls * 3, 1)

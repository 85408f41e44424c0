"""The summary statistics geoadapt reports, in one place (pure functions of a list of floats, NaN-aware).

``iqm`` is the interquartile mean of Agarwal et al. (2021): ``floor(N/4)`` values cut from each end of the
sorted values and the rest averaged (``scipy.stats.trim_mean(x, 0.25)``); a NaN anywhere gives NaN, so a
diverged seed is never silently dropped.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


def has_nan(values: Sequence[float]) -> bool:
    return any(math.isnan(v) for v in values)


def mean(values: Sequence[float]) -> float:
    return math.nan if not values or has_nan(values) else float(sum(values) / len(values))


def std(values: Sequence[float]) -> float:
    """Sample standard deviation (ddof 1); 0 for one value."""
    if not values or has_nan(values):
        return math.nan
    n = len(values)
    if n == 1:
        return 0.0
    m = sum(values) / n
    return float(math.sqrt(sum((v - m) ** 2 for v in values) / (n - 1)))


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean (module docstring)."""
    if not values or has_nan(values):
        return math.nan
    xs = sorted(values)
    k = len(xs) // 4
    return mean(xs[k:len(xs) - k])

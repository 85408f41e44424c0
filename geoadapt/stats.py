"""The summary statistics geoadapt reports, in one place (pure functions of a list of floats, NaN-aware).

``iqm`` is the interquartile mean of Agarwal et al. (2021): ``floor(N/4)`` values cut from each end of the
sorted values and the rest averaged (``scipy.stats.trim_mean(x, 0.25)``); a NaN anywhere gives NaN, so a
diverged seed is never silently dropped.

"Best" by an objective's mode (``max`` or ``min``) is written once, here: :func:`better`, :func:`best_first` (a
sort key) and :func:`best_by_mode` (the best of many, NaN skipped).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from typing import TypeVar

T = TypeVar("T")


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


# -- best by an objective's mode: ``max`` (higher is better) or ``min`` ----------------------------------------------
def better(value: float, than: float | None, mode: str) -> bool:
    """``value`` beats ``than`` (None: nothing yet) in ``mode``: higher for ``max``, lower for ``min``; a tie does
    not."""
    return than is None or (value > than if mode == "max" else value < than)


def best_first(value: float, mode: str) -> float:
    """A sort key that puts the best value first in ``mode``: ``-value`` for ``max``, ``value`` for ``min``."""
    return -1.0 * value if mode == "max" else 1.0 * value


def best_by_mode(items: Iterable[T], value: Callable[[T], object], mode: str,
                 filter_nan_and_inf: bool = False) -> T | None:
    """The item of best ``value(item)`` in ``mode``, the first of equal ones, in the manner of Tune's
    ``ResultGrid.get_best_result(metric, mode)``: an item whose value is not a number, or NaN, is skipped (and
    with ``filter_nan_and_inf`` an infinite one too); None when none is left."""
    best, best_value = None, None
    for item in items:
        v = value(item)
        if not isinstance(v, int | float) or math.isnan(v):
            continue
        if filter_nan_and_inf and math.isinf(v):
            continue
        if better(v, best_value, mode):
            best, best_value = item, v
    return best


def probability_of_improvement(x: Sequence[float], y: Sequence[float]) -> float:
    """P(X > Y) over every pair of a run of X and a run of Y, ties counting half (Agarwal et al. 2021's
    probability of improvement, for one task: the Mann-Whitney U statistic over ``len(x) * len(y)``)."""
    if not x or not y or has_nan(x) or has_nan(y):
        return math.nan
    wins = sum((a > b) + 0.5 * (a == b) for a in x for b in y)
    return float(wins / (len(x) * len(y)))


def compare(x: Sequence[float], y: Sequence[float], resamples: int = 2000, seed: int = 0,
            confidence: float = 0.95) -> dict[str, float]:
    """Method X against method Y from their per-seed scores: the probability of improvement and the difference in
    IQM, each with a percentile CI from the stratified bootstrap (the seeds of each method resampled apart, as
    Agarwal et al. 2021 resample runs within each task). Needs two seeds on each side (``ValueError`` otherwise:
    one seed has no interval)."""
    import numpy as np

    if len(x) < 2 or len(y) < 2:
        raise ValueError(f"a comparison needs >= 2 seeds per method, got n = {len(x)} and n = {len(y)}")
    rng = np.random.default_rng(seed)
    xa, ya = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    poi, diff = np.empty(resamples), np.empty(resamples)
    for i in range(resamples):
        xs = xa[rng.integers(0, len(xa), len(xa))]
        ys = ya[rng.integers(0, len(ya), len(ya))]
        poi[i] = ((xs[:, None] > ys[None, :]) + 0.5 * (xs[:, None] == ys[None, :])).mean()
        diff[i] = iqm(list(xs)) - iqm(list(ys))
    lo, hi = (1.0 - confidence) / 2 * 100, (1.0 + confidence) / 2 * 100
    return {"poi": probability_of_improvement(x, y), "poi_low": float(np.percentile(poi, lo)),
            "poi_high": float(np.percentile(poi, hi)), "iqm_diff": iqm(list(x)) - iqm(list(y)),
            "iqm_diff_low": float(np.percentile(diff, lo)), "iqm_diff_high": float(np.percentile(diff, hi))}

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


def _pair_statistics(xs, ys, axis: int = -1):
    """The probability of improvement and the IQM difference of resampled seeds ``xs`` and ``ys`` (the seeds on
    the last axis, as :func:`scipy.stats.bootstrap` hands them), stacked: shape ``(2, ...)``."""
    import numpy as np

    if axis != -1:
        xs, ys = np.moveaxis(xs, axis, -1), np.moveaxis(ys, axis, -1)
    a, b = xs[..., :, None], ys[..., None, :]
    poi = ((a > b) + 0.5 * (a == b)).sum(axis=(-2, -1)) / (xs.shape[-1] * ys.shape[-1])
    iqms = []
    for v in (np.sort(xs, axis=-1), np.sort(ys, axis=-1)):  # floor(n/4) cut from each end, as iqm()
        n = v.shape[-1]
        k = n // 4
        iqms.append(v[..., k:n - k].sum(axis=-1) / (n - 2 * k))
    return np.stack([poi, iqms[0] - iqms[1]])


def compare(x: Sequence[float], y: Sequence[float], resamples: int = 2000, seed: int = 0,
            confidence: float = 0.95) -> dict[str, float]:
    """Method X against method Y from their per-seed scores: the probability of improvement and the difference in
    IQM, each with a percentile CI from the stratified bootstrap (the seeds of each method resampled apart, as
    Agarwal et al. 2021 resample runs within each task): :func:`scipy.stats.bootstrap` with ``paired=False``, from
    a generator seeded with ``seed``. Needs two seeds on each side (``ValueError`` otherwise: one seed has no
    interval); a NaN score gives NaN throughout.

    The resamples are drawn one at a time (``batch=1``): X's seeds then Y's, resample after resample, the order
    of the loop this replaced, so the shipped tables' intervals are unchanged. A batch of all 2,000 is ~40x faster
    but draws another stream, and with 3-5 seeds that moves about 2% of the bounds by more than the 0.05 tolerance
    (the percentile's Monte Carlo error at 2,000 resamples, which another seed moves as much)."""
    import numpy as np
    from scipy.stats import bootstrap

    if len(x) < 2 or len(y) < 2:
        raise ValueError(f"a comparison needs >= 2 seeds per method, got n = {len(x)} and n = {len(y)}")
    point = {"poi": probability_of_improvement(x, y), "iqm_diff": iqm(list(x)) - iqm(list(y))}
    if has_nan(x) or has_nan(y):
        return {**point, "poi_low": math.nan, "poi_high": math.nan, "iqm_diff_low": math.nan,
                "iqm_diff_high": math.nan}
    result = bootstrap((np.asarray(x, dtype=float), np.asarray(y, dtype=float)), _pair_statistics,
                       n_resamples=resamples, batch=1, vectorized=True, paired=False, confidence_level=confidence,
                       method="percentile", rng=np.random.default_rng(seed))
    low, high = result.confidence_interval
    return {"poi": point["poi"], "poi_low": float(low[0]), "poi_high": float(high[0]), "iqm_diff": point["iqm_diff"],
            "iqm_diff_low": float(low[1]), "iqm_diff_high": float(high[1])}

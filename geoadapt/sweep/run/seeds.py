"""Seed groups: one config x N seeds as one trial, and the numbers the searcher and the scheduler see.

Two reductions, in this order (pure functions, no Ray):

``mean``, ``std`` and ``iqm`` are :mod:`geoadapt.stats`'s.

1. over one seed's evaluations of the sweep metric (``metric_reduction``): ``last`` (the final value), ``best``
   (the maximum for mode ``max``, the minimum for ``min``) or ``mean``;
2. over the group's seeds (``seeds.aggregate``): ``mean``; ``iqm``, the interquartile mean (the mean of the
   values left after cutting ``floor(N/4)`` from each end of the sorted values, as ``scipy.stats.trim_mean(x,
   0.25)`` and rliable do); ``lcb``, a pessimistic bound ``mean - std/sqrt(N)`` for mode ``max`` (``mean +
   std/sqrt(N)`` for ``min``), ``std`` the sample standard deviation (ddof 1; 0 for one seed), so that a
   lucky seed cannot win.

A NaN in any seed makes the aggregate NaN (a diverged seed is never averaged away).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from geoadapt.stats import has_nan as _has_nan
from geoadapt.stats import iqm, mean, std

AGGREGATES = ("mean", "iqm", "lcb")
REDUCTIONS = ("last", "best", "mean")


def lcb(values: Sequence[float], mode: str = "max") -> float:
    """``mean - std/sqrt(N)`` (mode max) or ``mean + std/sqrt(N)`` (mode min): the pessimistic side."""
    if not values or _has_nan(values):
        return math.nan
    bound = std(values) / math.sqrt(len(values))
    return mean(values) - bound if mode == "max" else mean(values) + bound


def aggregate(values: Sequence[float], how: str, mode: str = "max") -> float:
    """One number for a group of seeds (module docstring)."""
    if how == "mean":
        return mean(values)
    if how == "iqm":
        return iqm(values)
    if how == "lcb":
        return lcb(values, mode)
    raise ValueError(f"unknown aggregate {how!r} (known: {', '.join(AGGREGATES)})")


def reduce_evaluations(values: Sequence[float], how: str, mode: str = "max") -> float:
    """One seed's evaluations of the sweep metric (in report order) reduced to one value."""
    if not values:
        return math.nan
    if how == "last":
        return float(values[-1])
    if how == "mean":
        return mean(values)
    if how == "best":
        if _has_nan(values):
            return math.nan
        return float(max(values) if mode == "max" else min(values))
    raise ValueError(f"unknown metric reduction {how!r} (known: {', '.join(REDUCTIONS)})")


def group_metrics(per_seed: Sequence[Mapping[str, float]], metric: str, how: str, mode: str) -> dict[str, float]:
    """The group's metrics from its seeds' final metrics: the sweep metric aggregated by ``how`` (with its
    ``/mean``, ``/std``, ``/min``, ``/max`` across seeds), every other metric averaged, every ``eval/`` metric
    with its ``/std``; ``seeds/n`` the group's size. One seed: its metrics unchanged."""
    if len(per_seed) == 1:
        return {k: float(v) for k, v in per_seed[0].items()}
    keys = [k for k in per_seed[0] if all(k in u for u in per_seed)]
    out: dict[str, float] = {}
    for k in keys:
        values = [float(u[k]) for u in per_seed]
        out[k] = aggregate(values, how, mode) if k == metric else mean(values)
        if k == metric:
            out[f"{k}/mean"] = mean(values)
            out[f"{k}/min"] = math.nan if _has_nan(values) else min(values)
            out[f"{k}/max"] = math.nan if _has_nan(values) else max(values)
        if k == metric or k.startswith("eval/"):
            out[f"{k}/std"] = std(values)
    out["seeds/n"] = float(len(per_seed))
    return out


def step_metrics(per_seed: Mapping[int, Mapping[str, float]], metric: str | None, how: str, mode: str
                 ) -> dict[str, float]:
    """One iteration's metrics over the seeds that reported it: ``metric`` (the scheduler's) aggregated by
    ``how``, the others averaged."""
    rows = list(per_seed.values())
    if len(rows) == 1:
        return dict(rows[0])
    keys = [k for k in rows[0] if all(k in r for r in rows)]
    return {k: aggregate([float(r[k]) for r in rows], how, mode) if k == metric else mean([float(r[k]) for r in rows])
            for k in keys}

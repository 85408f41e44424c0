"""``stats.compare``: the stratified bootstrap through ``scipy.stats.bootstrap`` gives the numbers of the loop it
replaced (the same draws, in the same order, from the same seeded generator), hand-computed intervals on tiny
samples, and no global random state."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geoadapt.stats import compare, iqm

pytestmark = pytest.mark.exact


def _loop(x, y, resamples=2000, seed=0, confidence=0.95):
    """The hand-written bootstrap ``compare`` used before (kept here as the reference it must agree with)."""
    rng = np.random.default_rng(seed)
    xa, ya = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    poi, diff = np.empty(resamples), np.empty(resamples)
    for i in range(resamples):
        xs = xa[rng.integers(0, len(xa), len(xa))]
        ys = ya[rng.integers(0, len(ya), len(ya))]
        poi[i] = ((xs[:, None] > ys[None, :]) + 0.5 * (xs[:, None] == ys[None, :])).mean()
        diff[i] = iqm(list(xs)) - iqm(list(ys))
    lo, hi = (1.0 - confidence) / 2 * 100, (1.0 + confidence) / 2 * 100
    return {"poi_low": np.percentile(poi, lo), "poi_high": np.percentile(poi, hi),
            "iqm_diff_low": np.percentile(diff, lo), "iqm_diff_high": np.percentile(diff, hi)}


def _scores(rng, n):
    """Success rates as the shipped tables hold them: 100 episodes (0.01 steps), often all-or-nothing."""
    if rng.random() < 0.3:
        return list(np.where(rng.random(n) < 0.5, 1.0, 0.0))
    return list(np.round(rng.uniform(0, 1, n), 2))


@pytest.mark.parametrize(("n_x", "n_y"), [(2, 2), (3, 3), (3, 5), (5, 5), (8, 3)])
def test_the_intervals_are_those_of_the_replaced_loop(n_x, n_y):
    rng = np.random.default_rng(100 * n_x + n_y)
    for case in range(6):
        x, y = _scores(rng, n_x), _scores(rng, n_y)
        got, want = compare(x, y, seed=case), _loop(x, y, seed=case)
        for key, value in want.items():
            assert got[key] == pytest.approx(value, abs=1e-12), (x, y, key)


def test_hand_computed_intervals_of_two_seeds():
    # x = [0, 1] resampled: [0, 0], [0, 1] / [1, 0], [1, 1] (1/4, 1/2, 1/4, each well past 2.5%): its mean (n = 2:
    # no cut) is 0, 0.5 or 1, and P(X > Y) against y's zeros (a tie counts half) is 0.5, 0.75 or 1
    c = compare([0.0, 1.0], [0.0, 0.0])
    assert (c["poi"], c["poi_low"], c["poi_high"]) == (0.75, 0.5, 1.0)
    assert (c["iqm_diff"], c["iqm_diff_low"], c["iqm_diff_high"]) == (0.5, 0.0, 1.0)
    same = compare([0.3, 0.3], [0.1, 0.1])  # constant samples: every resample is the sample
    assert (same["poi_low"], same["poi_high"]) == (1.0, 1.0)
    assert same["iqm_diff_low"] == pytest.approx(0.2) and same["iqm_diff_high"] == pytest.approx(0.2)
    assert all(math.isnan(v) for k, v in compare([0.1, math.nan], [0.2, 0.3]).items())


def test_seeded_without_global_state():
    np.random.seed(5)  # noqa: NPY002 (the global generator, to see that nothing draws from it)
    before = np.random.get_state()[1].copy()  # noqa: NPY002
    x, y = [0.9, 0.7, 0.8], [0.6, 0.9, 0.5]
    assert compare(x, y, seed=3) == compare(x, y, seed=3)
    assert compare(x, y, seed=3) != compare(x, y, seed=4)
    assert (np.random.get_state()[1] == before).all()  # noqa: NPY002  # the global generator was not drawn from

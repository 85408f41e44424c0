"""The tracking callback's thread: jobs run in order off the caller's thread, an error is kept for the caller, the
experiment's end drains it (bounded), and a slow MLflow write no longer holds up a Tune hook."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import pytest

from geoadapt.sweep.tracking.report import TrialReport
from geoadapt.sweep.tracking.worker import TrackerThread


@pytest.mark.exact
def test_jobs_run_in_order_on_their_own_thread_and_drain_waits_for_them():
    seen: list[tuple[int, str]] = []
    worker = TrackerThread(tick_s=0.01)
    for i in range(50):
        worker.submit(lambda i=i: seen.append((i, threading.current_thread().name)))
    assert worker.drain(10.0)
    assert [i for i, _ in seen] == list(range(50)) and {name for _, name in seen} == {"geoadapt-tracking"}
    assert worker.jobs == 50 and worker.stop(10.0) and not worker.alive


@pytest.mark.exact
def test_an_error_is_kept_for_the_caller_and_later_jobs_still_run():
    seen = []
    worker = TrackerThread(tick_s=0.01)
    worker.submit(lambda: 1 / 0)
    worker.submit(lambda: seen.append("after"))
    assert worker.drain(10.0) and seen == ["after"]
    with pytest.raises(ZeroDivisionError):
        worker.raise_error()
    worker.raise_error()  # raised once
    worker.stop(10.0)


@pytest.mark.exact
def test_drain_and_stop_are_bounded():
    release = threading.Event()
    worker = TrackerThread(tick_s=0.01)
    worker.submit(release.wait, 30.0)
    start = time.monotonic()
    assert not worker.drain(0.2) and not worker.stop(0.2)
    assert time.monotonic() - start < 5.0
    release.set()
    assert worker.stop(10.0)


class _SlowTracker:
    """A tracker whose every metric write takes ``delay`` seconds (a slow MLflow store)."""

    def __init__(self, delay: float) -> None:
        self.delay, self.calls, self.outage_s = delay, [], 0.0

    def trial(self, key):
        return {}

    def log_steps(self, key, rows, seed=None):
        time.sleep(self.delay)
        self.calls.append((key, list(rows)))
        return len(rows)

    def pump(self):
        return True


@pytest.mark.exact
def test_a_slow_write_does_not_hold_up_the_hook_and_each_run_gets_one_batch(monkeypatch):
    from geoadapt.sweep.tracking import callback as cb

    monkeypatch.setattr(cb, "_FLUSH_ROWS", 3)  # a batch as soon as three rows wait
    callback = cb.TrackingCallback.__new__(cb.TrackingCallback)
    callback._init_runtime()
    tracker = _SlowTracker(delay=0.5)
    callback._tracker, callback.key = tracker, lambda trial: "k"
    start = time.perf_counter()
    for step in range(3):
        callback.on_trial_result(0, [], SimpleNamespace(), TrialReport(step, {"train/loss": float(step)}).to_tune())
    assert time.perf_counter() - start < 0.4  # the hooks handed the rows over; the 0.5 s write runs elsewhere
    callback.flush()
    assert tracker.calls == [("k", [("train/loss", 0.0, 0), ("train/loss", 1.0, 1), ("train/loss", 2.0, 2)])]
    assert callback.hook_s["on_trial_result"][0] == 3


@pytest.mark.integration
def test_the_sweep_bench_reports_the_drivers_share_of_a_real_sweep(tmp_path):
    """``geoadapt bench sweep --spec``: a no-op sweep's wall time, the time Tune waited in the callback's hooks (a
    hook per trial start, none missing), the tracking thread's, and Tune's slow-operation warnings."""
    from geoadapt.bench.sweep import driver_share

    spec = tmp_path / "tiny.yaml"
    spec.write_text("name: tiny\ntrial_fn: noop\nfixed: {target_class: obs_align, optimiser: cem, iterations: 3}\n"
                    "space:\n  seed: {grid: [0, 1, 2]}\nmax_concurrent_trials: 2\ntracking: {experiment: tiny}\n")
    out = driver_share(str(spec), None, str(tmp_path / "runs"))
    assert out["finished"] == 3 and out["hooks"]["on_trial_start"]["calls"] == 3
    assert out["hooks"]["on_trial_complete"]["calls"] == 3 and out["sender_jobs"] >= 3 * 3
    assert 0 < out["hooks_s"] < out["wall_s"] and out["driver_share"] == out["hooks_s"] / out["wall_s"]
    assert out["meets_bar"] == (out["driver_share"] <= 0.05) and isinstance(out["slow_warnings"], int)
    assert 0 < out["sender_busy_s"] and set(out["sender_by_job_s"]) >= {"_open_run", "_end", "tick"}

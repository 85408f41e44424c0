"""One metrics sink: namespaced metric dicts (``train/loss``, ``eval/success_rate``, ...) fanned out to writers.

Algorithms and trials produce ``{namespace/name: value}`` dicts with a step; a :class:`MetricsSink` hands each one
to every writer it holds. A writer is anything with ``write(metrics, step)`` and ``close()``
(:class:`MetricsWriter`): :class:`ConsoleWriter` here (per-iteration metrics and an ETA on stderr), and the
sweep's MLflow and Tune writers (:class:`geoadapt.sweep.tracking.mlflow_runs.MlflowWriter`,
:class:`geoadapt.sweep.run.trainable.TuneWriter`). A sink is itself a writer, and a callable
``sink(metrics, step)``, so it is what :func:`geoadapt.trial.run_trial` takes as its ``report``.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from datetime import timedelta
from typing import Protocol, TextIO, runtime_checkable


@runtime_checkable
class MetricsWriter(Protocol):
    """Where a sink's metrics go. ``write`` gets a fresh dict each call (a writer may keep it)."""

    def write(self, metrics: Mapping[str, float], step: int) -> None: ...

    def close(self) -> None: ...


def check_namespaced(metrics: Mapping[str, float]) -> None:
    """Metric names are ``namespace/name`` (the same in Tune, MLflow and JSON); anything else is an error."""
    for key in metrics:
        namespace, _, name = str(key).partition("/")
        if not namespace or not name:
            raise ValueError(f"metric {key!r} is not namespaced (expected 'namespace/name', e.g. 'train/loss')")


class MetricsSink:
    """Fans each ``(metrics, step)`` out to its writers, in the order they were added."""

    def __init__(self, writers: Iterable[MetricsWriter] = ()) -> None:
        self.writers: list[MetricsWriter] = list(writers)

    def add(self, writer: MetricsWriter) -> MetricsSink:
        self.writers.append(writer)
        return self

    def write(self, metrics: Mapping[str, float], step: int) -> None:
        check_namespaced(metrics)
        for writer in self.writers:
            writer.write(dict(metrics), int(step))

    __call__ = write

    def close(self) -> None:
        for writer in self.writers:
            writer.close()

    def __enter__(self) -> MetricsSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def format_duration(seconds: float) -> str:
    """``H:MM:SS`` (whole seconds)."""
    return str(timedelta(seconds=max(0, round(seconds))))


def _format_value(value: float) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


class ConsoleWriter:
    """One line per write on ``stream`` (default stderr): the step, out of ``total`` when known, the metrics,
    the rate in steps per second since the first write (the set-up before it, such as building demos, is not
    iterating), the ETA at that rate (``total`` None: rate only) and the time since the writer was made.
    ``keys``: show only these metrics (default: all but ``train/iteration``, which the step repeats)."""

    def __init__(self, total: int | None = None, *, stream: TextIO | None = None, keys: Iterable[str] | None = None,
                 prefix: str = "", clock: Callable[[], float] = time.monotonic) -> None:
        if total is not None and total < 1:
            raise ValueError(f"total must be >= 1 or None, got {total}")
        self.total, self.stream, self.prefix, self.clock = total, stream, prefix, clock
        self.keys = None if keys is None else tuple(keys)
        self.start = clock()
        self._first: tuple[float, int] | None = None  # (time, step) of the first write

    def line(self, metrics: Mapping[str, float], step: int) -> str:
        now = self.clock()
        if self._first is None:
            self._first = (now, step)
        t0, s0 = self._first
        rate = (step - s0) / (now - t0) if now > t0 and step > s0 else math.nan
        elapsed = now - self.start
        where = f"{step}/{self.total} ({100.0 * step / self.total:3.0f}%)" if self.total else f"{step}"
        keys = self.keys if self.keys is not None else [k for k in metrics if k != "train/iteration"]
        shown = " ".join(f"{k}={_format_value(metrics[k])}" for k in keys if k in metrics)
        timing = f"{rate:.3g} it/s" if math.isfinite(rate) else "- it/s"
        if self.total and math.isfinite(rate) and rate > 0:
            timing += f", ETA {format_duration(max(self.total - step, 0) / rate)}"
        return f"{self.prefix}iteration {where} {shown} [{timing}, {format_duration(elapsed)} elapsed]"

    def write(self, metrics: Mapping[str, float], step: int) -> None:
        stream = self.stream if self.stream is not None else sys.stderr
        print(self.line(metrics, step), file=stream, flush=True)

    def close(self) -> None:
        """Nothing to release (the stream is the caller's)."""

"""Running a sweep on Ray: the runner (:mod:`.runner`), Ray and the Tuner (:mod:`.tuning`), how a driver stops
(:mod:`.stops`), the schedulers (:mod:`.scheduler`), the thin trainable (:mod:`.trainable`), a trial's seeds in
lock step (:mod:`.group`) and their aggregates (:mod:`.seeds`), the shared actors (:mod:`.actors`) and the Optuna
searcher (:mod:`.search`).

The runner's names are loaded on first use: every trial's worker process imports this package (to unpickle the
trainable) and must not pay for the driver's imports (MLflow, Optuna, the callback)."""

from __future__ import annotations

from typing import Any

_RUNNER = ("SweepOutcome", "init_ray", "resume_sweep", "run_sweep")
__all__ = list(_RUNNER)


def __getattr__(name: str) -> Any:
    if name in _RUNNER:
        from geoadapt.sweep.run import runner  # noqa: PLC0415 (the driver's imports, only in the driver)

        return getattr(runner, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

"""The sweep service: a YAML spec -> Ray Tune (Optuna where asked) -> one MLflow run per trial.

The three subpackages follow the data, and each imports only the ones before it::

    spec/      YAML text -> SweepSpec (model.py, load.py: errors with file, field and line)
               -> the checks against the trial's fields (check.py) -> the Plan, made once (plan.py):
               one TrialEntry per trial (entry.py: name, config, validated params, key), for grid and
               random search alike; Optuna's define-by-run space makes the same entries (space.py).
               The Objective (metric, mode, reductions, seeds per trial) is the spec's, in one object.
               No Ray, no MLflow: a dry run and every spec error stop here.
    tracking/  the sweep's directory (directory.py: sweep.json, done/, tune/), the MLflow run layout and its
               append-only trial -> run journal (mlflow_runs.py), TrialReport, the one encoding of a result
               in Tune's metric dict (report.py), the driver's Tune callback that writes MLflow and shows
               progress (callback.py), provenance (provenance.py), the driver's lock, outcome and stop requests
               (driver.py), and the shared sqlite store's first contact under a lock (schema.py).
    run/       the runner (runner.py: the parent run, the phases, the outcome), Ray and the Tuner (tuning.py),
               the stops (stops.py: signals, cancel, graceful stop), the thin trainable (trainable.py:
               TrialEntry -> run_trial -> TrialReport), the lock-step seeds of a trial (group.py) and their
               aggregates (seeds.py), the shared actors (actors.py) and the Optuna searcher (search.py).

``records`` (``sweep diff`` / ``sweep best``) reads finished sweeps. What the runner, the trainable and the
callback share travels explicitly: the trainable's :class:`~geoadapt.sweep.run.trainable.SweepContext` (bound
with ``tune.with_parameters``) and the callback's constructor, never environment variables.

``load_spec``, ``parse_spec`` and ``run_sweep`` / ``resume_sweep`` / ``init_ray`` / ``SweepOutcome`` are
importable from here, each loaded on first use, so that importing this package does not import torch (the spec's
checks) and validating a spec does not import Ray.
"""

from __future__ import annotations

from typing import Any

_SPEC = ("LoadedSpec", "SpecError", "SweepSpec", "TrialEntry", "load_spec", "parse_spec")
_RUN = ("SweepOutcome", "init_ray", "resume_sweep", "run_sweep")
__all__ = [*_SPEC, *_RUN]


def __getattr__(name: str) -> Any:
    if name in _SPEC:  # the spec's checks import the trial model (torch): only when a spec is read
        from geoadapt.sweep import spec  # noqa: PLC0415

        return getattr(spec, name)
    if name in _RUN:
        from geoadapt.sweep.run import runner  # noqa: PLC0415 (Ray, only when a sweep runs)

        return getattr(runner, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

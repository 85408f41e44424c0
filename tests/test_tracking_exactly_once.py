"""Exactly one MLflow run per trial, seed and sweep, even when the driver dies between MLflow creating a run and
the run journal recording it (the window a SIGKILL once hit in the killed-driver test)."""

from __future__ import annotations

import pytest
from mlflow.entities import ViewType
from mlflow.tracking import MlflowClient

from geoadapt.sweep.tracking.mlflow_runs import SweepTracker

pytestmark = pytest.mark.integration


class _Killed(BaseException):
    """The driver's death, right after MLflow answered ``create_run``."""


def _dying_tracker(sweep_dir, uri):
    tracker = SweepTracker(sweep_dir, uri, "once")
    note = tracker._note

    def die_on_the_run_id(key=None, seed_index=None, **fields):
        if "run_id" in fields or "parent_run_id" in fields:
            raise _Killed
        note(key, seed_index, **fields)

    tracker._note = die_on_the_run_id
    return tracker


def test_a_driver_killed_after_create_run_leaves_one_run_per_trial_and_seed(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    sweep_dir = tmp_path / "sweep"
    with pytest.raises(_Killed):
        _dying_tracker(sweep_dir, uri).start_sweep("once", "spec: 1\n", "h", {"a": 1})
    parent = SweepTracker(sweep_dir).start_sweep("once", "spec: 1\n", "h", {"a": 1})

    with pytest.raises(_Killed):
        _dying_tracker(sweep_dir, uri).start_trial("t0", "trial-0", {"x": 1})
    resumed = SweepTracker(sweep_dir)
    run_id = resumed.start_trial("t0", "trial-0", {"x": 1})
    other = resumed.start_trial("t1", "trial-1", {"x": 2})

    dying = _dying_tracker(sweep_dir, uri)
    with pytest.raises(_Killed):
        dying.start_seeds("t0", [7, 8], {"x": 1})
    seeds = SweepTracker(sweep_dir).start_seeds("t0", [7, 8], {"x": 1})

    client = MlflowClient(uri)
    runs = client.search_runs([client.get_experiment_by_name("once").experiment_id], run_view_type=ViewType.ALL)
    by_role = {}
    for run in runs:
        by_role.setdefault(run.data.tags["geoadapt.role"], []).append(run.info.run_id)
    assert by_role["sweep"] == [parent]
    assert sorted(by_role["trial"]) == sorted([run_id, other])
    assert sorted(by_role["seed"]) == sorted(seeds) and len(set(seeds)) == 2
    assert SweepTracker(sweep_dir).trial("t0")["run_id"] == run_id

"""The published quickstart sweep (as published before the states prior: the shipped spec ``quickstart_rigid``) in
an MLflow store, written as a sweep writes it, for the MLflow UI's browser test and docs/mlflow_ui.png.

What is the sweep's own code: the runner's start of tracking (``_start_tracking``: the parent run, its params, the
spec, and the sweep's saved view of the runs table), then, for each of the spec's 26 planned trials, the tracking
callback's own jobs: ``_open_run`` (the trial's run, its params and tags, as ``on_trial_start`` hands it over) and
``_end`` (its final metrics and status), all through the sweep's tracker and outbox. What is not: no trial is run
here. Each run ends with the final metrics the published sweep's run of the same class, optimiser and demo size
recorded (``data/quickstart_rigid_runs.json``: the manifest of the screenshot taken from that sweep's store,
whose success rates are the table of docs/results/quickstart_rigid.md); no per-iteration metric, artifact or model
is logged.

    PYTHONPATH=. .venv/bin/python tests/quickstart_runs.py DIR    # DIR/mlflow.db, experiment quickstart_rigid
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

SPEC = "quickstart_rigid"
PUBLISHED = Path(__file__).resolve().parent / "data" / "quickstart_rigid_runs.json"
TRIALS = 26


def published_metrics() -> dict[tuple[str, str, int], dict[str, float]]:
    """(class, optimiser, demo timesteps) -> the final metrics the published run recorded."""
    doc = json.loads(PUBLISHED.read_text())
    out = {}
    for run in doc["runs"]:
        p = run["params"]
        out[(p["target_class"], p["optimiser"], int(p["demo_timesteps"]))] = dict(run["metrics"])
    return out


def log_quickstart(tracking_uri: str, sweep_dir: Path) -> tuple[str, str]:
    """Write the sweep (module docstring) to ``tracking_uri``; its experiment's name and its parent run's id."""
    from geoadapt.mlflow.tags import RETRIES
    from geoadapt.sweep.run.runner import _start_tracking
    from geoadapt.sweep.spec import load_spec
    from geoadapt.sweep.tracking.callback import TrackingCallback

    loaded = load_spec(SPEC)
    assert loaded.plan.total == TRIALS, loaded.plan.total
    metrics = published_metrics()
    sweep_dir.mkdir(parents=True, exist_ok=True)
    _start_tracking(loaded, sweep_dir, tracking_uri)
    callback = TrackingCallback(str(sweep_dir), loaded.spec.objective, loaded.plan, progress=False)
    callback.setup()
    for i, entry in enumerate(loaded.plan.trials):
        p = entry.params
        callback._open_run(entry, entry.key, f"{i:05d}")
        final = metrics[(p["target_class"], p["optimiser"], int(p["demo_timesteps"]))]
        callback._end(entry.key, "FINISHED", final, None, None, {RETRIES: "0"})
    tracker = callback.tracker
    tracker.end_sweep("FINISHED", {"sweep/trials_finished": TRIALS})
    assert tracker.pump(force=True) and not tracker.pending
    return loaded.spec.experiment, tracker.parent_run_id


if __name__ == "__main__":
    root = Path(sys.argv[1]).resolve()
    root.mkdir(parents=True, exist_ok=True)
    name, parent = log_quickstart(f"sqlite:///{root / 'mlflow.db'}", root / "sweep")
    print(f"experiment {name}: sweep run {parent}, {TRIALS} trial runs in {root / 'mlflow.db'}")

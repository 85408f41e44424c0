"""A trial's files from its MLflow run, and the client (with the entities it writes) that commands outside the sweep
service use a store with."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from mlflow.entities import Metric, Param
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from geoadapt.errors import UsageError
from geoadapt.mlflow.model import quiet
from geoadapt.mlflow.stores import require_store, resolve_tracking_uri
from geoadapt.mlflow.tags import PARENT_RUN_ID, ROLE, SWEEP, Role

__all__ = ["Metric", "MlflowClient", "MlflowException", "Param", "download_run_files"]


def download_run_files(run_id: str, names: tuple[str, ...], tracking_uri: str | None = None) -> Path:
    """The artifacts ``names`` of run ``run_id`` in a new temporary directory, with no progress bars; a run that
    lacks one is a :class:`UsageError` naming the run."""
    uri = resolve_tracking_uri(tracking_uri)
    require_store(uri)
    client = MlflowClient(tracking_uri=uri)
    _check_trial_run(client, run_id, uri)
    out = Path(tempfile.mkdtemp(prefix="geoadapt-adapter-"))
    try:
        with quiet():
            for name in names:
                client.download_artifacts(run_id, name, str(out))
    except MlflowException as exc:
        raise UsageError(f"--run-id {run_id}: no adapter in that run at {uri} ({str(exc).splitlines()[0]})") from None
    return out


_CHILDREN_SHOWN = 3


def _check_trial_run(client: Any, run_id: str, uri: str) -> None:
    """A run that is there and may hold an adapter: a sweep's parent run (which holds the spec and no adapter) is
    named as such, with the trial runs to pass instead (a seed group's run holds its first seed's adapter)."""
    try:
        run = client.get_run(run_id)
    except MlflowException as exc:
        raise UsageError(f"--run-id {run_id}: no such run at {uri} ({str(exc).splitlines()[0]})") from None
    if run.data.tags.get(ROLE) != Role.SWEEP:
        return
    children = client.search_runs([run.info.experiment_id], f"tags.`{PARENT_RUN_ID}` = '{run_id}'",
                                  max_results=1000, order_by=["attributes.start_time ASC"])
    shown = ", ".join(f"{c.info.run_id} ({c.info.run_name})" for c in children[:_CHILDREN_SHOWN])
    more = f" and {len(children) - _CHILDREN_SHOWN} more" if len(children) > _CHILDREN_SHOWN else ""
    listed = f"{shown}{more}" if children else "none yet"
    name = run.data.tags.get(SWEEP) or run.info.run_name
    raise UsageError(f"--run-id {run_id}: this is the sweep's parent run of {name!r}, which holds no adapter (its "
                     f"trials are its child runs: {listed}); pass one of those")

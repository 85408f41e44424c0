"""A trial's files from its MLflow run, and the client that commands outside the sweep service read a store with."""

from __future__ import annotations

import tempfile
from pathlib import Path

from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from geoadapt.errors import UsageError
from geoadapt.mlflow.model import quiet
from geoadapt.sweep.tracking.mlflow_runs import require_store, resolve_tracking_uri

__all__ = ["MlflowClient", "MlflowException", "download_run_files"]


def download_run_files(run_id: str, names: tuple[str, ...], tracking_uri: str | None = None) -> Path:
    """The artifacts ``names`` of run ``run_id`` in a new temporary directory, with no progress bars; a run that
    lacks one is a :class:`UsageError` naming the run."""
    uri = resolve_tracking_uri(tracking_uri)
    require_store(uri)
    client = MlflowClient(tracking_uri=uri)
    out = Path(tempfile.mkdtemp(prefix="geoadapt-adapter-"))
    try:
        with quiet():
            for name in names:
                client.download_artifacts(run_id, name, str(out))
    except MlflowException as exc:
        raise UsageError(f"--run-id {run_id}: no adapter in that run at {uri} ({str(exc).splitlines()[0]})") from None
    return out

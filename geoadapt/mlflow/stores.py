"""Where a sweep's MLflow store is: the tracking URI (first given wins: ``--tracking-uri``, the spec's
``tracking.uri``, ``MLFLOW_TRACKING_URI``, else the embedded default ``sqlite:///<cwd>/mlflow.db``), the local file
or directory it names, and where a new experiment keeps its artifacts."""

from __future__ import annotations

import os
from pathlib import Path

from geoadapt.errors import UsageError


def resolve_tracking_uri(cli_uri: str | None = None, spec_uri: str | None = None, cwd: Path | None = None) -> str:
    """``--tracking-uri``, then the spec, then ``MLFLOW_TRACKING_URI``, then the embedded sqlite store."""
    uri = cli_uri or spec_uri or os.environ.get("MLFLOW_TRACKING_URI")
    if uri:
        return uri
    return f"sqlite:///{(cwd or Path.cwd()).resolve() / 'mlflow.db'}"


def local_store(uri: str) -> Path | None:
    """The file a sqlite URI names, or the directory of a ``file:`` (or plain path) store; None for a server."""
    if uri.startswith("sqlite:///"):
        return Path(uri[len("sqlite:///"):])
    if uri.startswith("file:"):
        return Path(uri[len("file://"):] if uri.startswith("file://") else uri[len("file:"):])
    if "://" not in uri:
        return Path(uri)
    return None


def require_store(uri: str, flag: str = "--tracking-uri") -> None:
    """Refuse to read from a local store that does not exist: MLflow would create an empty one to find nothing in."""
    path = local_store(uri)
    if path is not None and not path.exists():
        raise UsageError(f"{flag} {uri}: no MLflow store at {path} (nothing is tracked there)")


def artifact_location(uri: str, experiment: str) -> str | None:
    """Where a new experiment keeps artifacts: next to a sqlite file; the server's choice over HTTP."""
    if uri.startswith("sqlite:///"):
        db = Path(uri[len("sqlite:///"):])
        return (db.parent / "mlartifacts" / experiment).resolve().as_uri()
    if uri.startswith("file:") or "://" not in uri:
        return None
    return None


"""A trial's files from its MLflow run or from a registered version of its model, and the client (with the entities it
writes) that commands outside the sweep service use a store with."""

from __future__ import annotations

import re
import tempfile
from pathlib import Path
from typing import Any

from mlflow.entities import Metric, Param
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from geoadapt.errors import UsageError
from geoadapt.mlflow.model import model_files, quiet
from geoadapt.mlflow.stores import require_store, resolve_tracking_uri
from geoadapt.mlflow.tags import PARENT_RUN_ID, ROLE, SWEEP, Role

__all__ = ["Metric", "MlflowClient", "MlflowException", "Param", "download_model_files", "download_run_files"]

#: A registered model's version: ``models:/NAME@ALIAS`` or ``models:/NAME/VERSION``.
MODEL_VERSION_URI = re.compile(r"^models:/(?P<name>[^/@]+)(?:@(?P<alias>[^/@]+)|/(?P<version>[0-9]+))$")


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


def download_model_files(model_uri: str, dst: Path, tracking_uri: str | None = None) -> tuple[Path, Path, Path]:
    """The trial config, adapter state and base-policy store of the registered model version ``model_uri``
    (``models:/NAME@ALIAS`` or ``models:/NAME/VERSION``), downloaded into the directory ``dst``: the model as it was
    registered, with its own copy of the bases (:mod:`geoadapt.mlflow.model`), so it loads where the trial's store
    is not. The registry is the tracking store's. Another form of URI, a name, alias or version the registry lacks,
    or a version that is not a geoadapt adapter is a :class:`UsageError` naming the URI."""
    import mlflow.artifacts

    match = MODEL_VERSION_URI.match(model_uri)
    if match is None:
        raise UsageError(f"{model_uri}: not a registered model version (models:/NAME@ALIAS or models:/NAME/VERSION)")
    uri = resolve_tracking_uri(tracking_uri)
    require_store(uri)
    client = MlflowClient(tracking_uri=uri, registry_uri=uri)
    name, alias = match["name"], match["alias"]
    try:
        version = client.get_model_version_by_alias(name, alias) if alias else client.get_model_version(
            name, match["version"])
        location = client.get_model_version_download_uri(name, version.version)
        with quiet():
            local = Path(mlflow.artifacts.download_artifacts(artifact_uri=location, dst_path=str(dst),
                                                             tracking_uri=uri, registry_uri=uri))
    except (MlflowException, OSError) as exc:
        raise UsageError(f"{model_uri}: not readable from the model registry at {uri} "
                         f"({str(exc).strip().splitlines()[0]})") from None
    files = model_files(local)
    if files is None:
        raise UsageError(f"{model_uri}: version {version.version} of {name!r} at {uri} is not a geoadapt adapter model "
                         f"(its MLmodel names no config, adapter and bases)")
    return files

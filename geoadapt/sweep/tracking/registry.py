"""The winners of a sweep in the MLflow model registry (``geoadapt sweep best NAME --register MODEL [--alias A]``).

For each winning config (best first, as :func:`geoadapt.sweep.records.rank_configs` ranks them), the trial whose
own value of the sweep's metric is best among the config's seeds is registered: its run's LoggedModel (the adapter
as a pyfunc model: :mod:`geoadapt.mlflow.model`) becomes a version of ``MODEL``, with a description saying where
it came from and tags for the sweep, the trial, the config's rank, the trial's value and the config's mean over
seeds. Registering is idempotent: a run that already has a version of ``MODEL`` keeps it (its description and
tags are brought up to date) and no version is added. The best config's version gets the alias (``champion`` by
default), so that ``mlflow.pyfunc.load_model("models:/MODEL@champion")`` loads and drives it, but only where it
beats the version the alias names (:func:`champion_decision`): a later sweep's worse winner is registered and
left unaliased, unless ``force``.

A run tracked before trials logged LoggedModels is registered from its ``model`` artifact, as then.
"""

from __future__ import annotations

import math
from typing import Any

from mlflow.entities import LoggedModelStatus
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient
from mlflow.tracking._tracking_service.utils import _use_tracking_uri

from geoadapt.errors import UsageError
from geoadapt.mlflow.model import MODEL_NAME
from geoadapt.mlflow.stores import require_store, resolve_tracking_uri
from geoadapt.mlflow.tags import CONFIG_MEAN, METRIC, RANK, SEEDS, SWEEP, TRIAL, VALUE
from geoadapt.stats import best_by_mode, better
from geoadapt.sweep.records import RankedConfig, Sweep, finished_trials
from geoadapt.sweep.tracking.journal import read_run_map

#: The alias the best config's version gets unless told otherwise.
DEFAULT_ALIAS = "champion"
_LEGACY_DIR = "model"  # where runs tracked before LoggedModels kept the model, as a run artifact


def _best_trial(sweep: Sweep, config: RankedConfig, values: dict[str, float]) -> str:
    best = best_by_mode(sorted(k for k in config.trials if k in values), values.get, sweep.spec.mode)
    assert best is not None, "a ranked configuration has a trial with a value"
    return best


def _model_source(client: MlflowClient, key: str, run_id: str, uri: str) -> tuple[str, str | None]:
    """The registry source of trial ``key``'s model and its LoggedModel id (None: a legacy run artifact)."""
    try:
        run = client.get_run(run_id)
        for out in (run.outputs.model_outputs if run.outputs else None) or ():
            logged = client.get_logged_model(out.model_id)
            if logged.name == MODEL_NAME and logged.status == LoggedModelStatus.READY:
                return f"models:/{logged.model_id}", logged.model_id
        legacy = client.list_artifacts(run_id, _LEGACY_DIR)
    except MlflowException as exc:
        raise UsageError(f"trial {key}: run {run_id} is not readable at {uri} ({str(exc).splitlines()[0]})") from None
    if any(a.path.endswith("MLmodel") for a in legacy):
        return f"{run.info.artifact_uri.rstrip('/')}/{_LEGACY_DIR}", None
    raise UsageError(f"trial {key}: run {run_id} holds no adapter model (no LoggedModel {MODEL_NAME!r}; run it again "
                     f"with this version to log one)")


def _describe(sweep: Sweep, config: RankedConfig, rank: int, key: str, value: float, metric: str) -> str:
    name = sweep.meta.get("name", sweep.path.name)
    return (f"Rank {rank} of sweep {name} by {metric}: config {config.name}, mean {config.value:.4g} over seeds "
            f"{', '.join(map(str, config.seeds))}; this version is trial {key}, its best seed "
            f"({metric} = {value:.4g}).")


def _version(client: MlflowClient, model: str, run_id: str, source: str, model_id: str | None,
             tags: dict[str, str], description: str) -> tuple[Any, bool]:
    """The version of ``model`` made from run ``run_id``: the existing one (updated), else a new one."""
    existing = sorted(client.search_model_versions(f"name = '{model}' and run_id = '{run_id}'"),
                      key=lambda v: int(v.version))
    if existing:
        version = existing[0]
        client.update_model_version(model, version.version, description=description)
        for k, v in tags.items():
            client.set_model_version_tag(model, version.version, k, v)
        return version, False
    # a database registry reads a models:/ source's LoggedModel through the global tracking URI (MLflow 3.18's
    # SqlAlchemyStore.create_model_version), not the client's: a store other than ./mlflow.db needs it set
    with _use_tracking_uri(client.tracking_uri):
        return client.create_model_version(model, source, run_id=run_id, tags=tags, description=description,
                                           model_id=model_id), True


def _float_tag(tags: dict[str, str], key: str) -> float | None:
    try:
        value = float(tags[key])
    except (KeyError, ValueError):
        return None
    return None if math.isnan(value) else value


def champion_decision(current: Any | None, version: str, value: float, metric: str, mode: str,
                      force: bool = False) -> dict[str, Any]:
    """Whether the alias moves from ``current`` (the model version it names, None: no alias yet) to ``version``,
    the new winner whose config has the mean ``value`` of ``metric`` over its seeds: only if that is strictly
    better in ``mode`` than the current champion's (its ``geoadapt.config_mean``, recorded on the same metric), or
    with ``force``. Returns ``moved``, ``version`` (the alias's version after), ``previous`` (version and value
    before, or None) and ``reason`` (one phrase)."""
    if current is None:
        return {"moved": True, "version": version, "previous": None, "reason": "no champion yet"}
    tags = dict(current.tags or {})
    held = _float_tag(tags, CONFIG_MEAN) if tags.get(METRIC) == metric else None
    previous = {"version": str(current.version), "value": held}
    if str(current.version) == version:
        return {"moved": False, "version": version, "previous": previous, "reason": "already the champion"}
    shown = f"{value:.4g}"
    if held is not None and better(value, held, mode):
        return {"moved": True, "version": version, "previous": previous,
                "reason": f"{metric} {shown} beats version {current.version}'s {held:.4g} ({mode})"}
    if held is None:
        why = f"version {current.version} has no {metric} recorded to compare with"
    else:
        why = f"version {current.version}'s {metric} {held:.4g} is not beaten by {shown} ({mode})"
    if force:
        return {"moved": True, "version": version, "previous": previous, "reason": f"--force ({why})"}
    return {"moved": False, "version": str(current.version), "previous": previous, "reason": why}


def _current_champion(client: MlflowClient, model: str, alias: str) -> Any | None:
    try:
        return client.get_model_version_by_alias(model, alias)
    except MlflowException:  # no such alias (or model) yet
        return None


def register_winners(sweep: Sweep, best: list[RankedConfig], model: str, tracking_uri: str | None = None,
                     alias: str = DEFAULT_ALIAS, force: bool = False) -> list[dict[str, Any]]:
    """Register the best trial of each config in ``best`` as a version of ``model`` and alias the first if it
    beats the current champion, or with ``force`` (module docstring); returns one row per version, the first with
    the alias's ``champion`` decision. A trial whose run holds no model is an error naming it, before anything is
    registered."""
    run_map = read_run_map(sweep.path)
    uri = resolve_tracking_uri(tracking_uri or run_map.get("tracking_uri") or sweep.meta.get("tracking_uri"))
    require_store(uri)
    client = MlflowClient(tracking_uri=uri, registry_uri=uri)
    metric = sweep.spec.metric
    values = {r["key"]: float(r["metrics"].get(metric, math.nan)) for r in finished_trials(sweep)}
    chosen = []
    for rank, config in enumerate(best, start=1):
        key = _best_trial(sweep, config, values)
        run_id = (run_map["trials"].get(key) or {}).get("run_id")
        if run_id is None:
            raise UsageError(f"{sweep.path}: trial {key} has no MLflow run at {uri}")
        chosen.append((rank, config, key, run_id, *_model_source(client, key, run_id, uri)))
    try:
        client.get_registered_model(model)
    except MlflowException:
        client.create_registered_model(model, description=f"geoadapt adapters, winners of sweeps on {metric}")
    rows = []
    for rank, config, key, run_id, source, model_id in chosen:
        tags = {SWEEP: sweep.meta.get("name", sweep.path.name), TRIAL: key, RANK: str(rank), METRIC: metric,
                VALUE: repr(values[key]), CONFIG_MEAN: repr(config.value), SEEDS: ",".join(map(str, config.seeds))}
        version, new = _version(client, model, run_id, source, model_id, tags,
                                _describe(sweep, config, rank, key, values[key], metric))
        row = {"rank": rank, "model": model, "version": int(version.version), "new": new, "run_id": run_id,
               "trial": key, "value": values[key], "config_mean": config.value, "model_id": model_id,
               "uri": f"models:/{model}/{version.version}"}
        if rank == 1:
            decision = champion_decision(_current_champion(client, model, alias), str(version.version),
                                         config.value, metric, sweep.spec.mode, force)
            if decision["moved"]:
                client.set_registered_model_alias(model, alias, version.version)
            row.update(alias=alias, alias_uri=f"models:/{model}@{alias}", champion=decision)
        rows.append(row)
    return rows

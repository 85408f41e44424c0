"""The winners of a sweep in the MLflow model registry (``geoadapt sweep best NAME --register MODEL``).

For each winning config (best first, as :func:`geoadapt.sweep.records.rank_configs` ranks them), the trial whose
own value of the sweep's metric is best among the config's seeds is registered: its run's ``model`` artifact (the
adapter as a pyfunc model: :mod:`geoadapt.mlflow_model`) becomes a new version of ``MODEL``, tagged with the sweep,
the trial, the config's rank, the trial's value and the config's mean over seeds. The version then loads with
``mlflow.pyfunc.load_model("models:/MODEL/<version>")`` and drives.
"""

from __future__ import annotations

import math
from typing import Any

from geoadapt.errors import UsageError
from geoadapt.mlflow_model import MODEL_DIR
from geoadapt.sweep.records import RankedConfig, Sweep, finished_trials
from geoadapt.sweep.tracking.journal import read_run_map
from geoadapt.sweep.tracking.mlflow_runs import require_store, resolve_tracking_uri


def _best_trial(sweep: Sweep, config: RankedConfig, values: dict[str, float]) -> str:
    sign = -1.0 if sweep.spec.mode == "max" else 1.0
    scored = [(sign * values[k], k) for k in config.trials if k in values and not math.isnan(values[k])]
    return min(scored)[1]


def register_winners(sweep: Sweep, best: list[RankedConfig], model: str, tracking_uri: str | None = None
                     ) -> list[dict[str, Any]]:
    """Register the best trial of each config in ``best`` as a version of ``model`` (module docstring); returns
    one row per version. A trial whose run holds no model is an error naming it, before anything is registered."""
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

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
        try:
            artifacts = client.list_artifacts(run_id, MODEL_DIR)
            artifact_uri = client.get_run(run_id).info.artifact_uri
        except MlflowException as exc:
            raise UsageError(f"trial {key}: run {run_id} is not readable at {uri} "
                             f"({str(exc).splitlines()[0]})") from None
        if not any(a.path.endswith("MLmodel") for a in artifacts):
            raise UsageError(f"trial {key}: run {run_id} holds no adapter model (its artifacts have no "
                             f"{MODEL_DIR}/MLmodel; run it again with this version to log one)")
        chosen.append((rank, config, key, run_id, f"{artifact_uri.rstrip('/')}/{MODEL_DIR}"))
    try:
        client.get_registered_model(model)
    except MlflowException:
        client.create_registered_model(model, description=f"geoadapt adapters, winners of sweeps on {metric}")
    rows = []
    for rank, config, key, run_id, source in chosen:
        tags = {"geoadapt.sweep": sweep.meta.get("name", sweep.path.name), "geoadapt.trial": key,
                "geoadapt.rank": str(rank), "geoadapt.metric": metric, "geoadapt.value": repr(values[key]),
                "geoadapt.config_mean": repr(config.value), "geoadapt.seeds": ",".join(map(str, config.seeds))}
        version = client.create_model_version(model, source, run_id=run_id, tags=tags)
        rows.append({"rank": rank, "model": model, "version": int(version.version), "run_id": run_id,
                     "trial": key, "value": values[key], "config_mean": config.value,
                     "uri": f"models:/{model}/{version.version}"})
    return rows

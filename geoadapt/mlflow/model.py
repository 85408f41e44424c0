"""A trial's trained adapter as an MLflow model, assembled from the trial's own files (:mod:`geoadapt.artifacts`).

**The model** is an MLflow ``python_function`` model written with MLflow's *models from code*: the code file
:mod:`geoadapt.mlflow.model_code` (which MLflow runs at load time) plus plain artifacts (the trial's ``adapter.npz``
and ``config.json``, and the frozen base-policy store ``model.json`` names, copied in). Nothing is pickled. Its
signature takes observations as ``obs_dim`` unnamed double columns, so float32 and float64 arrays and DataFrames all
pass, and gives float32 actions ``(-1, act_dim)``::

    model = mlflow.pyfunc.load_model("models:/<name>@champion")   # or "models:/<name>/<version>", "models:/<model id>"
    actions = model.predict(observations)                         # executed actions, inside the task's action box
    model.predict(observations, params={"raw": True})             # the policy's raw means instead
    model.predict(observations, params={"reset": [True]})         # new episodes: a hard switch forgets its choice

A hard switch keeps its hysteresis state from one call to the next while the batch size stays the same (one row
per env of a vector env stepped in a loop).

**Its environment.** The model's requirements pin geoadapt at the installed version, which no package index holds:
serve or predict it in an environment where geoadapt is installed, with ``--env-manager local``
(``mlflow models predict -m MODEL_URI -i obs.json -t json --env-manager local``).

:func:`log_trial_model` logs it as an MLflow 3 LoggedModel of a trial's run (the experiment's Models tab lists it;
the run's final metrics are linked to it); :func:`save_trial_model` writes it to a local directory.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from geoadapt.artifacts import MODEL_FILE

CODE_FILE = Path(__file__).with_name("model_code.py")
#: The LoggedModel's name on every trial run.
MODEL_NAME = "adapter"
_FILES = ("adapter.npz", "config.json")
#: The model's artifacts (its MLmodel's ``python_function`` artifacts), in the order :func:`model_files` returns them.
ARTIFACTS = ("config", "adapter", "bases")


@contextlib.contextmanager
def quiet() -> Iterator[None]:
    """No artifact progress bars and no advice (an input example, type hints) from MLflow: stderr belongs to the
    command."""
    key = "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"
    before = os.environ.get(key)
    os.environ[key] = "false"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            yield
    finally:
        if before is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = before


def _signature(obs_dim: int, act_dim: int):
    from mlflow.models import ModelSignature
    from mlflow.types.schema import ColSpec, ParamSchema, ParamSpec, Schema, TensorSpec

    return ModelSignature(inputs=Schema([ColSpec("double") for _ in range(obs_dim)]),
                          outputs=Schema([TensorSpec(np.dtype(np.float32), (-1, act_dim))]),
                          params=ParamSchema([ParamSpec("reset", "boolean", [False], shape=(-1,)),
                                              ParamSpec("raw", "boolean", False)]))


def _requirements() -> list[str]:
    from importlib import metadata

    out = []
    for dist in ("geoadapt", "torch", "numpy", "mlflow", "pydantic", "gymnasium"):
        try:
            out.append(f"{dist}=={metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            continue
    return out


def read_model_file(trial_dir: Path) -> dict[str, Any] | None:
    """The trial's ``model.json``; None if it wrote none (a trial function with no adapter) or it is unreadable."""
    try:
        doc = json.loads((Path(trial_dir) / MODEL_FILE).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or not all(k in doc for k in ("obs_dim", "act_dim", "store")):
        return None
    return doc if all((Path(trial_dir) / f).is_file() for f in _FILES) else None


def model_files(model_dir: Path) -> tuple[Path, Path, Path] | None:
    """The trial config, adapter state and base-policy store inside a downloaded adapter model (the directory holding
    its ``MLmodel``), as its MLmodel names them; None if it is not such a model, or names a path outside it."""
    import yaml

    root = Path(model_dir).resolve()
    try:
        doc = yaml.safe_load((root / "MLmodel").read_text())
        artifacts = doc["flavors"]["python_function"]["artifacts"]
        paths = tuple((root / artifacts[key]["path"]).resolve() for key in ARTIFACTS)
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return None
    inside = all(p.is_relative_to(root) and p.exists() for p in paths)
    return paths if inside else None  # type: ignore[return-value]


def _model_args(trial_dir: Path, doc: dict[str, Any], tmp: Path) -> dict[str, Any]:
    """The arguments of ``save_model`` / ``log_model`` for the trial in ``trial_dir``, the bases copied to ``tmp``."""
    store = Path(doc["store"])
    if not store.is_dir():
        raise FileNotFoundError(f"{store}: the base-policy store of {trial_dir} is not here")
    bases = tmp / "bases"
    bases.mkdir()
    for f in sorted(store.iterdir()):
        if f.is_file() and f.suffix in (".pt", ".json"):
            shutil.copy2(f, bases / f.name)
    trial_dir = Path(trial_dir)
    return {"python_model": str(CODE_FILE), "signature": _signature(int(doc["obs_dim"]), int(doc["act_dim"])),
            "artifacts": {"adapter": str(trial_dir / _FILES[0]), "config": str(trial_dir / _FILES[1]),
                          "bases": str(bases)},
            "pip_requirements": _requirements(),
            "metadata": {k: str(v) for k, v in {"task": doc.get("task"), **doc.get("metadata", {})}.items()}}


def save_trial_model(trial_dir: str | Path, path: str | Path) -> Path:
    """Write the adapter model of the trial in ``trial_dir`` (module docstring) to the new directory ``path``."""
    import mlflow.pyfunc

    doc = read_model_file(Path(trial_dir))
    if doc is None:
        raise FileNotFoundError(f"{trial_dir}: no trained adapter ({MODEL_FILE}, {', '.join(_FILES)})")
    with quiet(), tempfile.TemporaryDirectory(prefix="geoadapt-model-") as tmp:
        mlflow.pyfunc.save_model(str(path), **_model_args(Path(trial_dir), doc, Path(tmp)))
    return Path(path)


def log_trial_model(tracking_uri: str, run_id: str, trial_dir: str | Path, step: int = 0,
                    metrics: list[list] | None = None) -> str | None:
    """Log the adapter of the trial in ``trial_dir`` as the LoggedModel :data:`MODEL_NAME` of run ``run_id``, with
    the run's params, and its metrics at ``step`` linked to it; returns the model id (None: the trial has no
    adapter). This is ``mlflow.pyfunc.log_model`` with the run named explicitly (``Model.log``, which it calls), so
    that no active run of the caller is used and its global tracking URI is left as it was. ``metrics``: the rows
    ``[key, value, timestamp, step]`` the run's final metrics were logged with (the tracker knows them), linked
    as they are instead of read back one history per metric (MLflow's way, about 40% of the cost). A model of
    the run logged before is kept (none is added); one half logged (the server went away) is replaced."""
    import mlflow.pyfunc
    from mlflow.entities import LoggedModelStatus
    from mlflow.models import Model
    from mlflow.tracking import MlflowClient
    from mlflow.tracking._tracking_service.utils import _use_tracking_uri

    doc = read_model_file(Path(trial_dir))
    if doc is None:
        return None
    client = MlflowClient(tracking_uri=tracking_uri)
    run = client.get_run(run_id)
    for logged in client.search_logged_models([run.info.experiment_id], filter_string=(
            f"source_run_id = '{run_id}' AND name = '{MODEL_NAME}'")):
        if logged.status == LoggedModelStatus.READY:
            return logged.model_id  # logged already (a resumed driver sends the operation again)
        client.delete_logged_model(logged.model_id)  # half logged when the server went away: made again
    model = client.create_logged_model(run.info.experiment_id, MODEL_NAME, source_run_id=run_id,
                                       params=dict(run.data.params), model_type="geoadapt-adapter",
                                       tags={k: str(v) for k, v in doc.get("metadata", {}).items()})
    with quiet(), _use_tracking_uri(tracking_uri), tempfile.TemporaryDirectory(prefix="geoadapt-model-") as tmp:
        Model.log(None, name=MODEL_NAME, flavor=mlflow.pyfunc, run_id=None if metrics is not None else run_id,
                  model_id=model.model_id, step=step, **_model_args(Path(trial_dir), doc, Path(tmp)))
    if metrics is not None:
        _link(client, run_id, model.model_id, step, metrics)
    return model.model_id


def _link(client: Any, run_id: str, model_id: str, step: int, metrics: list[list]) -> None:
    """The model as the run's output at ``step``, and the run's final metric rows logged again with its id (as
    ``Model.log`` links them)."""
    from mlflow.entities import LoggedModelOutput, Metric

    client.log_outputs(run_id, [LoggedModelOutput(model_id, step)])
    rows = [Metric(k, float(v), int(ts), int(s), model_id=model_id, run_id=run_id) for k, v, ts, s in metrics]
    for i in range(0, len(rows), 1000):  # MLflow's limit on metrics per call
        client.log_batch(run_id, metrics=rows[i:i + 1000])


def dataset_entity(doc: Any) -> dict[str, str] | None:
    """The fields of the MLflow dataset entity (``mlflow.entities.Dataset``) of a trial's ``dataset.json``
    (:func:`geoadapt.artifacts.demo_dataset`); None if it is not one."""
    from mlflow.types.schema import Schema, TensorSpec

    if not isinstance(doc, dict) or not all(isinstance(doc.get(k), dict) for k in ("features", "targets", "source")):
        return None
    schema, profile = {}, {}
    for part in ("features", "targets"):
        shape, dtype = list(doc[part]["shape"]), np.dtype(doc[part]["dtype"])
        schema[part] = Schema([TensorSpec(dtype, (-1, *shape[1:]))]).to_json()
        profile.update({f"{part}_shape": shape, f"{part}_size": int(np.prod(shape)),
                        f"{part}_nbytes": int(np.prod(shape)) * dtype.itemsize})
    return {"name": str(doc.get("name", "demos")), "digest": str(doc.get("digest", "")), "source_type": "code",
            "source": json.dumps({"tags": doc["source"]}), "schema": json.dumps({"mlflow_tensorspec": schema}),
            "profile": json.dumps(profile)}

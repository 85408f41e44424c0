"""A trained adapter as an MLflow model, and a trial's demo set as an MLflow dataset.

**The model.** Every trial's artifacts hold ``model/``: an MLflow ``python_function`` model with a signature
(observations ``float32 (-1, obs_dim)`` to actions ``float32 (-1, act_dim)``), written with MLflow's *models from
code*: the model is the code file :mod:`geoadapt.mlflow_model_code` (which MLflow runs at load time) plus plain
artifacts (``adapter.npz``, ``config.json`` and the frozen base-policy store the adapter acts through). Nothing is
pickled, so loading it unpickles no code. It needs geoadapt installed where it is loaded::

    model = mlflow.pyfunc.load_model("runs:/<run id>/model")   # or "models:/<name>/<version>"
    actions = model.predict(observations)                      # (n, obs_dim) -> (n, act_dim)
    model.predict(observations, params={"reset": [True]})      # new episodes: a hard switch forgets its choice

A hard switch keeps its hysteresis state from one call to the next while the batch size stays the same (one row
per env of a vector env stepped in a loop); ``params={"reset": [True]}`` starts every row afresh before acting,
``params={"reset": mask}`` (one bool per row) the rows whose episodes just began.

**The dataset.** :func:`demo_dataset` describes a trial's demos as an MLflow dataset (numpy features =
observations, targets = expert actions, with a digest of both), whose source names how they were made (task,
goal, seed, size, noise, env parameters): the tracker logs it as the run's ``training`` input.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

MODEL_DIR = "model"
CODE_FILE = Path(__file__).with_name("mlflow_model_code.py")
#: The dataset description a trial writes beside its artifacts; the tracker logs it as the run's input.
DATASET_FILE = "dataset.json"


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """No artifact progress bars and no advice (an input example, type hints) from MLflow while a model is written:
    stderr belongs to the command."""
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
    from mlflow.types.schema import ParamSchema, ParamSpec, Schema, TensorSpec

    return ModelSignature(inputs=Schema([TensorSpec(np.dtype(np.float32), (-1, obs_dim))]),
                          outputs=Schema([TensorSpec(np.dtype(np.float32), (-1, act_dim))]),
                          params=ParamSchema([ParamSpec("reset", "boolean", [False], shape=(-1,))]))


def _requirements() -> list[str]:
    from importlib import metadata

    out = []
    for dist in ("geoadapt", "torch", "numpy", "mlflow", "pydantic", "gymnasium"):
        try:
            out.append(f"{dist}=={metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            continue
    return out


def save_adapter_model(directory: Path, adapter: Path, config: Path, store: Path, obs_dim: int, act_dim: int,
                       metadata: dict[str, Any]) -> Path:
    """Write ``directory/model`` (module docstring) from the trial's ``adapter`` state and ``config`` files and the
    base-policy ``store``; written beside and renamed into place, so that it is whole or absent."""
    import mlflow.pyfunc

    directory = Path(directory)
    final = directory / MODEL_DIR
    with _quiet(), tempfile.TemporaryDirectory(dir=directory, prefix=".model-") as tmp:
        bases = Path(tmp) / "bases"
        bases.mkdir()
        for f in sorted(Path(store).iterdir()):
            if f.is_file() and (f.suffix in (".pt", ".json")):
                shutil.copy2(f, bases / f.name)
        staged = Path(tmp) / MODEL_DIR
        mlflow.pyfunc.save_model(
            str(staged), python_model=str(CODE_FILE), signature=_signature(obs_dim, act_dim),
            artifacts={"adapter": str(adapter), "config": str(config), "bases": str(bases)},
            pip_requirements=_requirements(), metadata={k: str(v) for k, v in metadata.items()})
        if final.exists():
            shutil.rmtree(final)
        staged.rename(final)
    return final


def demo_dataset(obs: np.ndarray, actions: np.ndarray, source: dict[str, Any], name: str) -> dict[str, Any]:
    """The MLflow dataset entity of a demo set, as a JSON-ready dict (``mlflow.entities.Dataset``'s fields)."""
    import mlflow.data
    from mlflow.data.code_dataset_source import CodeDatasetSource

    ds = mlflow.data.from_numpy(np.asarray(obs, dtype=np.float32), targets=np.asarray(actions, dtype=np.float32),
                                source=CodeDatasetSource({k: str(v) for k, v in source.items()}), name=name)
    return dict(ds.to_dict())

"""The framework-free files a trial writes beside ``adapter.npz`` and ``config.json`` (:func:`geoadapt.trial.
write_artifacts`): plain JSON that any tool reads, and from which the tracking layer assembles the trial's MLflow
model and dataset (:mod:`geoadapt.mlflow`). Nothing here imports MLflow.

* ``model.json`` (:data:`MODEL_FILE`): what a model of the trained adapter needs beyond the two files: the task,
  its observation and action sizes, its action box, the base-policy store the adapter acts through, and a few
  descriptive fields (target class, optimiser, seed, goal).
* ``dataset.json`` (:data:`DATASET_FILE`): the trial's demo set described: its name, a digest of the observations
  and actions, their shapes and dtypes, and its source (how the demos were made: task, goal, seed, size, noise,
  env parameters).
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

#: The demo set's description (:func:`demo_dataset`).
DATASET_FILE = "dataset.json"
#: What a model of the adapter needs (:func:`model_description`).
MODEL_FILE = "model.json"


def _array(a: np.ndarray) -> dict[str, Any]:
    return {"shape": list(a.shape), "dtype": str(a.dtype)}


def demo_dataset(obs: np.ndarray, actions: np.ndarray, source: dict[str, Any], name: str) -> dict[str, Any]:
    """A demo set as plain JSON: ``name``, ``digest`` (8 hex digits over the float32 observations and actions),
    ``features`` and ``targets`` (shape, dtype) and ``source`` (its fields as strings)."""
    obs, actions = np.ascontiguousarray(obs, dtype=np.float32), np.ascontiguousarray(actions, dtype=np.float32)
    digest = hashlib.sha256(obs.tobytes() + actions.tobytes()).hexdigest()[:8]
    return {"name": name, "digest": digest, "features": _array(obs), "targets": _array(actions),
            "source": {k: str(v) for k, v in source.items()}}


def model_description(task: Any, store: str, metadata: dict[str, Any]) -> dict[str, Any]:
    """What a model of a trained adapter needs beyond ``adapter.npz`` and ``config.json``: ``task`` (a
    :class:`geoadapt.tasks.Task`) gives the sizes and the action box, ``store`` is the base-policy store's
    directory."""
    low, high = task.action_bounds
    return {"task": task.name, "obs_dim": int(task.obs_dim), "act_dim": int(task.act_dim),
            "action_low": [float(v) for v in low], "action_high": [float(v) for v in high], "store": str(store),
            "metadata": {k: v if isinstance(v, (int, float, str, bool, list)) or v is None else str(v)
                         for k, v in metadata.items()}}

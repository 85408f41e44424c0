"""Load a trained adapter back: from a trial's artifacts directory (``adapter.npz`` + ``config.json``, what
``geoadapt adapt --artifacts DIR`` and every sweep trial write) or from an MLflow run id (its artifacts).

``load_adapter(source)`` rebuilds the trial's target class over the same frozen base policies (the store its
config names, else the task's shipped one), takes the member the trial kept (``info["chosen_base_index"]``) and
the task's action box, loads the adapter's own state (``numpy.load`` with ``allow_pickle=False``: no code is
unpickled), and returns a :class:`LoadedAdapter` that acts on observations. A missing, corrupt or mismatched file
is a :class:`~geoadapt.errors.UsageError` naming it.
"""

from __future__ import annotations

import json
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pydantic
import torch

from geoadapt.adapters import build_adapter
from geoadapt.errors import UsageError
from geoadapt.policies.store import load_store
from geoadapt.trial import ADAPTER_FILE, CONFIG_FILE, TrialConfig


@dataclass
class LoadedAdapter:
    """A trained adapter, ready to act: ``act(obs)`` maps observations ``(n, obs_dim)`` (or one) to the
    deterministic actions ``(n, act_dim)`` the trial was evaluated with."""

    adapter: Any
    config: Any
    info: dict[str, Any]
    metrics: dict[str, float]
    source: str

    def act(self, obs: Any) -> np.ndarray:
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float32))
        with torch.no_grad():
            return self.adapter.act(torch.as_tensor(obs)).numpy()

    def evaluate(self, episodes: int = 100, goal: Any = None, seed: int = 10_000, **env: Any) -> dict[str, Any]:
        """The trial's evaluation (:func:`geoadapt.evaluation.evaluate`) on its goal (or ``goal``), with its
        evaluation parameters and ``env`` over them."""
        from geoadapt.evaluation import evaluate

        config = self.config
        target = config.task_spec.check_goal(goal) if goal is not None else config.goal
        self.adapter.eval()
        return evaluate(self.adapter, target, episodes=episodes, seed=seed, task=config.task,
                        **{**config.eval_kwargs, **env})


def _read_config(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise UsageError(f"{path}: no such file (an artifacts directory holds {CONFIG_FILE} and "
                         f"{ADAPTER_FILE})") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UsageError(f"{path}: not a readable trial config ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("config"), dict) or not isinstance(doc.get("info"), dict):
        raise UsageError(f"{path}: not a trial config (expected the keys config, metrics and info)")
    return doc


def _read_state(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise UsageError(f"{path}: no such adapter file")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise UsageError(f"{path}: not a readable adapter file ({exc})") from None


def _artifacts_of_run(run_id: str, tracking_uri: str | None) -> Path:
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    from geoadapt.sweep.tracking.mlflow_runs import require_store, resolve_tracking_uri

    uri = resolve_tracking_uri(tracking_uri)
    require_store(uri)
    client = MlflowClient(tracking_uri=uri)
    _check_trial_run(client, run_id, uri)
    out = Path(tempfile.mkdtemp(prefix="geoadapt-adapter-"))
    try:
        for name in (CONFIG_FILE, ADAPTER_FILE):
            client.download_artifacts(run_id, name, str(out))
    except MlflowException as exc:
        raise UsageError(f"--run-id {run_id}: no adapter in that run at {uri} ({str(exc).splitlines()[0]})") from None
    return out


#: The ``geoadapt.role`` tag of a sweep's parent run (:meth:`geoadapt.sweep.tracking.mlflow_runs.SweepTracker.
#: start_sweep`), which holds the spec and no adapter; a seed group's run holds its first seed's adapter.
_PARENT_ROLE = "sweep"
_CHILDREN_SHOWN = 3


def _check_trial_run(client: Any, run_id: str, uri: str) -> None:
    """A run that is there and may hold an adapter: a sweep's parent run is named as such, with the trial runs to
    pass instead."""
    from mlflow.exceptions import MlflowException

    try:
        run = client.get_run(run_id)
    except MlflowException as exc:
        raise UsageError(f"--run-id {run_id}: no such run at {uri} ({str(exc).splitlines()[0]})") from None
    if run.data.tags.get("geoadapt.role") != _PARENT_ROLE:
        return
    children = client.search_runs([run.info.experiment_id], f"tags.`mlflow.parentRunId` = '{run_id}'",
                                  max_results=1000, order_by=["attributes.start_time ASC"])
    shown = ", ".join(f"{c.info.run_id} ({c.info.run_name})" for c in children[:_CHILDREN_SHOWN])
    more = f" and {len(children) - _CHILDREN_SHOWN} more" if len(children) > _CHILDREN_SHOWN else ""
    listed = f"{shown}{more}" if children else "none yet"
    name = run.data.tags.get("geoadapt.sweep") or run.info.run_name
    raise UsageError(f"--run-id {run_id}: this is the sweep's parent run of {name!r}, which holds no adapter (its "
                     f"trials are its child runs: {listed}); pass one of those")


def load_adapter(source: str | Path, tracking_uri: str | None = None) -> LoadedAdapter:
    """The adapter of a trial: ``source`` an artifacts directory, else an MLflow run id (module docstring)."""
    directory = Path(source)
    if not directory.is_dir():
        if any(sep in str(source) for sep in ("/", "\\")):
            raise UsageError(f"{source}: no such artifacts directory")
        directory = _artifacts_of_run(str(source), tracking_uri)
    return load_adapter_files(directory / CONFIG_FILE, directory / ADAPTER_FILE, source=str(source))


def load_adapter_files(config_path: Path, adapter_path: Path, store: str | Path | None = None,
                       source: str | None = None) -> LoadedAdapter:
    """The adapter of a trial from its ``config.json`` and ``adapter.npz``, over the base policies of ``store``
    (None: the store the config names, else the task's shipped one; an MLflow model carries its own)."""
    doc = _read_config(config_path)
    state = _read_state(adapter_path)
    try:
        config = TrialConfig.model_validate(doc["config"])
    except pydantic.ValidationError as exc:
        err = exc.errors()[0]
        raise UsageError(f"{config_path}: config.{'.'.join(map(str, err['loc']))}: {err['msg']}") from None
    bases = load_store(store if store is not None else config.store)
    index = doc["info"].get("chosen_base_index")
    adapter = build_adapter(config.target_class, [b.policy for b in bases], index, seed=config.seed,
                            fields=config.class_fields(), task=config.task_spec)
    try:
        adapter.load_adapter_state(state)
    except (RuntimeError, KeyError, ValueError) as exc:
        raise UsageError(f"{adapter_path}: does not fit a {config.target_class} adapter over these base "
                         f"policies ({str(exc).splitlines()[0]})") from None
    adapter.eval()
    metrics = dict(doc.get("metrics") or {})
    return LoadedAdapter(adapter, config, doc["info"], metrics, source or str(config_path.parent))

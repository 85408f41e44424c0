"""Load a trained adapter back: from a trial's artifacts directory (``adapter.npz`` + ``config.json``, what
``geoadapt adapt --artifacts DIR`` and every sweep trial write), from an MLflow run id (its artifacts), or from a
registered version of its MLflow model, ``models:/NAME@ALIAS`` or ``models:/NAME/VERSION`` (what ``geoadapt sweep best
NAME --register MODEL`` makes, ``@champion`` its best), over the copy of the bases that the model carries.

``load_adapter(source)`` rebuilds the trial's target class over the same frozen base policies (the store its
config names, else the task's shipped one), takes the member the trial kept (``info["chosen_base_index"]``) and
the task's action box, loads the adapter's own state (``numpy.load`` with ``allow_pickle=False``: no code is
unpickled), and returns a :class:`LoadedAdapter` that acts on observations. A missing, corrupt or mismatched file
is a :class:`~geoadapt.errors.UsageError` naming it. A directory needs no MLflow; a run id and a model are read through
the MLflow seam (:mod:`geoadapt.mlflow.runs`), with no progress bars.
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
    deterministic actions ``(n, act_dim)`` the trial was evaluated with, as the env executes them (inside the
    task's action box, NaN as 0); ``act(obs, raw=True)`` gives the policy's raw means instead."""

    adapter: Any
    config: Any
    info: dict[str, Any]
    metrics: dict[str, float]
    source: str

    def act(self, obs: Any, raw: bool = False) -> np.ndarray:
        obs = np.ascontiguousarray(np.atleast_2d(np.asarray(obs, dtype=np.float32)))  # C order: the same sums
        with torch.no_grad():
            actions = self.adapter.act(torch.as_tensor(obs))
            return actions.numpy() if raw else self.adapter.clip(torch.nan_to_num(actions, nan=0.0)).numpy()

    def evaluate(self, episodes: int = 100, goal: Any = None, seed: int = 10_000, **env: Any) -> dict[str, Any]:
        """The trial's evaluation (:func:`geoadapt.evaluation.evaluate`) on its goal (or ``goal``), with its
        evaluation parameters and ``env`` over them."""
        from geoadapt.evaluation import evaluate

        config = self.config
        target = config.task_spec.check_goal(goal) if goal is not None else config.goal
        if not target:  # a trial on a recording that named no goal
            raise UsageError(f"{self.source}: the trial learned from a recording that names no goal; give one "
                             "(--goal) to evaluate it")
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


#: How a source names a registered model's version rather than a directory or a run.
MODEL_URI_PREFIX = "models:/"


def load_adapter(source: str | Path, tracking_uri: str | None = None) -> LoadedAdapter:
    """The adapter of a trial: ``source`` an artifacts directory, an MLflow run id, or ``models:/NAME@ALIAS`` /
    ``models:/NAME/VERSION`` (module docstring); ``tracking_uri``: the MLflow store of a run or a model (default:
    ``MLFLOW_TRACKING_URI``, else ``./mlflow.db``)."""
    if str(source).startswith(MODEL_URI_PREFIX):
        from geoadapt.mlflow.runs import download_model_files  # the seam: only a run or a model needs MLflow

        with tempfile.TemporaryDirectory(prefix="geoadapt-model-") as tmp:
            config, state, bases = download_model_files(str(source), Path(tmp), tracking_uri)
            return load_adapter_files(config, state, store=bases, source=str(source))
    directory = Path(source)
    if not directory.is_dir():
        if any(sep in str(source) for sep in ("/", "\\")):
            raise UsageError(f"{source}: no such artifacts directory")
        from geoadapt.mlflow.runs import download_run_files  # the seam: only a run id needs MLflow

        directory = download_run_files(str(source), (CONFIG_FILE, ADAPTER_FILE), tracking_uri)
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

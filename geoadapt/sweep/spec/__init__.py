"""The spec: the typed model (:mod:`.model`), YAML loading with line numbers (:mod:`.load`) and ``--set``
overrides (:mod:`.overrides`), the search space (:mod:`.space`), the checks (:mod:`.check`) and the plan
(:mod:`.plan`, one :class:`TrialEntry` per trial).
Nothing here imports Ray or MLflow.

The names below are loaded on first use: the checks import the trial model (torch), and the commands that only
read a sweep's directory (``sweep list``, ``status``, ``cancel``) import :mod:`.model` alone."""

from __future__ import annotations

from importlib import import_module
from typing import Any

_NAMES = {"TrialEntry": "entry", "LoadedSpec": "load", "load_spec": "load", "parse_spec": "load",
          "OPTUNA_ALGORITHMS": "model", "Objective": "model", "SpecError": "model", "SweepSpec": "model",
          "Plan": "plan", "plan_trials": "plan"}

__all__ = ["OPTUNA_ALGORITHMS", "LoadedSpec", "Objective", "Plan", "SpecError", "SweepSpec", "TrialEntry",
           "load_spec", "parse_spec", "plan_trials"]


def __getattr__(name: str) -> Any:
    if name in _NAMES:
        return getattr(import_module(f"{__name__}.{_NAMES[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

"""One trial as the sweep runs it, the same for grid, random and Optuna search: :class:`TrialEntry`.

The planner (grid, random) and the define-by-run space (Optuna) make entries; Tune carries each in its trial's
config under one key (:meth:`TrialEntry.to_tune`); the trainable and the tracking callback read it back with
:meth:`TrialEntry.from_tune`. The config is validated once, when the entry is made: ``params`` holds every
:class:`~geoadapt.trial.TrialConfig` field (defaults filled in), which the callback logs as the run's params.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from geoadapt.trial import TrialConfig

#: The key of the entry in a Tune trial config (Optuna's sampled params sit beside it).
TUNE_KEY = "t"


@dataclass(frozen=True)
class TrialEntry:
    """``config``: the trial's config as planned (what ``run_trial`` is given); ``params``: the validated config
    with every field (json types); ``key``: the stable key of the MLflow run map, ``None`` under Optuna (Tune's
    trial id names the trial, :meth:`key_for`)."""

    name: str
    config: dict[str, Any]
    params: dict[str, Any]
    key: str | None = None

    @classmethod
    def planned(cls, config: dict[str, Any], name: str, key: str | None = None) -> TrialEntry:
        """An entry for ``config``, validated here (raises pydantic's ``ValidationError``)."""
        return cls(name, config, TrialConfig.model_validate(config).model_dump(mode="json"), key)

    def key_for(self, trial_id: str) -> str:
        return self.key or trial_id

    def to_tune(self) -> dict[str, Any]:
        return {TUNE_KEY: {"key": self.key, "name": self.name, "trial": self.config, "params": self.params}}

    @classmethod
    def from_tune(cls, config: dict[str, Any]) -> TrialEntry:
        entry = config[TUNE_KEY]
        return cls(entry["name"], entry["trial"], entry["params"], entry["key"])

"""One trial as the sweep runs it, the same for grid, random and Optuna search: :class:`TrialEntry`.

The planner (grid, random) and the define-by-run space (Optuna) make entries. Tune carries each in its trial's
config under one key: a planned entry as its index in the plan (Tune copies its whole search space for every
trial it makes, so a grid over the entries themselves would cost the driver quadratic time in the sweep's size),
a sampled one as itself (:meth:`TrialEntry.to_tune`). The trainable and the tracking callback, which hold the
plan, read it back with :meth:`TrialEntry.from_tune`: the one place that knows both.

The config is validated once, when the entry is made (:func:`geoadapt.sweep.spec.space.make_entry`): ``params``
holds every :class:`~geoadapt.trial.TrialConfig` field (defaults filled in), which the callback logs as the run's
params. This module holds the record alone, so that a trial actor reads its entry without loading the training
stack (torch, the adapters) that validation needs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

#: The key of the entry in a Tune trial config (Optuna's sampled params sit beside it).
TUNE_KEY = "t"


@dataclass(frozen=True)
class TrialEntry:
    """``config``: the trial's config as planned (what ``run_trial`` is given); ``params``: the validated config
    with every field and the values the trial uses where the class fills in a default
    (:meth:`~geoadapt.trial.TrialConfig.resolved`, json types); ``key``: the stable key of the MLflow run map,
    ``None`` under Optuna (Tune's trial id names the trial, :meth:`key_for`); ``defaulted``: the fields whose value
    came from the class's defaults (the report leaves them out of a configuration's name)."""

    name: str
    config: dict[str, Any]
    params: dict[str, Any]
    key: str | None = None
    defaulted: tuple[str, ...] = ()

    def key_for(self, trial_id: str) -> str:
        return self.key or trial_id

    def to_tune(self) -> dict[str, Any]:
        return {TUNE_KEY: {"key": self.key, "name": self.name, "trial": self.config, "params": self.params,
                           "defaulted": list(self.defaulted)}}

    @classmethod
    def from_tune(cls, config: dict[str, Any], planned: Sequence[TrialEntry] | None = None) -> TrialEntry:
        """The entry of a Tune trial config: ``planned[i]`` for a grid index, else the sampled entry itself."""
        entry = config[TUNE_KEY]
        if isinstance(entry, int):
            if planned is None:
                raise ValueError("a planned trial's entry needs the plan")
            return planned[entry]
        return cls(entry["name"], entry["trial"], entry["params"], entry["key"], tuple(entry.get("defaulted", ())))

"""A sweep's runs as the report reads them: one :class:`TrialRun` per run that scored one configuration on one seed
(a trial run, or a seed run of a seed group: :data:`geoadapt.mlflow.tags.SCORED_ROLES`), and the sweep's."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from geoadapt.adapters import ADAPTERS, Adapter
from geoadapt.errors import UsageError
from geoadapt.mlflow.run_config import run_params
from geoadapt.mlflow.tags import DEFAULTED, LAYOUT_PARAMS, PARENT_RUN_ID, ROLE, SCORED_ROLES, Role
from geoadapt.optim import OPTIMISERS, Optimiser
from geoadapt.tasks import DEFAULT_TASK

SUCCESS = "eval/success_rate"
SWITCH_RATE = "eval/switch_rate"
THRESHOLD = 0.9
#: Trial params that do not define a configuration (seeds are what a configuration is repeated over).
NON_CONFIG_PARAMS = {"seed", "eval_episodes", "train_eval_episodes", "base_policies", "name"}
#: Trial fields shown only when set to other than their default (``selection``'s is ``states``; runs logged before
#: the field existed, which have no such param, selected by ``train`` and say so nowhere).
QUIET_DEFAULTS = {"selection": "states", "clip_actions": "False"}


def _is_condition(key: str) -> bool:
    """A param of the task a method is tested on (the goal, ``env.*``, ``eval_env.*``), not of the method."""
    return key == "goal" or key.startswith(("env.", "eval_env."))


@dataclass
class TrialRun:
    """One trial's MLflow run, reduced to what the report reads."""

    run_id: str
    name: str
    status: str
    params: dict[str, str]
    metrics: dict[str, float]
    history: dict[str, list[tuple[int, float]]] = field(default_factory=dict)
    defaulted: frozenset[str] = frozenset()
    """params filled in from the class's defaults (not given in the trial's config: the run's
    :data:`~geoadapt.mlflow.tags.DEFAULTED` tag, a seed run's its group's); the table shows a configuration as it was
    given, so those are left out"""

    @property
    def task(self) -> str:
        """The task the trial ran on (runs logged before tasks were named ran on CarGoal)."""
        return self.params.get("task", DEFAULT_TASK)

    @property
    def target_class(self) -> str:
        return self.params.get("target_class", "?")

    @property
    def optimiser(self) -> str:
        return self.params.get("optimiser", "?")

    @property
    def method(self) -> str:
        return f"{self.target_class} + {self.optimiser}"

    # -- traits of the run's class and optimiser, looked up in the registries by the params' names ---------------
    @property
    def adapter_class(self) -> type[Adapter] | None:
        """The run's target class (None: a name no longer registered)."""
        return ADAPTERS.get(self.target_class)

    @property
    def optimiser_class(self) -> type[Optimiser] | None:
        return OPTIMISERS.get(self.optimiser)

    def has_field(self, name: str) -> bool:
        """Whether the run's class has the trial field ``name`` of its own (e.g. ``epsilon``)."""
        cls = self.adapter_class
        return cls is not None and name in cls.fields_model.model_fields

    @property
    def learns_from_demos(self) -> bool:
        """The run's optimiser learns from demos (an unknown one is counted as if it did)."""
        opt = self.optimiser_class
        return opt is None or opt.learns_from_demos

    @property
    def drawn_first(self) -> bool:
        """Fig. 2 draws a trajectory of the classes that ask for it first (``Adapter.report_trajectory_first``)."""
        cls = self.adapter_class
        return cls is not None and cls.report_trajectory_first

    @property
    def geometric(self) -> bool:
        """The run's class is one of the geometric classes (``Adapter.geometric``)."""
        cls = self.adapter_class
        return cls is not None and cls.geometric

    @property
    def condition(self) -> tuple[tuple[str, str], ...]:
        """The task the method was tested on, the method aside: the goal and the env and eval_env settings given."""
        return tuple(sorted((k, v) for k, v in self.params.items() if _is_condition(k) and k not in self.defaulted))

    @property
    def from_scratch_online(self) -> bool:
        """A class with no base trained by an optimiser with an env-step budget and no demos (PPO from scratch):
        the reference line of Fig. 1."""
        cls, opt = self.adapter_class, self.optimiser_class
        return cls is not None and opt is not None and not cls.uses_bases and opt.uses_env and not opt.learns_from_demos

    def number(self, key: str) -> float | None:
        value = self.params.get(key)
        if value is None:
            return None
        try:
            return float(value)
        except ValueError:
            return None

    @property
    def complete(self) -> bool:
        value = self.metrics.get(SUCCESS)
        return self.status == "FINISHED" and value is not None and math.isfinite(value)

    def config_key(self) -> tuple[tuple[str, str], ...]:
        """The configuration, seeds aside; the task as :attr:`task` reads it (absent in runs before tasks)."""
        return tuple(sorted([(k, v) for k, v in self.params.items() if k not in NON_CONFIG_PARAMS | {"task"}
                             and QUIET_DEFAULTS.get(k) != v] + [("task", self.task)]))


@dataclass
class SweepRuns:
    experiment: str
    experiment_id: str
    parent_run_ids: list[str]
    trials: list[TrialRun]

    @property
    def complete(self) -> list[TrialRun]:
        return [t for t in self.trials if t.complete]

    @property
    def incomplete(self) -> list[TrialRun]:
        return [t for t in self.trials if not t.complete]

    @property
    def tasks(self) -> list[str]:
        return sorted({t.task for t in self.trials})

    def of_task(self, task: str) -> SweepRuns:
        """The runs of one task: a table never pools trials of unlike tasks."""
        return SweepRuns(self.experiment, self.experiment_id, self.parent_run_ids,
                         [t for t in self.trials if t.task == task])


def load_sweep_runs(client: Any, experiment: str) -> SweepRuns:
    """Read the experiment's scored runs (trial runs and seed runs; hard-switching success histories too) through
    ``MlflowClient``. A seed run takes its group run's defaulted fields (the group is its MLflow parent)."""
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        raise UsageError(f"--experiment: no MLflow experiment named {experiment!r} at this tracking URI")
    runs = client.search_runs([exp.experiment_id], max_results=50000)
    parents = [r.info.run_id for r in runs if r.data.tags.get(ROLE) == Role.SWEEP]
    defaulted = {r.info.run_id: _defaulted(r.data.tags) for r in runs if r.data.tags.get(ROLE) == Role.GROUP}
    trials = []
    for r in runs:
        role = r.data.tags.get(ROLE)
        if role not in SCORED_ROLES:
            continue
        trial = TrialRun(
            run_id=r.info.run_id,
            name=r.info.run_name or r.info.run_id,
            status=r.info.status,
            params={k: v for k, v in run_params(r.data.params).items() if k not in LAYOUT_PARAMS},
            metrics=dict(r.data.metrics),
            defaulted=defaulted.get(r.data.tags.get(PARENT_RUN_ID), frozenset()) if role == Role.SEED else
            _defaulted(r.data.tags),
        )
        if trial.has_field("epsilon"):  # Fig. 3: success over training, per epsilon
            trial.history[SUCCESS] = [(m.step, m.value) for m in client.get_metric_history(trial.run_id, SUCCESS)]
        trials.append(trial)
    if not trials:
        raise UsageError(f"--experiment: experiment {experiment!r} has no trial runs (has its sweep run?)")
    return SweepRuns(experiment, exp.experiment_id, parents, trials)


def _defaulted(tags: dict[str, str]) -> frozenset[str]:
    return frozenset(n for n in tags.get(DEFAULTED, "").split(",") if n)

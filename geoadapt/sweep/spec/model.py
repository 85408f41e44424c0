"""Sweep specs: YAML files under ``sweeps/`` mapped onto typed models that reject unknown keys.

A spec names the sweep, the base-policy store, the target goal(s), the fixed part of every trial's
:class:`geoadapt.trial.TrialConfig`, a search space over any trial field, explicit ``configs`` (each crossed with
the space), the search algorithm, repeats over seeds or seed groups (``seeds``), the metric and its reduction,
early stopping, resources, concurrency, the failure policy and tracking: the typed model alone (loading with line
numbers is :mod:`geoadapt.sweep.spec.load`). Every error is a :class:`SpecError` (a
:class:`~geoadapt.errors.UsageError`) whose one-line message names the file, the field and, where the YAML parser
knows it, the line. Nothing here imports Ray or MLflow.

Example (``sweeps/example.yaml`` is a complete one)::

    name: example
    fixed: {eval_episodes: 20, iterations: 3}
    space:
      target_class: {grid: [obs_align, hard_switch]}
      optimiser: {grid: [cem, sgd]}
      epsilon: {grid: [0.0, 0.3], when: {target_class: hard_switch}}
    search: {algorithm: grid}
    repeats: 2
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    StrictFloat,
    StrictInt,
    StrictStr,
    model_validator,
)

from geoadapt.errors import UsageError
from geoadapt.stats import better

Scalar = StrictBool | StrictInt | StrictFloat | StrictStr
#: A whole ``env`` / ``eval_env`` / ``optim`` mapping as one grid or choice value (``env: {grid: [{}, {friction:
#: 0.4, mass: 1800}]}``): settings that vary together, as Tune's ``grid_search`` over dicts.
Mapping = dict[StrictStr, Scalar]
Value = Scalar | Mapping
OPTUNA_ALGORITHMS = ("tpe", "cmaes", "gp")
KINDS = ("grid", "choice", "uniform", "loguniform", "randint")
#: Trial fields the spec sets elsewhere (``targets``, ``base_policies``, ``repeats``): not in ``fixed``/``space``.
RESERVED_FIELDS = {"goal": "targets", "base_policies": "base_policies", "task": "task"}
#: Trial fields that are dicts, searched key by key as ``optim.lr``, ``env.friction``, ``eval_env.mass``.
NESTED_FIELDS = ("optim", "env", "eval_env", "adapter")


def nested(name: str) -> tuple[str, str] | None:
    """``("env", "friction")`` for ``env.friction``; None for a plain field."""
    head, dot, key = name.partition(".")
    return (head, key) if dot and head in NESTED_FIELDS else None


class SpecError(UsageError):
    """A malformed sweep spec; the message names the file, the field and the line where known."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Param(_Model):
    """One searched trial field: exactly one of the distributions, optionally only ``when`` others match.

    ``grid``: every value is tried (all combinations with the other grid parameters); ``choice``: sampled
    uniformly; ``uniform`` / ``loguniform``: ``[low, high]`` floats; ``randint``: ``[low, high]`` integers,
    both ends included. ``when: {field: value or [values]}`` makes the parameter exist only in trials where
    every named field (a fixed or categorical searched field, or one the explicit ``configs`` set) takes one of
    those values. The values of a whole ``env``, ``eval_env`` or ``optim`` are mappings (:data:`Mapping`).
    """

    grid: Annotated[list[Value], Field(min_length=1)] | None = None
    choice: Annotated[list[Value], Field(min_length=1)] | None = None
    uniform: tuple[float, float] | None = None
    loguniform: tuple[float, float] | None = None
    randint: tuple[StrictInt, StrictInt] | None = None
    when: dict[str, Value | list[Value]] | None = None

    @model_validator(mode="after")
    def _one_distribution(self) -> Param:
        given = [k for k in KINDS if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of {', '.join(KINDS)} (got {', '.join(given) or 'none'})")
        kind = given[0]
        if kind in ("grid", "choice"):
            values = getattr(self, kind)
            if len({json.dumps(v, sort_keys=True) for v in values}) != len(values):
                raise ValueError(f"{kind}: duplicate values {values}")
        else:
            low, high = getattr(self, kind)
            if not (math.isfinite(low) and math.isfinite(high)):
                raise ValueError(f"{kind}: bounds must be finite, got [{low}, {high}]")
            if kind == "randint" and low > high:
                raise ValueError(f"randint: low {low} must be <= high {high}")
            if kind != "randint" and not low < high:
                raise ValueError(f"{kind}: low {low} must be < high {high}")
            if kind == "loguniform" and low <= 0:
                raise ValueError(f"loguniform: low must be > 0, got {low}")
        if self.when is not None and not self.when:
            raise ValueError("when: empty; name at least one field")
        return self

    @property
    def kind(self) -> str:
        return next(k for k in KINDS if getattr(self, k) is not None)

    @property
    def values(self) -> list[Any] | None:
        """The candidate values of a categorical (grid/choice) parameter, else ``None``."""
        return self.grid if self.grid is not None else self.choice

    def condition(self) -> dict[str, list[Any]]:
        return {k: (v if isinstance(v, list) else [v]) for k, v in (self.when or {}).items()}


class Search(_Model):
    """``algorithm``: grid (every combination of grid parameters; only grid parameters allowed), random (grid
    parameters enumerated, the others sampled ``num_samples`` times per grid point), or Optuna's tpe / cmaes /
    gp samplers through Tune (all parameters sampled, grid ones as categorical; ``num_samples`` trials)."""

    algorithm: Literal["grid", "random", "tpe", "cmaes", "gp"] = "grid"
    num_samples: Annotated[StrictInt, Field(gt=0)] | None = None
    seed: StrictInt = 0


class EarlyStopping(_Model):
    """ASHA (asynchronous successive halving) on a metric the trials report every iteration (e.g. ``train/loss``,
    mode ``min``; the final metrics exist only at the end). Time is Tune's ``training_iteration`` (one per
    reported iteration, plus one for the final report, plus one per seed of a seed group that finishes before its
    last): ``max_t`` must exceed that, or every trial is stopped before its final evaluation. In a seed group the
    per-iteration metric is aggregated over the seeds like the sweep metric (``seeds.aggregate``)."""

    scheduler: Literal["asha"] = "asha"
    metric: StrictStr | None = None  # default: the sweep's metric
    mode: Literal["max", "min"] | None = None
    max_t: Annotated[StrictInt, Field(gt=0)] = 100
    grace_period: Annotated[StrictInt, Field(gt=0)] = 1
    reduction_factor: Annotated[float, Field(gt=1)] = 2.0


class Resources(_Model):
    """Per trial. Rollout workers take no logical CPU: a trial blocks while its evaluation runs on them."""

    cpu: Annotated[float, Field(gt=0)] = 1.0
    gpu: Annotated[float, Field(ge=0)] = 0.0


class Failure(_Model):
    max_retries: Annotated[StrictInt, Field(ge=0)] = 1


class Seeds(_Model):
    """A seed group: each trial runs its config on ``per_trial`` seeds (the trial's ``seed``, ``seed + 1``, ...) in
    lock step and reports ``aggregate`` over them (mean, iqm, lcb: :mod:`geoadapt.sweep.run.seeds`) under the sweep's
    metric, so the searcher sees one value per config and early stopping acts on the per-iteration aggregate.
    In MLflow each group is a child run of the sweep and each seed a child run of its group."""

    per_trial: Annotated[StrictInt, Field(gt=0)]
    aggregate: Literal["mean", "iqm", "lcb"] = "mean"


#: How long the tracking server may be away before the sweep stops (resumable), and the cap of the retry backoff.
OUTAGE_LIMIT_S = 300.0
RETRY_MAX_S = 15.0


class Tracking(_Model):
    """Where trials are tracked, and how a tracking server that goes away is ridden through: the driver queues its
    writes and retries them (backoff doubling from 1 s up to ``retry_max_s``) while trials run on; once the server
    has been away for ``outage_limit_s`` seconds, the sweep stops as Ctrl-C stops it, its writes kept for
    ``sweep resume`` (:mod:`geoadapt.sweep.tracking.outbox`)."""

    experiment: StrictStr | None = None  # default: the sweep's name
    uri: StrictStr | None = None  # default: --tracking-uri, then MLFLOW_TRACKING_URI, then the embedded store
    outage_limit_s: Annotated[float, Field(gt=0, le=7 * 24 * 3600)] = OUTAGE_LIMIT_S
    retry_max_s: Annotated[float, Field(ge=0.1, le=3600)] = RETRY_MAX_S

    @model_validator(mode="after")
    def _retry_within_limit(self) -> Tracking:
        if self.retry_max_s > self.outage_limit_s:
            raise ValueError(f"retry_max_s {self.retry_max_s:g} exceeds outage_limit_s {self.outage_limit_s:g}")
        return self


class Rollouts(_Model):
    """The pool of rollout workers that evaluate adapters (in each trial's task). ``workers``: default
    max_concurrent_trials (0: each trial evaluates in its own process); ``cpus``: logical CPUs per worker, default 0
    because the trial that submitted an evaluation waits for it (give them CPUs on a cluster where evaluation
    dominates)."""

    workers: Annotated[StrictInt, Field(ge=0)] | None = None
    cpus: Annotated[float, Field(ge=0)] = 0.0


@dataclass(frozen=True)
class Objective:
    """How a sweep judges a trial, in one object for the trainable, the callback, the searcher and the records:
    the metric and its mode, its reduction over one seed's evaluations, the seeds per trial and their aggregate,
    whether each seed gets its own MLflow run (a seed group), and the scheduler's per-iteration metric."""

    metric: str = "eval/success_rate"
    mode: str = "max"
    metric_reduction: str = "last"  # over one seed's evaluations of the metric
    seeds_per_trial: int = 1  # a seed group's, or repeats under model-based search
    aggregate: str = "mean"  # over a trial's seeds (geoadapt.sweep.run.seeds)
    seed_runs: bool = False  # per-seed MLflow runs under the trial's (a seed group of more than one seed)
    step_metric: str | None = None  # the scheduler's per-iteration metric (aggregated like the sweep metric)
    step_mode: str = "max"

    def better(self, value: float, than: float | None) -> bool:
        """``value`` beats ``than`` (``None``: nothing yet) in this objective's mode."""
        return better(value, than, self.mode)

    def record(self) -> dict[str, object]:
        """The fields ``sweep.json`` and the parent run's params record."""
        return {"metric": self.metric, "mode": self.mode, "metric_reduction": self.metric_reduction,
                "seeds_per_trial": self.seeds_per_trial, "seeds_aggregate": self.aggregate}


class SweepSpec(_Model):
    name: Annotated[StrictStr, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")]
    description: StrictStr = ""
    task: StrictStr = "cargoal"  # a registered task or module:Class (geoadapt.tasks)
    base_policies: StrictStr | None = None
    targets: Annotated[list[tuple[float, ...]], Field(min_length=1)] | None = None
    fixed: dict[str, Any] = {}
    space: dict[str, Param] | None = None
    configs: Annotated[list[dict[str, Any]], Field(min_length=1)] | None = None  # explicit, x the space (grid only)
    search: Search = Search()
    repeats: Annotated[StrictInt, Field(gt=0)] = 1
    seeds: Seeds | None = None
    metric: StrictStr = "eval/success_rate"
    mode: Literal["max", "min"] = "max"
    metric_reduction: Literal["last", "best", "mean"] = "last"  # over one seed's evaluations of the metric
    early_stopping: EarlyStopping | None = None
    resources: Resources = Resources()
    max_concurrent_trials: Annotated[StrictInt, Field(gt=0)] = 2
    failure: Failure = Failure()
    tracking: Tracking = Tracking()
    rollouts: Rollouts = Rollouts()
    storage: StrictStr | None = None  # root of sweep directories; default ./sweep_runs
    trial_fn: Literal["run_trial", "noop"] = "run_trial"

    @property
    def experiment(self) -> str:
        return self.tracking.experiment or self.name

    @property
    def seeds_per_trial(self) -> int:
        """Seeds inside one trial: the seed group's, else ``repeats`` under model-based search (a mean)."""
        if self.seeds is not None:
            return self.seeds.per_trial
        return self.repeats if self.search.algorithm in OPTUNA_ALGORITHMS else 1

    @property
    def aggregate(self) -> str:
        return self.seeds.aggregate if self.seeds is not None else "mean"

    @property
    def objective(self) -> Objective:
        es = self.early_stopping
        return Objective(metric=self.metric, mode=self.mode, metric_reduction=self.metric_reduction,
                         seeds_per_trial=self.seeds_per_trial, aggregate=self.aggregate,
                         seed_runs=self.seeds is not None and self.seeds.per_trial > 1,
                         step_metric=(es.metric or self.metric) if es is not None else None,
                         step_mode=(es.mode or self.mode) if es is not None else self.mode)

    @property
    def rollout_workers(self) -> int:
        return self.max_concurrent_trials if self.rollouts.workers is None else self.rollouts.workers



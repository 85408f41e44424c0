"""The one interface every optimiser implements, and what it is given and returns.

An optimiser fits an adapter *in place*: ``fit(adapter, context, budget) -> FitResult``. Budgets are explicit
(:class:`Budget`): demo timesteps (fixed by the demos in the context), env steps (online optimisers) and
iterations (what one iteration is, each optimiser says). ``FitResult.loss`` is the selection criterion the
paper's ensemble uses (lower is better): the final training loss for the offline optimisers, minus the mean
training-episode return for the online ones (``FitResult.selection``; ``FitResult.loss`` is the last
training loss, reported as ``train/loss``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import pydantic

from geoadapt.adapters.base import Adapter
from geoadapt.demos import Demos
from geoadapt.losses import DemoBatch, ImitationLoss
from geoadapt.rollout import LocalRollouts, RolloutSource, RolloutStream
from geoadapt.tasks import DEFAULT_TASK, Goal

#: What an optimiser (and a trial) reports progress to: ``report(metrics, step)``, the metrics of one step.
Report = Callable[[dict[str, float], int], None]


@dataclass(frozen=True)
class Budget:
    """``env_steps``/``iterations`` None: the optimiser's default. ``demo_timesteps`` is informational (the
    demos in the context are exactly that many)."""

    demo_timesteps: int = 0
    env_steps: int | None = None
    iterations: int | None = None


@dataclass
class FitContext:
    """Everything an optimiser may use besides the adapter: the target goal, the demos (None for PPO), the
    offline objective, a seed, a per-iteration report callback, and where env rollouts come from."""

    goal: Goal
    demos: Demos | None
    batch: DemoBatch | None
    objective: ImitationLoss
    seed: int
    report: Report | None = None
    step_offset: int = 0
    report_every: int = 50  # optimisers with cheap iterations (bc) report every this many
    prior_fitted: bool = False  # the adapter starts from a prior's fit (searches stay near it), not the identity
    rollouts: RolloutSource | None = None  # the source of training rollouts (None: a local vector env)
    task: str = DEFAULT_TASK  # the task's name or module:Class (geoadapt.tasks)
    env: dict[str, Any] = field(default_factory=dict)  # the task env's keyword arguments (TrialConfig.env)

    def open_rollouts(self, num_envs: int, seed: int, **env_kwargs: Any) -> RolloutStream:
        """A rollout stream on the target goal from the injected source (:mod:`geoadapt.rollout`), with the trial's
        env parameters (``env_kwargs`` over them)."""
        return (self.rollouts or LocalRollouts()).open(self.goal, num_envs, seed, task=self.task,
                                                       **{**self.env, **env_kwargs})

    def emit(self, metrics: dict[str, float], step: int) -> None:
        if self.report is not None:
            self.report(metrics, self.step_offset + step)


@dataclass
class FitResult:
    """``loss``: the last training loss; ``selection``: the ensemble's criterion (None: ``loss``)."""

    loss: float
    env_steps: int = 0
    iterations: int = 0
    history: list[dict[str, float]] = field(default_factory=list)
    diverged: bool = False
    selection: float | None = None

    @property
    def selection_loss(self) -> float:
        value = self.loss if self.selection is None else self.selection
        return value if math.isfinite(value) else math.inf


class Settings(pydantic.BaseModel, extra="forbid", frozen=True):
    """Base of every optimiser's settings model (unknown keys are refused, naming the field)."""


class Optimiser(ABC):
    """An optimiser by name; ``Settings`` validates the trial's ``optim`` dict. What a trial and the report need
    to know of an optimiser (what it learns from, its budget checks, what it can train) it declares here, in
    its own file, so that no other file names it."""

    name: ClassVar[str]
    settings_model: ClassVar[type[Settings]] = Settings
    #: learns from demonstrations: a trial builds the demos it asks for and records their timesteps (False: it
    #: ignores ``demo_timesteps`` and records 0)
    learns_from_demos: ClassVar[bool] = True
    #: needs demonstrations (offline loss): ``demo_timesteps`` must be > 0
    needs_demos: ClassVar[bool] = True
    #: interacts with the target env: it has an env-step budget and counts env steps
    uses_env: ClassVar[bool] = False

    def __init__(self, settings: Mapping[str, Any] | None = None) -> None:
        self.settings = self.settings_model(**dict(settings or {}))

    def resolved_budget(self, budget: Budget, task: str = DEFAULT_TASK) -> dict[str, int | None]:
        """The budget :meth:`fit` gives each ensemble member, the optimiser's defaults filled in: ``iterations`` (at
        most: an optimiser may stop earlier) and ``env_steps`` (None: the optimiser steps no env)."""
        return {"iterations": budget.iterations, "env_steps": budget.env_steps if self.uses_env else None}

    @classmethod
    def pair_reason(cls, adapter_cls: type[Adapter]) -> str | None:
        """Why this optimiser does not apply to ``adapter_cls`` (None: it applies)."""
        return None

    @classmethod
    def demo_timesteps_used(cls, requested: int) -> int:
        """The demo timesteps a trial builds and records for this optimiser."""
        return requested if cls.learns_from_demos else 0

    @classmethod
    def budget_reason(cls, demo_timesteps: int, env_steps: int | None) -> str | None:
        """Why a trial's budget leaves this optimiser nothing to learn from (None: it has enough).
        ``env_steps`` None: the optimiser's default."""
        if cls.needs_demos and demo_timesteps == 0:
            return f"demo_timesteps must be > 0 for {cls.name} (it learns from demos)"
        return None

    @abstractmethod
    def fit(self, adapter: Adapter, context: FitContext, budget: Budget) -> FitResult: ...


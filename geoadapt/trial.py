"""One adaptation trial: bases -> demos -> fit -> evaluation, with no Ray and no MLflow.

``run_trial(config)`` is what ``geoadapt adapt`` and every sweep trial call. What a trial does with a target class
and an optimiser it asks them (their traits, declared in their own files; the registries
:data:`geoadapt.adapters.ADAPTERS` and :data:`geoadapt.optim.OPTIMISERS` are the only lists of names):

* members (``Adapter.members``): a single-base class uses the paper's ensemble: one adapter is fitted per base
  policy (same seed, same budget each; online optimisers split the env-step budget evenly) and the lowest-loss
  one is kept (``info["chosen_base"]``). Switching classes are fitted once over all bases, a class with no base
  once with none.
* the class's own fields (``Adapter.fields_model``): ``epsilon``, ``alpha``, ``prior`` and ``demo_noise`` apply to
  the classes whose model declares them and take its defaults when None (:meth:`TrialConfig.resolved`). The
  switching classes learn from demos with DART noise in the demonstrator (``demo_noise`` 0.5 for them, 0 for
  every other class: :mod:`geoadapt.demos`). A class's prior (obs_align's rigid motion,
  ``info["member_priors"]``) is fitted from the demos before the optimiser runs.
* demos (``Optimiser.learns_from_demos``): an optimiser that learns from env steps alone gets none and records 0.

Evaluation: ``evaluator(actor, goal, episodes=eval_episodes, task=task)`` with the adapter's deterministic mode
(:mod:`geoadapt.adapters.base`), the same for every class. A diverged fit is not evaluated: it reports every
evaluation metric (:data:`EVAL_METRICS`) as NaN.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pydantic
import torch
from PIL import Image

from geoadapt.adapters import ADAPTERS, Adapter, ClassFields, build_adapter
from geoadapt.artifacts import DATASET_FILE, MODEL_FILE, demo_dataset, model_description
from geoadapt.cache import ArtifactCache, cached_demos
from geoadapt.demos import Demos, fold_demos, split_demos
from geoadapt.evaluation import evaluate
from geoadapt.files import atomic_open
from geoadapt.losses import Objective, default_objective, demo_batch
from geoadapt.optim import OPTIMISERS
from geoadapt.optim.base import Budget, FitContext, FitResult, Optimiser
from geoadapt.policies.store import load_store
from geoadapt.results import TrialResult
from geoadapt.rollout import RolloutSource
from geoadapt.tasks import DEFAULT_TASK, Task, TaskError, get_task

#: The trial's flat fields that belong to a target class (``Adapter.fields_model``): each applies to the classes
#: whose fields model declares it.
CLASS_FIELDS = ("demo_noise", "epsilon", "alpha", "prior")
#: What an evaluation reports (:func:`geoadapt.evaluation.evaluate`); a diverged trial reports the same keys as
#: NaN, so that seed groups (which keep the keys every seed has) never lose one.
EVAL_METRICS = ("eval/success_rate", "eval/mean_return", "eval/switch_rate", "eval/mean_episode_length",
                "eval/episodes")

Report = Callable[[dict[str, float], int], None]
#: A trial's artifacts (:func:`write_artifacts`), which :mod:`geoadapt.loading` reads back.
ADAPTER_FILE, CONFIG_FILE = "adapter.npz", "config.json"


def target_classes() -> tuple[str, ...]:
    """The registered target classes' names (:data:`geoadapt.adapters.ADAPTERS`), in registry order."""
    return tuple(ADAPTERS)


def optimisers() -> tuple[str, ...]:
    """The registered optimisers' names (:data:`geoadapt.optim.OPTIMISERS`), in registry order."""
    return tuple(OPTIMISERS)


def _known(names: tuple[str, ...]) -> str:
    return ", ".join(names)


def _owners(field_name: str) -> str:
    """The registered classes that have ``field_name`` among their own fields, for a message."""
    owners = [n for n, c in ADAPTERS.items() if field_name in c.fields_model.model_fields]
    return " and ".join([", ".join(owners[:-1]), owners[-1]] if len(owners) > 1 else owners) or "no class"


def pair_reason(target_class: str, optimiser: str) -> str | None:
    """Why ``optimiser`` cannot train ``target_class`` (None when the pair applies)."""
    if target_class not in ADAPTERS:
        return f"unknown target class {target_class!r} (known: {_known(target_classes())})"
    if optimiser not in OPTIMISERS:
        return f"unknown optimiser {optimiser!r} (known: {_known(optimisers())})"
    return OPTIMISERS[optimiser].pair_reason(ADAPTERS[target_class])


class TrialConfig(pydantic.BaseModel, extra="forbid", frozen=True):
    """One trial. Every field is validated; an error names the field and the reason."""

    target_class: str
    """target policy class, a name in :data:`geoadapt.adapters.ADAPTERS`"""
    optimiser: str
    """optimiser, a name in :data:`geoadapt.optim.OPTIMISERS`"""
    task: str = DEFAULT_TASK
    """the task (:mod:`geoadapt.tasks`): a registered name (``cargoal``, ``sawyer_reach``) or ``module:Class``"""
    goal: tuple[float, ...] = ()
    """target goal (CarGoal: (x, y) in metres); empty: the task's default target"""
    demo_timesteps: int = 2000
    """expert demo timesteps (>= 0; ignored, recorded as 0, by an optimiser that learns from no demos)"""
    demo_episodes: int | None = None
    """expert demo episodes, whole ones (>= 1): the demos' size in episodes instead of ``demo_timesteps``, which it
    replaces (learning from one or two demonstrations)"""
    selection: Literal["train", "held_out", "cross_val"] = "train"
    """model selection: ``train`` keeps the ensemble member of lowest training loss; ``held_out`` fits on all but
    a quarter of the demo episodes (of the last quarter of the one episode there is) and on the rest chooses the
    member, and whether the optimiser's fit beats the class's prior alone (obs_align's rigid T), by held-out loss;
    ``cross_val`` makes the same two choices by the held-out loss summed over 4 folds of the episodes (each held
    out once; one fold per episode below 4; a single episode: ``held_out``'s one split). Either way the chosen
    member is then fitted again, the same way, on every demo"""
    seed: int = 0
    """seed of the demos, the adapter's init and the optimiser"""
    demo_noise: float | None = None
    """std of the demonstrator's DART action noise (:mod:`geoadapt.demos`; None: the class's default, 0.5 for the
    switching classes, 0 for every other class)"""
    epsilon: float | None = None
    """hysteresis of hard_switch, in [0, 1] (None: its default, 0)"""
    alpha: float | None = None
    """weight of the posterior term of the switching loss, in [0, 1] (switching classes; None: their default, 0.9)"""
    prior: Literal["identity", "rigid"] | None = None
    """obs_align's initialisation: ``rigid`` (default) fits the rigid motion of the plane that best explains the
    demos first (:mod:`geoadapt.adapters.rigid`), ``identity`` starts the optimiser from T = identity"""
    env_steps: int | None = None
    """env-step budget of an optimiser that steps the env (awr, ppo; None: the optimiser's default)"""
    iterations: int | None = None
    """optimiser iterations (None: the optimiser's default)"""
    optim: dict[str, float | int | str | bool] = {}
    """optimiser settings, validated by the optimiser's settings model"""
    env: dict[str, float | int] = {}
    """the task's parameters (``Task.params_model``; CarGoal: its physics, actuator, start distribution and time
    limit) for the demos, the training rollouts and the evaluation; absent keys keep the env's defaults"""
    eval_env: dict[str, float | int] = {}
    """parameters the evaluation alone changes, over ``env`` (generalisation to dynamics the demos never saw)"""
    eval_episodes: int = 100
    """evaluation episodes"""
    eval_every: int | None = None
    """also evaluate every N optimiser iterations during training (success over training, the paper's Fig. 3),
    reported as ``eval/success_rate`` and ``eval/switch_rate`` at that step; None: only at the end"""
    train_eval_episodes: int = 20
    """episodes of each evaluation during training"""
    base_policies: str | None = None
    """base-policy store directory (None: the shipped store)"""

    @pydantic.field_validator("target_class")
    @classmethod
    def _known_class(cls, v: str) -> str:
        if v not in ADAPTERS:
            raise ValueError(f"unknown target class {v!r} (known: {_known(target_classes())})")
        return v

    @pydantic.field_validator("optimiser")
    @classmethod
    def _known_optimiser(cls, v: str) -> str:
        if v not in OPTIMISERS:
            raise ValueError(f"unknown optimiser {v!r} (known: {_known(optimisers())})")
        return v

    @pydantic.model_validator(mode="before")
    @classmethod
    def _default_goal(cls, data: Any) -> Any:
        """An absent or empty goal is the task's default target (an unknown task is the task field's error)."""
        if isinstance(data, dict) and not data.get("goal"):
            try:
                data = {**data, "goal": get_task(data.get("task", DEFAULT_TASK), require=False).target_goal}
            except TaskError:
                pass
        return data

    @pydantic.field_validator("task")
    @classmethod
    def _known_task(cls, v: str) -> str:
        try:
            get_task(v)
        except TaskError as exc:
            raise ValueError(str(exc)) from None
        return v

    @pydantic.field_validator("goal")
    @classmethod
    def _task_goal(cls, v: tuple[float, ...], info: pydantic.ValidationInfo) -> tuple[float, ...]:
        if "task" not in info.data:
            return v  # the task is invalid: its own error says so
        return get_task(info.data["task"]).check_goal(v)

    @pydantic.field_validator("env", "eval_env")
    @classmethod
    def _task_params(cls, v: dict[str, Any], info: pydantic.ValidationInfo) -> dict[str, Any]:
        if "task" in info.data:
            get_task(info.data["task"]).env_kwargs(v, label=info.field_name)  # ValueError naming the parameter
        return v

    @pydantic.field_validator("demo_timesteps")
    @classmethod
    def _demos(cls, v: int) -> int:
        if v < 0:
            raise ValueError(f"demo_timesteps must be >= 0, got {v}")
        return v

    @pydantic.field_validator("demo_episodes")
    @classmethod
    def _episodes(cls, v: int | None) -> int | None:
        if v is not None and v < 1:
            raise ValueError(f"demo_episodes must be >= 1, got {v}")
        return v

    @pydantic.field_validator("demo_noise")
    @classmethod
    def _noise(cls, v: float | None) -> float | None:
        if v is not None and not (v >= 0.0 and math.isfinite(v)):
            raise ValueError(f"demo_noise must be a finite std >= 0, got {v}")
        return v

    @pydantic.field_validator("epsilon", "alpha")
    @classmethod
    def _unit(cls, v: float | None, info: pydantic.ValidationInfo) -> float | None:
        if v is not None and not (0.0 <= v <= 1.0):
            raise ValueError(f"{info.field_name} must be in [0, 1], got {v}")
        return v

    @pydantic.field_validator("env_steps")
    @classmethod
    def _env_steps(cls, v: int | None) -> int | None:
        if v is not None and v < 0:
            raise ValueError(f"env_steps must be >= 0, got {v}")
        return v

    @pydantic.field_validator("iterations", "eval_episodes", "eval_every", "train_eval_episodes")
    @classmethod
    def _positive(cls, v: int | None, info: pydantic.ValidationInfo) -> int | None:
        if v is not None and v < 1:
            raise ValueError(f"{info.field_name} must be >= 1, got {v}")
        return v

    @pydantic.model_validator(mode="after")
    def _consistent(self) -> TrialConfig:
        own = self.adapter_class.fields_model.model_fields
        for name in CLASS_FIELDS:
            if getattr(self, name) is not None and name not in own:
                raise ValueError(f"{name} applies to {_owners(name)} only, not {self.target_class}")
        try:
            self.class_fields()
        except pydantic.ValidationError as exc:
            err = exc.errors()[0]
            raise ValueError(f"{'.'.join(str(p) for p in err['loc'])}: {err['msg']} ({self.target_class})") from None
        reason = pair_reason(self.target_class, self.optimiser)
        if reason is not None:
            raise ValueError(f"target_class {self.target_class} with optimiser {self.optimiser} does not apply: "
                             f"{reason}")
        if self.demo_episodes is not None and "demo_timesteps" in self.model_fields_set:
            raise ValueError("give demo_episodes or demo_timesteps, not both")
        demos = self.demo_timesteps if self.demo_episodes is None else self.demo_episodes
        reason = self.optimiser_class.budget_reason(demos, self.env_steps)
        if reason is not None:
            raise ValueError(reason)
        try:
            self.optimiser_class.settings_model(**self.optim)
        except pydantic.ValidationError as exc:
            err = exc.errors()[0]
            where = ".".join(str(p) for p in err["loc"])
            known = ", ".join(self.optimiser_class.settings_model.model_fields)
            msg = f"unknown setting of {self.optimiser} (known: {known})" if err["type"] == "extra_forbidden" else \
                err["msg"]
            raise ValueError(f"optim.{where}: {msg}") from None
        return self

    # -- what the trial uses, from the class's and the optimiser's own declarations ---------------------------
    @property
    def adapter_class(self) -> type[Adapter]:
        return ADAPTERS[self.target_class]

    @property
    def optimiser_class(self) -> type[Optimiser]:
        return OPTIMISERS[self.optimiser]

    @property
    def task_spec(self) -> Task:
        """The task object (:func:`geoadapt.tasks.get_task`)."""
        return get_task(self.task)

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """The task env's keyword arguments of the demos and the training rollouts (``env``)."""
        return self.task_spec.env_kwargs(self.env)

    @property
    def eval_kwargs(self) -> dict[str, Any]:
        """The evaluation env's: ``env`` with ``eval_env`` over it."""
        return self.task_spec.env_kwargs({**self.env, **self.eval_env}, label="eval_env")

    @property
    def store(self) -> str | Path | None:
        """The base-policy store: ``base_policies``, else the task's shipped one."""
        return self.base_policies or self.task_spec.store_path()

    def class_fields(self) -> ClassFields:
        """The target class's own fields: the flat fields it declares, its defaults where they are None."""
        own = self.adapter_class.fields_model
        given = {n: getattr(self, n) for n in CLASS_FIELDS if n in own.model_fields and getattr(self, n) is not None}
        return own(**given)

    @property
    def demo_steps(self) -> int:
        """The demo timesteps the trial asks for (0 for an optimiser that learns from no demos; with
        ``demo_episodes``, the episodes' timesteps are known once they are built: ``len(demos)``)."""
        if self.demo_episodes is not None:
            return 0 if self.optimiser_class.demo_timesteps_used(1) == 0 else -1
        return self.optimiser_class.demo_timesteps_used(self.demo_timesteps)

    @property
    def uses_demos(self) -> bool:
        return self.demo_steps != 0

    @property
    def effective_demo_noise(self) -> float:
        """The demonstrator's noise std the demos are built with (0 when there are no demos)."""
        return float(self.class_fields().demo_noise) if self.uses_demos else 0.0

    def resolved(self) -> dict[str, Any]:
        """The config as JSON values with what was used filled in (what a sweep records as MLflow params): the
        class's own fields with its defaults where they were None. A field the class does not have stays None,
        and so does ``demo_noise`` when there are no demos (the optimiser learns from none, or demo_timesteps 0)."""
        out = self.model_dump(mode="json")
        used = self.class_fields().model_dump(mode="json")
        for name in CLASS_FIELDS:
            if name in used and not (name == "demo_noise" and not self.uses_demos):
                out[name] = used[name]
        if self.demo_episodes is not None:  # the episodes' timesteps are the run's data/demo_timesteps
            out["demo_timesteps"] = None
        return out

    def defaulted(self) -> list[str]:
        """The fields :meth:`resolved` filled in from the class's defaults (None in this config)."""
        filled = self.resolved()
        return [n for n in CLASS_FIELDS if getattr(self, n) is None and filled[n] is not None]


@dataclass
class Member:
    """One fitted ensemble member: its base index (None: over all bases or none), label, adapter and fit."""

    index: int | None
    label: str
    adapter: Adapter
    fit: FitResult


@dataclass
class Ensemble:
    """Every member's fit, reduced to what the metrics and info report; ``best`` is the lowest-loss member."""

    best: Member
    objective: Objective
    member_losses: dict[str, float]
    member_priors: dict[str, dict[str, float]]
    env_steps: int
    iterations: int
    any_diverged: bool
    member_kept: dict[str, str] = field(default_factory=dict)  # held-out selection: "fit" or "prior" per member


def trial_demos(config: TrialConfig, cache: ArtifactCache | None = None) -> Demos | None:
    """The trial's demos (None when it uses none). Demo sets are content-addressed and built once per (goal,
    size, seed, noise) for every trial and sweep, in ``cache`` (None: the default cache directory)."""
    if not config.uses_demos:
        return None
    size = {"episodes": config.demo_episodes} if config.demo_episodes is not None else {"timesteps": config.demo_steps}
    return cached_demos(config.goal, seed=config.seed, cache=cache, noise=config.effective_demo_noise,
                        task=config.task, **size, **config.env_kwargs)


def fit_ensemble(config: TrialConfig, entries: list[Any], demos: Demos | None, report: Report | None,
                 current: list[Adapter], rollouts: RolloutSource | None = None) -> Ensemble:
    """Fit every member (``Adapter.members``) with the same seed and budget, and keep the lowest-loss one.
    ``current`` holds the adapter being fitted, for evaluations during training; ``rollouts``: where online
    optimisers take their training rollouts (None: a local vector env).

    With held-out selection the members are fitted on all but the held-out demos, chosen (and each one's fit or
    prior kept) by held-out loss; the chosen member is then fitted again, the same way, on every demo: the held-out
    episodes choose the model, and all the data fits it."""
    policies = [e.policy for e in entries]
    members = config.adapter_class.members(len(policies))
    opt_cls = config.optimiser_class
    env_budget = config.env_steps
    if env_budget is not None and opt_cls.uses_env and len(members) > 1:
        env_budget = env_budget // len(members)
    fitter = _MemberFitter(config, policies, opt_cls(config.optim), report, current, rollouts, env_budget)
    if config.selection == "cross_val" and demos is not None:
        return _cross_validated(config, entries, members, demos, fitter)
    fit_demos, held = split_demos(demos) if config.selection == "held_out" and demos is not None else (demos, None)
    best: Member | None = None
    losses: dict[str, float] = {}
    priors: dict[str, dict[str, float]] = {}
    kept: dict[str, str] = {}
    any_diverged = False
    for index in members:
        label = _member_label(entries, index, config)
        member, prior, kept_as = fitter.fit(index, label, fit_demos, held)
        if prior is not None:
            priors[label] = prior
        if kept_as is not None:
            kept[label] = kept_as
        any_diverged |= member.fit.diverged
        losses[label] = member.fit.selection_loss
        if best is None or member.fit.selection_loss < best.fit.selection_loss:
            best = member
    assert best is not None
    if held is not None and not best.fit.diverged:
        chosen = best
        best, _, _ = fitter.fit(chosen.index, chosen.label, demos, None, prior_only=kept.get(chosen.label) == "prior")
        any_diverged |= best.fit.diverged
    return Ensemble(best, fitter.objective, losses, priors, fitter.env_steps, fitter.iterations, any_diverged, kept)


def _member_label(entries: list[Any], index: int | None, config: TrialConfig) -> str:
    """A member's name: its base's, or the class's for a member over all bases or none."""
    return entries[index].name if index is not None else config.target_class


def _cross_validated(config: TrialConfig, entries: list[Any], members: Sequence[int | None], demos: Demos,
                     fitter: _MemberFitter) -> Ensemble:
    """Cross-validated selection (``TrialConfig.selection``): each member is fitted on every fold's fit part; its
    fit and its prior are scored on the fold's held-out part, the losses weighted by held-out rows and summed over
    the folds; the member of the lowest sum (fit or prior, whichever is lower; the prior on a tie) is fitted again
    on every demo."""
    folds = fold_demos(demos)
    losses: dict[str, float] = {}
    kept: dict[str, str] = {}
    any_diverged = False
    for index in members:
        label = _member_label(entries, index, config)
        fitted_sum = prior_sum = 0.0
        has_prior = True
        for fit_part, held in folds:
            fitted, prior, diverged = fitter.held_out_losses(index, label, fit_part, held)
            any_diverged |= diverged
            fitted_sum += fitted * len(held)
            has_prior = has_prior and prior is not None
            prior_sum += (prior if prior is not None else math.inf) * len(held)
        fitted_sum = fitted_sum if math.isfinite(fitted_sum) else math.inf
        kept[label] = "prior" if has_prior and prior_sum <= fitted_sum else "fit"
        losses[label] = min(fitted_sum, prior_sum) / len(demos)
    chosen = min(members, key=lambda i: losses[_member_label(entries, i, config)])
    label = _member_label(entries, chosen, config)
    best, prior, _ = fitter.fit(chosen, label, demos, None, prior_only=kept[label] == "prior")
    priors = {label: prior} if prior is not None else {}
    return Ensemble(best, fitter.objective, losses, priors, fitter.env_steps, fitter.iterations,
                    any_diverged or best.fit.diverged, kept)


class _MemberFitter:
    """Fits one ensemble member at a time (:func:`fit_ensemble`), counting env steps and iterations across them."""

    def __init__(self, config: TrialConfig, policies: list[Any], optimiser: Optimiser, report: Report | None,
                 current: list[Adapter], rollouts: RolloutSource | None, env_budget: int | None) -> None:
        self.config, self.policies, self.optimiser, self.report = config, policies, optimiser, report
        self.current, self.rollouts, self.env_budget = current, rollouts, env_budget
        self.fields = config.class_fields()
        self.env_steps = self.iterations = 0
        self.objective: Objective | None = None

    def fit(self, index: int | None, label: str, demos: Demos | None, held: Demos | None,
            prior_only: bool = False) -> tuple[Member, dict[str, float] | None, str | None]:
        """The member over base ``index`` fitted on ``demos`` (its prior, then the optimiser; the prior alone when
        ``prior_only``), with its held-out choice when ``held`` is given: (member, its prior, "fit"/"prior"/None)."""
        member, prior, at_prior = self._fit(index, label, demos, prior_only, keep_prior=held is not None)
        if prior_only and prior is not None:
            return member, prior, "prior"
        kept = None
        if held is not None and not member.fit.diverged:
            fit, kept = held_out_choice(member.adapter, self.objective, held, member.fit, at_prior)
            member = replace(member, fit=fit)
        return member, prior, kept

    def held_out_losses(self, index: int | None, label: str, demos: Demos, held: Demos
                        ) -> tuple[float, float | None, bool]:
        """The member over base ``index`` fitted on ``demos`` as :meth:`fit` fits it, scored on ``held``: (its
        loss as fitted, its prior's loss or None, whether the fit diverged)."""
        member, _, at_prior = self._fit(index, label, demos, False, keep_prior=True)
        if member.fit.diverged:
            return math.inf, None, True
        fitted, prior = held_out_scores(member.adapter, self.objective, held, at_prior)
        return fitted, prior, False

    def _fit(self, index: int | None, label: str, demos: Demos | None, prior_only: bool, keep_prior: bool
             ) -> tuple[Member, dict[str, float] | None, torch.Tensor | None]:
        """(member, its prior, the parameters at the prior when ``keep_prior`` and the class has one)."""
        config = self.config
        adapter = build_adapter(config.target_class, self.policies, index, seed=config.seed, fields=self.fields)
        adapter.set_action_box(*config.task_spec.action_bounds)
        self.current[:] = [adapter]
        # the switching loss's weight, where the class has one (DEFAULT_ALPHA otherwise, unused by its loss)
        objective = self.objective = default_objective(adapter, getattr(self.fields, "alpha", None))
        batch, prior = _prepare(adapter, objective, demos, config)
        if prior_only and prior is not None:
            with torch.no_grad():
                loss = float(objective(adapter, batch))
            return Member(index, label, adapter, FitResult(loss=loss, iterations=0, env_steps=0)), prior, None
        at_prior = adapter.get_flat().clone() if prior is not None and keep_prior else None
        budget = Budget(demo_timesteps=len(demos) if demos is not None else 0, env_steps=self.env_budget,
                        iterations=config.iterations)
        context = FitContext(goal=config.goal, demos=demos, batch=batch, objective=objective, seed=config.seed,
                             report=self.report, step_offset=self.iterations, report_every=config.eval_every or 50,
                             prior_fitted=prior is not None, rollouts=self.rollouts, task=config.task,
                             env=config.env_kwargs)
        fit = self.optimiser.fit(adapter, context, budget)
        self.env_steps += fit.env_steps
        self.iterations += fit.iterations
        return Member(index, label, adapter, fit), prior, at_prior


def held_out_choice(adapter: Adapter, objective: Objective, held: Demos, fit: FitResult,
                    at_prior: torch.Tensor | None) -> tuple[FitResult, str]:
    """The member's held-out loss as its selection criterion, and whether the optimiser's fit (``"fit"``) or the
    class's prior alone (``"prior"``, the parameters ``at_prior``) is kept: the lower held-out loss, the prior on a
    tie (the simpler model)."""
    fitted_loss, prior_loss = held_out_scores(adapter, objective, held, at_prior)
    if prior_loss is not None and (prior_loss <= fitted_loss or not math.isfinite(fitted_loss)):
        adapter.set_flat(at_prior)
        return replace(fit, selection=prior_loss), "prior"
    return replace(fit, selection=fitted_loss), "fit"


def held_out_scores(adapter: Adapter, objective: Objective, held: Demos, at_prior: torch.Tensor | None
                    ) -> tuple[float, float | None]:
    """``(loss of the adapter as fitted, loss at the parameters at_prior or None)`` on the held-out demos; the
    adapter is left as fitted."""
    batch = demo_batch(held, adapter)
    with torch.no_grad():
        fitted_loss = float(objective(adapter, batch))
        if at_prior is None:
            return fitted_loss, None
        fitted = adapter.get_flat().clone()
        adapter.set_flat(at_prior)
        prior_loss = float(objective(adapter, batch))
        adapter.set_flat(fitted)
    return fitted_loss, prior_loss


def _prepare(adapter: Adapter, objective: Objective, demos: Demos | None, config: TrialConfig) -> tuple[Any, Any]:
    """The member's demo batch, and its class's prior fitted from the demos before the optimiser (None: no prior,
    or no demos), from the task's declared geometry."""
    if demos is None:
        return None, None
    adapter.observe_demos(torch.as_tensor(demos.obs))
    batch = demo_batch(demos, adapter)
    generator = torch.Generator().manual_seed(int(config.seed))
    return batch, adapter.fit_prior(objective, batch, generator, config.task_spec.geometry)


def evaluate_best(best: Member, config: TrialConfig, evaluator: Callable[..., dict]) -> dict[str, float]:
    """The kept member's evaluation scores; NaN for every evaluation metric when its fit diverged."""
    adapter = best.adapter
    if best.fit.diverged or not all(torch.isfinite(p).all() for p in adapter.parameters()):
        return dict.fromkeys(EVAL_METRICS, math.nan)
    adapter.eval()
    scores = evaluator(adapter, config.goal, episodes=config.eval_episodes, task=config.task, **config.eval_kwargs)
    return {k: float(v) for k, v in scores.items() if isinstance(v, int | float)}


def trial_info(config: TrialConfig, ensemble: Ensemble) -> dict[str, Any]:
    """What the trial chose and used, beside its metrics."""
    best, used = ensemble.best, config.resolved()
    return {
        "chosen_base": best.label if best.index is not None else None,
        "chosen_base_index": best.index,
        "member_losses": ensemble.member_losses,
        **({"member_priors": ensemble.member_priors} if ensemble.member_priors else {}),
        **({"member_kept": ensemble.member_kept} if ensemble.member_kept else {}),
        "n_trainable_params": best.adapter.num_params,
        "diverged": bool(best.fit.diverged),
        "any_member_diverged": bool(ensemble.any_diverged),
        "objective": ensemble.objective.kind,
        "alpha": ensemble.objective.alpha if ensemble.objective.kind == "switch" else None,
        "epsilon": used["epsilon"],
        "demo_noise": config.effective_demo_noise,
    }


def run_trial(
    config: TrialConfig | dict,
    *,
    bases: list[Any] | None = None,
    report: Report | None = None,
    evaluator: Callable[..., dict] | None = None,
    artifacts_dir: str | Path | None = None,
    cache_dir: str | Path | None = None,
) -> TrialResult:
    """Run one trial (module docstring). ``cache_dir``: the artifact cache of its demo sets (None:
    ``$GEOADAPT_CACHE_DIR`` or ``~/.cache/geoadapt``); ``bases``: pre-loaded store entries (``BasePolicy``); ``report``:
    called with every iteration's metrics and a step counting iterations across ensemble members (a
    :class:`geoadapt.metrics.MetricsSink` is one); ``evaluator``: replaces :func:`geoadapt.evaluation.evaluate`
    (called as ``evaluator(actor, goal, episodes=N, task=T)``), and an evaluator that also serves training rollouts
    carries them as ``evaluator.rollouts`` (a :class:`geoadapt.rollout.RolloutSource`, e.g. the sweep's
    rollout-worker pool), which AWR and PPO then use."""
    start = time.perf_counter()
    if not isinstance(config, TrialConfig):
        config = TrialConfig.model_validate(config)
    entries = bases if bases is not None else load_store(config.store)
    demos = trial_demos(config, ArtifactCache(cache_dir) if cache_dir is not None else None)
    evaluator = evaluator or evaluate
    current: list[Adapter] = []  # the adapter being fitted, for evaluations during training
    if config.eval_every is not None:
        report = _evaluating_report(report, current, config, evaluator)
    fit_start = time.perf_counter()
    ensemble = fit_ensemble(config, entries, demos, report, current, rollouts=getattr(evaluator, "rollouts", None))
    fit_s = time.perf_counter() - fit_start
    metrics = evaluate_best(ensemble.best, config, evaluator)
    metrics.update({
        "data/demo_timesteps": float(len(demos) if demos is not None else 0),
        **({"data/demo_episodes": float(demos.num_episodes)} if config.demo_episodes is not None and demos else {}),
        "data/env_steps": float(ensemble.env_steps),
        "train/loss": float(ensemble.best.fit.loss),
        "train/iterations": float(ensemble.iterations),
        "time/fit_s": fit_s,
        "time/wall_s": time.perf_counter() - start,
    })
    adapter = ensemble.best.adapter
    result = TrialResult(metrics=metrics, info=trial_info(config, ensemble), adapter_state=adapter.adapter_state())
    if artifacts_dir is not None:
        write_artifacts(Path(artifacts_dir), config, result, adapter, demos)
    return result


def _evaluating_report(report: Report | None, current: list[Adapter], config: TrialConfig,
                       evaluator: Callable[..., dict]) -> Report:
    """Wrap ``report`` so that every ``eval_every`` iterations the adapter being fitted is evaluated too."""

    def wrapped(metrics: dict[str, float], step: int) -> None:
        if step % int(config.eval_every) == 0 and current:
            adapter = current[0]
            if all(torch.isfinite(p).all() for p in adapter.parameters()):
                was_training = adapter.training
                adapter.eval()
                scores = evaluator(adapter, config.goal, episodes=config.train_eval_episodes, task=config.task,
                                   **config.eval_kwargs)
                adapter.train(was_training)
                metrics = {**metrics, "eval/success_rate": float(scores["eval/success_rate"]),
                           "eval/switch_rate": float(scores["eval/switch_rate"])}
        if report is not None:
            report(metrics, step)

    return wrapped


def render_episode(actor: Any, goal: tuple[float, ...], seed: int = 10_000, max_frames: int = 400,
                   task: str | Task = DEFAULT_TASK, **env_kwargs: Any) -> list:
    """One deterministic evaluation episode (the first evaluation car's start) as RGB frames (none: the task does
    not render)."""
    env = get_task(task).make_render_env(goal, **env_kwargs)
    if env is None:
        return []
    obs, _ = env.reset(seed=seed)
    if hasattr(actor, "reset"):
        actor.reset(np.ones(1, dtype=bool))
    frames = [env.render()]
    with torch.no_grad():
        for _ in range(max_frames):
            action = actor.act(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))[0].numpy()
            obs, _, terminated, truncated, _ = env.step(action)
            frames.append(env.render())
            if terminated or truncated:
                break
    env.close()
    return frames


def write_artifacts(directory: Path, config: TrialConfig, result: TrialResult, adapter: Any,
                    demos: Demos | None = None) -> None:
    """adapter.npz (the adapter's own state), config.json (config, metrics, info), model.json (what a model of the
    adapter needs beyond those two: :mod:`geoadapt.artifacts`), dataset.json (the demos described), episode.gif and
    trajectory.json (the (x, y) path of that same first evaluation episode), each written atomically. All plain
    files: the tracking layer assembles the MLflow model from them (:mod:`geoadapt.mlflow`)."""
    directory.mkdir(parents=True, exist_ok=True)
    with atomic_open(directory / ADAPTER_FILE, "wb") as f:
        np.savez(f, **result.adapter_state)
    doc = {"config": config.model_dump(mode="json"), "metrics": result.metrics, "info": result.info}
    with atomic_open(directory / CONFIG_FILE) as f:
        json.dump(doc, f, indent=2, default=str)
    task = config.task_spec
    model = model_description(task, str(Path(config.store).resolve()),
                              {"task": config.task, "target_class": config.target_class,
                               "optimiser": config.optimiser, "seed": config.seed, "goal": list(config.goal)})
    with atomic_open(directory / MODEL_FILE) as f:
        json.dump(model, f, indent=2)
    if demos is not None:
        source = {"generator": "geoadapt.demos.generate_demos", "task": config.task, "goal": list(config.goal),
                  "seed": demos.seed, "noise": demos.noise, "episodes": demos.num_episodes, "timesteps": len(demos),
                  "expert": task.expert_id(config.env_kwargs), **{f"env.{k}": v for k, v in config.env_kwargs.items()}}
        with atomic_open(directory / DATASET_FILE) as f:
            json.dump(demo_dataset(demos.obs, demos.actions, source, name="demos"), f)
    path = evaluate(adapter, config.goal, episodes=1, record_trajectory=True, task=config.task,
                    **config.eval_kwargs)["trajectory"]
    with atomic_open(directory / "trajectory.json") as f:
        json.dump(path, f)
    frames = render_episode(adapter, config.goal, task=config.task, **config.eval_kwargs)
    if not frames:
        return
    images = [Image.fromarray(np.asarray(fr)) for fr in frames[::2]]
    with atomic_open(directory / "episode.gif", "wb") as f:
        images[0].save(f, format="GIF", save_all=True, append_images=images[1:], duration=80, loop=0)

"""Ensemble members: one adapter fitted per base policy (or one over all bases or none), with its prior first.

A single-base class uses the paper's ensemble: one adapter is fitted per base policy (same seed, same budget each;
online optimisers split the env-step budget evenly); which one is kept, the selection decides
(:mod:`geoadapt.trial.selection`). A class's prior (obs_align's rigid motion, ``info["member_priors"]``) is fitted
from the demos before the optimiser runs; a prior from states gets the member's state evidence
(:mod:`geoadapt.evidence`), built once per base and demo set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import torch

from geoadapt.adapters import Adapter, build_adapter
from geoadapt.cache import ArtifactCache, cached_demos
from geoadapt.demo_sources import load_demo_source
from geoadapt.demos import Demos
from geoadapt.errors import UsageError
from geoadapt.evidence import Reference, StateEvidence, demo_ends, reference_episodes
from geoadapt.losses import ImitationLoss, default_objective, demo_batch
from geoadapt.optim.base import Budget, FitContext, FitResult, Optimiser, Report
from geoadapt.rollout import RolloutSource
from geoadapt.trial.config import TrialConfig


@dataclass
class Member:
    """One fitted ensemble member: its base index (None: over all bases or none), label, adapter and fit."""

    index: int | None
    label: str
    adapter: Adapter
    fit: FitResult
    identity: torch.Tensor | None = None
    """the class's own identity parameters (the adapter as built, before any prior), where the selection needs them"""


@dataclass
class Ensemble:
    """Every member's fit, reduced to what the metrics and info report; ``best`` is the lowest-loss member."""

    best: Member
    objective: ImitationLoss
    member_losses: dict[str, float]
    member_priors: dict[str, dict[str, float]]
    env_steps: int
    iterations: int
    any_diverged: bool
    member_kept: dict[str, str] = field(default_factory=dict)  # held-out selection: "fit" or "prior" per member
    member_evidence: dict[str, dict[str, float]] = field(default_factory=dict)  # state selection, per member


def trial_demos(config: TrialConfig, cache: ArtifactCache | None = None) -> Demos | None:
    """The trial's demos (None when it uses none). The task's expert's are content-addressed and built once per
    (goal, size, seed, noise) for every trial and sweep, in ``cache`` (None: the default cache directory); a
    recording's (``demo_source``) are its first episodes or timesteps, read and checked against the task
    (:func:`geoadapt.demo_sources.load_demo_source`; ``clip_actions`` clips actions outside the box)."""
    if not config.uses_demos:
        return None
    size = {"episodes": config.demo_episodes} if config.demo_episodes is not None else {"timesteps": config.demo_steps}
    if config.demo_source is not None:
        return load_demo_source(config.demo_source, config.task, clip_actions=config.clip_actions, **size)
    return cached_demos(config.goal, seed=config.seed, cache=cache, noise=config.effective_demo_noise,
                        task=config.task, **size, **config.env_kwargs)


def scored_goal(config: TrialConfig, demos: Demos | None) -> tuple[TrialConfig, str | None]:
    """The trial's config with the goal its evaluation is scored at, and where that goal came from: the config's
    (``"given"``), else the goal the recording names (``"recording"``, the config's goal set to it), else none
    (None: the config's goal stays empty, and the trial reports no success). A trial on the task's expert demos
    always has its goal (the task's default target when none is given)."""
    if config.demo_source is None:
        return config, "given"
    if config.goal:
        return config, "given"
    if demos is not None and demos.goal is not None:
        return config.model_copy(update={"goal": tuple(demos.goal)}), "recording"
    if config.optimiser_class.uses_env:
        raise UsageError(f"optimiser {config.optimiser} trains in the env at the goal, and neither the trial nor "
                         f"the recording {config.demo_source} names one: give goal")
    return config, None


def member_label(entries: list[Any], index: int | None, config: TrialConfig) -> str:
    """A member's name: its base's, or the class's for a member over all bases or none."""
    return entries[index].name if index is not None else config.target_class


class MemberFitter:
    """Fits one ensemble member at a time (:func:`fit_ensemble`), counting env steps and iterations across them."""

    def __init__(self, config: TrialConfig, entries: list[Any], optimiser: Optimiser, report: Report | None,
                 current: list[Adapter], rollouts: RolloutSource | None, env_budget: int | None,
                 cache: ArtifactCache | None = None) -> None:
        self.config, self.entries, self.optimiser, self.report = config, entries, optimiser, report
        self.policies = [e.policy for e in entries]
        self.current, self.rollouts, self.env_budget, self.cache = current, rollouts, env_budget, cache
        self.fields = config.class_fields()
        self.env_steps = self.iterations = 0
        self.objective: ImitationLoss | None = None
        self._references: dict[int, Reference] = {}
        self._evidence: dict[tuple[int, int], StateEvidence] = {}

    @property
    def needs_evidence(self) -> bool:
        return self.config.uses_state_selection or getattr(self.fields, "prior", None) == "states"

    def evidence(self, index: int | None, demos: Demos) -> StateEvidence:
        """What ``demos``' states show against base ``index``'s own episodes (:mod:`geoadapt.evidence`); the
        reference episodes are simulated once per base (and cached), the evidence once per demo set."""
        base = 0 if index is None else index
        key = (base, id(demos))
        if key not in self._evidence:
            if base not in self._references:
                self._references[base] = reference_episodes(self.config.task_spec, self.entries[base], self.cache)
            task = self.config.task_spec
            self._evidence[key] = StateEvidence(demos.obs, demo_ends(demos), self._references[base],
                                                task.geometry.positions[0], task.geometry.length_scale)
        return self._evidence[key]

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

    def fit_keeping_start(self, index: int | None, label: str, demos: Demos
                          ) -> tuple[Member, dict[str, float] | None, torch.Tensor]:
        """The member over base ``index`` fitted on ``demos`` (its prior, then the optimiser, the class's identity
        kept as ``member.identity``): (member, its prior, the parameters the optimiser started from: the prior, or
        the class's identity where it has none)."""
        member, prior, start = self._fit(index, label, demos, False, keep_prior=True, keep_start=True)
        assert start is not None
        return member, prior, start

    def held_out_losses(self, index: int | None, label: str, demos: Demos, held: Demos
                        ) -> tuple[float, float | None, bool]:
        """The member over base ``index`` fitted on ``demos`` as :meth:`fit` fits it, scored on ``held``: (its
        loss as fitted, its prior's loss or None, whether the fit diverged)."""
        member, _, at_prior = self._fit(index, label, demos, False, keep_prior=True)
        if member.fit.diverged:
            return math.inf, None, True
        fitted, prior = held_out_scores(member.adapter, self.objective, held, at_prior)
        return fitted, prior, False

    def _fit(self, index: int | None, label: str, demos: Demos | None, prior_only: bool, keep_prior: bool,
             keep_start: bool = False) -> tuple[Member, dict[str, float] | None, torch.Tensor | None]:
        """(member, its prior, the parameters at the prior when ``keep_prior`` and the class has one; with
        ``keep_start``, the parameters the optimiser started from, prior or not)."""
        config = self.config
        adapter = build_adapter(config.target_class, self.policies, index, seed=config.seed, fields=self.fields,
                                task=config.task_spec)
        self.current[:] = [adapter]
        identity = adapter.get_flat().clone() if keep_start else None
        # the switching loss's weight, where the class has one (DEFAULT_ALPHA otherwise, unused by its loss)
        objective = self.objective = default_objective(adapter, getattr(self.fields, "alpha", None))
        evidence = self.evidence(index, demos) if demos is not None and self.needs_evidence else None
        batch, prior = _prepare(adapter, objective, demos, config, evidence)
        if prior_only and prior is not None:
            with torch.no_grad():
                loss = float(objective(adapter, batch))
            return Member(index, label, adapter, FitResult(loss=loss, iterations=0, env_steps=0)), prior, None
        at_prior = adapter.get_flat().clone() if (prior is not None and keep_prior) or keep_start else None
        budget = Budget(demo_timesteps=len(demos) if demos is not None else 0, env_steps=self.env_budget,
                        iterations=config.iterations)
        context = FitContext(goal=config.goal, demos=demos, batch=batch, objective=objective, seed=config.seed,
                             report=self.report, step_offset=self.iterations, report_every=config.eval_every or 50,
                             prior_fitted=prior is not None and adapter.refines_prior, rollouts=self.rollouts,
                             task=config.task,
                             env=config.env_kwargs)
        fit = self.optimiser.fit(adapter, context, budget)
        self.env_steps += fit.env_steps
        self.iterations += fit.iterations
        return Member(index, label, adapter, fit, identity), prior, at_prior


def _prepare(adapter: Adapter, objective: ImitationLoss, demos: Demos | None, config: TrialConfig,
             evidence: StateEvidence | None = None) -> tuple[Any, Any]:
    """The member's demo batch, and its class's prior fitted from the demos before the optimiser (None: no prior,
    or no demos), from the task's declared geometry and, for a prior from states, the state ``evidence``."""
    if demos is None:
        return None, None
    adapter.observe_demos(torch.as_tensor(demos.obs))
    batch = demo_batch(demos, adapter)
    generator = torch.Generator().manual_seed(int(config.seed))
    return batch, adapter.fit_prior(objective, batch, generator, config.task_spec.geometry, evidence=evidence)


def held_out_choice(adapter: Adapter, objective: ImitationLoss, held: Demos, fit: FitResult,
                    at_prior: torch.Tensor | None) -> tuple[FitResult, str]:
    """The member's held-out loss as its selection criterion, and whether the optimiser's fit (``"fit"``) or the
    class's prior alone (``"prior"``, the parameters ``at_prior``) is kept: the lower held-out loss, the prior on a
    tie (the simpler model)."""
    fitted_loss, prior_loss = held_out_scores(adapter, objective, held, at_prior)
    if prior_loss is not None and (prior_loss <= fitted_loss or not math.isfinite(fitted_loss)):
        adapter.set_flat(at_prior)
        return replace(fit, selection=prior_loss), "prior"
    return replace(fit, selection=fitted_loss), "fit"


def held_out_scores(adapter: Adapter, objective: ImitationLoss, held: Demos, at_prior: torch.Tensor | None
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

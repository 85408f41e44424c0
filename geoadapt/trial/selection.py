"""Which ensemble member a trial keeps, and whether a member keeps its optimiser's fit or its class's prior alone.

One object per mode (``TrialConfig.selection``), in :data:`SELECTIONS`:

* ``states`` (:class:`StateSelection`, the default): by what the demo's states show against each base's own
  episodes (:mod:`geoadapt.evidence`);
* ``train`` (:class:`TrainSelection`): the member of lowest training loss, its fit;
* ``held_out`` (:class:`HeldOutSelection`): fit on all but a quarter of the demo episodes, choose member and fit
  or prior by the loss on the rest, then fit the chosen member again on every demo;
* ``cross_val`` (:class:`CrossValSelection`): the same two choices by the held-out loss summed over 4 folds.

A trial without demos (an optimiser that learns from env steps alone) has nothing to hold out or to score states
on, and selects as ``train`` does; so does ``states`` for a class fitted once (over all bases, or none).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any, ClassVar

import torch

from geoadapt.adapters import Adapter
from geoadapt.cache import ArtifactCache
from geoadapt.demos import Demos, fold_demos, split_demos
from geoadapt.evidence import StateEvidence
from geoadapt.optim.base import Report
from geoadapt.rollout import RolloutSource
from geoadapt.trial.config import TrialConfig
from geoadapt.trial.members import Ensemble, Member, MemberFitter, member_label

#: State selection's tie: members whose evidence scores lie within this much (of the lowest, or absolutely when the
#: lowest is below 1) are equally good, and the lower training loss decides.
EVIDENCE_TIE = 0.05


class Selection:
    """A selection mode: :meth:`choose` fits the members with ``fitter`` and returns the ensemble it keeps."""

    name: ClassVar[str]

    def choose(self, config: TrialConfig, entries: list[Any], members: Sequence[int | None], demos: Demos | None,
               fitter: MemberFitter) -> Ensemble:
        raise NotImplementedError


def _fit_each(config: TrialConfig, entries: list[Any], members: Sequence[int | None], fitter: MemberFitter,
              demos: Demos | None, held: Demos | None) -> Ensemble:
    """Every member fitted on ``demos`` (chosen by its loss on ``held`` when given, else by its training loss), the
    lowest kept."""
    best: Member | None = None
    losses: dict[str, float] = {}
    priors: dict[str, dict[str, float]] = {}
    kept: dict[str, str] = {}
    any_diverged = False
    for index in members:
        label = member_label(entries, index, config)
        member, prior, kept_as = fitter.fit(index, label, demos, held)
        if prior is not None:
            priors[label] = prior
        if kept_as is not None:
            kept[label] = kept_as
        any_diverged |= member.fit.diverged
        losses[label] = member.fit.selection_loss
        if best is None or member.fit.selection_loss < best.fit.selection_loss:
            best = member
    assert best is not None
    return Ensemble(best, fitter.objective, losses, priors, fitter.env_steps, fitter.iterations, any_diverged, kept)


class TrainSelection(Selection):
    """The member of lowest training loss (the paper's ensemble rule), as fitted."""

    name = "train"

    def choose(self, config, entries, members, demos, fitter):
        return _fit_each(config, entries, members, fitter, demos, None)


class HeldOutSelection(Selection):
    """Members fitted on all but the held-out demos, chosen (and each one's fit or prior kept) by held-out loss; the
    chosen member is then fitted again, the same way, on every demo: the held-out episodes choose the model, and all
    the data fits it."""

    name = "held_out"

    def choose(self, config, entries, members, demos, fitter):
        fit_demos, held = split_demos(demos)
        ensemble = _fit_each(config, entries, members, fitter, fit_demos, held)
        chosen = ensemble.best
        if chosen.fit.diverged:
            return ensemble
        best, _, _ = fitter.fit(chosen.index, chosen.label, demos, None,
                                prior_only=ensemble.member_kept.get(chosen.label) == "prior")
        return replace(ensemble, best=best, env_steps=fitter.env_steps, iterations=fitter.iterations,
                       any_diverged=ensemble.any_diverged or best.fit.diverged)


class CrossValSelection(Selection):
    """Each member fitted on every fold's fit part; its fit and its prior scored on the fold's held-out part, the
    losses weighted by held-out rows and summed over the folds; the member of the lowest sum (fit or prior,
    whichever is lower; the prior on a tie) is fitted again on every demo."""

    name = "cross_val"

    def choose(self, config, entries, members, demos, fitter):
        folds = fold_demos(demos)
        losses: dict[str, float] = {}
        kept: dict[str, str] = {}
        any_diverged = False
        for index in members:
            label = member_label(entries, index, config)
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
        chosen = min(members, key=lambda i: losses[member_label(entries, i, config)])
        label = member_label(entries, chosen, config)
        best, prior, _ = fitter.fit(chosen, label, demos, None, prior_only=kept[label] == "prior")
        priors = {label: prior} if prior is not None else {}
        return Ensemble(best, fitter.objective, losses, priors, fitter.env_steps, fitter.iterations,
                        any_diverged or best.fit.diverged, kept)


class StateSelection(Selection):
    """Every member fitted on every demo; where its class has a prior, the prior alone is kept unless the fit's
    state evidence is better (the optimiser may not carry T away from what the states show); the member kept is the
    one of lowest evidence score, near-equal scores (:data:`EVIDENCE_TIE`) going to the lower training loss. A class
    that maps no observations keeps a base that already goes where the demo goes, as it is in nominal dynamics and
    through its prior (an actuator symmetry) under changed ones (:func:`evidence_choice`); where none is kept so,
    the states cannot see what its fits do, and the training loss chooses. Each member's evidence is in
    ``info["member_evidence"]``."""

    name = "states"

    def choose(self, config, entries, members, demos, fitter):
        scored: list[tuple[float, Member]] = []
        priors: dict[str, dict[str, float]] = {}
        kept: dict[str, str] = {}
        evidence: dict[str, dict[str, float]] = {}
        any_diverged = False
        for index in members:
            label = member_label(entries, index, config)
            member, prior, start = fitter.fit_keeping_start(index, label, demos)
            if prior is not None:
                priors[label] = prior
            any_diverged |= member.fit.diverged
            member, evidence[label], kept_as = evidence_choice(member, fitter.evidence(index, demos), start,
                                                               has_prior=prior is not None, nominal=not config.env)
            if kept_as is not None:
                kept[label] = kept_as
            scored.append((evidence[label]["score"], member))
        least = min(score for score, _ in scored)
        near = [m for score, m in scored if score <= least + EVIDENCE_TIE * max(abs(least), 1.0)]
        if all(m.adapter.observation_map() is None for _, m in scored):
            # a class that maps no observations keeps a member whose base already goes where the demo goes, as it is
            # or through its prior (_unmapped_choice); where none is kept so, its fits redirect the bases in ways the
            # states cannot see, and the training loss ranks them (as ``train`` does)
            near = [m for _, m in scored if kept.get(m.label) in ("base", "prior")] or [m for _, m in scored]
        best = min(near, key=lambda m: m.fit.selection_loss)
        losses = {m.label: m.fit.selection_loss for _, m in scored}
        return Ensemble(best, fitter.objective, losses, priors, fitter.env_steps, fitter.iterations, any_diverged,
                        kept, evidence)


#: A base "already goes where the demo goes" when the demo's goal lies within this many of the spreads of the base's
#: own goal estimates (:class:`geoadapt.evidence.StateEvidence`'s ``end``): about 1 on its own goal, hundreds else.
OWN_GOAL_END = 4.0


def goes_there(evidence: dict[str, float]) -> bool:
    """A member's base already goes where the demo goes: the demo's goal within :data:`OWN_GOAL_END` spreads of the
    base's own (its evidence, :meth:`geoadapt.evidence.StateEvidence.score_of`; never for unusable evidence)."""
    return evidence["end"] <= OWN_GOAL_END


def evidence_choice(member: Member, evidence: StateEvidence, start: torch.Tensor, has_prior: bool = True,
                    nominal: bool = False) -> tuple[Member, dict[str, float], str | None]:
    """The member with its prior alone or its fit, whichever the state evidence favours (the prior on a tie, and
    for a fit that diverged), its evidence, and "prior"/"fit"/"base".

    A class that maps no observations has the same state evidence fitted or not (:func:`_unmapped_choice`)."""
    adapter = member.adapter
    fitted = evidence.score_of(*(adapter.observation_map() or (None, None)))
    if member.fit.diverged or not math.isfinite(fitted["score"]):
        fitted = {**fitted, "score": math.inf}
    if adapter.observation_map() is None:
        return _unmapped_choice(member, fitted, start, has_prior, nominal)
    if not has_prior:
        return member, fitted, None
    at_prior = start
    fit_flat = adapter.get_flat().clone()
    adapter.set_flat(at_prior)
    prior = evidence.score_of(*(adapter.observation_map() or (None, None)))
    if prior["score"] <= fitted["score"]:
        return replace(member, fit=replace(member.fit, diverged=False)), {**prior, "fit_score": fitted["score"]}, \
            "prior"
    adapter.set_flat(fit_flat)
    return member, {**fitted, "prior_score": prior["score"]}, "fit"


def _unmapped_choice(member: Member, fitted: dict[str, float], start: torch.Tensor, has_prior: bool,
                     nominal: bool) -> tuple[Member, dict[str, float], str | None]:
    """:func:`evidence_choice` for a class that maps no observations (action alignment, re-alignment, the residual):
    its fit is kept unless the base alone already goes where the demo goes (:func:`goes_there`). Then, in the
    dynamics the base was trained in (``nominal``: the trial changes no env parameter), the base as it is ("base",
    the class's identity ``member.identity``, else ``start``); under changed dynamics the class's prior alone
    ("prior", ``start``), the actuator symmetry the demo's actions show (action alignment's), where it has one.

    Its imitation loss cannot say so. On a base's own goal with nothing shifted, the base's loss is 3-12 times its
    fit's (the fit copies the expert's style), and the fit drives worse; with the steering mirrored and offset, the
    full affine fit of the goal's own base drives 0.26-1.00 where the exact symmetry, of higher loss, drives 1.00
    (docs/results/actuator.md)."""
    if not goes_there(fitted) or not (nominal or has_prior):
        return member, fitted, "fit" if has_prior else None
    adapter = member.adapter
    if nominal:
        adapter.set_flat(member.identity if member.identity is not None else start)
    else:
        adapter.set_flat(start)
    return replace(member, fit=replace(member.fit, diverged=False)), fitted, "base" if nominal else "prior"


#: The selection modes by name (``TrialConfig.selection``).
SELECTIONS: dict[str, Selection] = {s.name: s for s in (StateSelection(), TrainSelection(), HeldOutSelection(),
                                                        CrossValSelection())}


def fit_ensemble(config: TrialConfig, entries: list[Any], demos: Demos | None, report: Report | None,
                 current: list[Adapter], rollouts: RolloutSource | None = None,
                 cache: ArtifactCache | None = None) -> Ensemble:
    """Fit every member (``Adapter.members``) with the same seed and budget, and keep the one the trial's selection
    mode chooses (module docstring). ``current`` holds the adapter being fitted, for evaluations during training;
    ``rollouts``: where online optimisers take their training rollouts (None: a local vector env); ``cache``:
    where the bases' reference episodes of the state evidence are kept (None: the default cache)."""
    members = config.adapter_class.members(len(entries))
    opt_cls = config.optimiser_class
    env_budget = config.env_steps
    if env_budget is not None and opt_cls.uses_env and len(members) > 1:
        env_budget = env_budget // len(members)
    fitter = MemberFitter(config, entries, opt_cls(config.optim), report, current, rollouts, env_budget, cache)
    mode = config.selection
    if demos is None or (mode == "states" and not config.uses_state_selection):
        mode = "train"
    return SELECTIONS[mode].choose(config, entries, members, demos, fitter)

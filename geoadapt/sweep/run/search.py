"""Tune search algorithms for model-based search: Optuna's samplers through Tune's ``OptunaSearch``."""

from __future__ import annotations

import optuna
from ray.tune.search.optuna import OptunaSearch

from geoadapt.sweep.spec.model import SweepSpec
from geoadapt.sweep.spec.space import DefineByRun


class SweepOptunaSearch(OptunaSearch):
    """``OptunaSearch`` that ignores per-iteration results lacking the sweep's metric: trials report it only at
    the end, and intermediate losses are no scores for the study."""

    def on_trial_result(self, trial_id: str, result: dict) -> None:
        if self.metric in result:
            super().on_trial_result(trial_id, result)


def make_sampler(spec: SweepSpec):
    """``tpe``: TPESampler, ``cmaes``: CmaEsSampler (needs the ``cmaes`` package), ``gp``: GPSampler; seeded."""
    seed = spec.search.seed
    if spec.search.algorithm == "tpe":
        return optuna.samplers.TPESampler(seed=seed)
    if spec.search.algorithm == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=seed)
    if spec.search.algorithm == "gp":
        return optuna.samplers.GPSampler(seed=seed)
    raise ValueError(f"no Optuna sampler for algorithm {spec.search.algorithm!r}")


def optuna_search(spec: SweepSpec) -> SweepOptunaSearch:
    """The define-by-run space of the spec (conditionals, joint applicable pairs) with its sampler."""
    return SweepOptunaSearch(space=DefineByRun(spec), metric=spec.metric, mode=spec.mode, sampler=make_sampler(spec))

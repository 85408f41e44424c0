"""A proof of the house: a target class and an optimiser defined in this file alone, registered, run through
``run_trial`` and a sweep's dry-run plan, with no other file changed. What a trial and a sweep need to know of
them, they declare themselves (traits, own fields, build, pair and budget checks)."""

from __future__ import annotations

import math

import pydantic
import pytest
import torch
from adapt_fixtures import one_thread, random_entries  # noqa: F401 (one_thread: autouse fixture)
from torch import nn

from geoadapt import adapters, optim
from geoadapt.adapters import ADAPTERS, Adapter, ClassFields, SingleBaseAdapter
from geoadapt.evaluation import evaluate
from geoadapt.optim import OPTIMISERS
from geoadapt.optim.base import Budget, FitContext, FitResult, Optimiser, Settings
from geoadapt.policies.mlp import GaussianMLPPolicy
from geoadapt.sweep.spec import SpecError, parse_spec, plan_trials
from geoadapt.trial import TrialConfig, optimisers, pair_reason, run_trial, target_classes

pytestmark = pytest.mark.smoke


class ShiftFields(ClassFields):
    """The toy's own default: a little demonstrator noise."""

    demo_noise: float = pydantic.Field(0.2, ge=0.0)


class Shift(SingleBaseAdapter):
    """Toy target class: the base's mean plus a trainable offset ``b`` (zero: the base itself)."""

    name = "toy_shift"
    fields_model = ShiftFields

    def __init__(self, base: GaussianMLPPolicy) -> None:
        super().__init__(base)
        self.b = nn.Parameter(torch.zeros(base.config.act_dim))

    def mean_log_std(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.base(obs) + self.b, self.base.log_std


class RandomSearchSettings(Settings):
    scale: float = pydantic.Field(0.1, gt=0.0)
    """std of each candidate's perturbation"""


class RandomSearch(Optimiser):
    """Toy optimiser: keeps the best of ``iterations`` random perturbations on the offline loss; searches only
    classes over a base."""

    name = "toy_random"
    settings_model = RandomSearchSettings

    @classmethod
    def pair_reason(cls, adapter_cls: type[Adapter]) -> str | None:
        return None if adapter_cls.uses_bases else "toy_random perturbs an adapter over a base"

    def fit(self, adapter: Adapter, context: FitContext, budget: Budget) -> FitResult:
        gen = torch.Generator().manual_seed(context.seed)
        best = adapter.get_flat()
        with torch.no_grad():
            best_loss = float(context.objective(adapter, context.batch))
            result = FitResult(loss=best_loss)
            for it in range(budget.iterations or 3):
                candidate = best + self.settings.scale * torch.randn(best.shape, generator=gen)
                adapter.set_flat(candidate)
                loss = float(context.objective(adapter, context.batch))
                if loss < best_loss:
                    best, best_loss = candidate, loss
                result.iterations = it + 1
                context.emit({"train/loss": best_loss}, it + 1)
            adapter.set_flat(best)
        result.loss = best_loss
        return result


@pytest.fixture
def toys():
    """Register the toys through the public API; leave the registries as they were."""
    adapters.register(Shift)
    optim.register(RandomSearch)
    yield
    ADAPTERS.pop(Shift.name)
    OPTIMISERS.pop(RandomSearch.name)


def fast_eval(actor, goal, episodes, task="cargoal"):
    return evaluate(actor, goal, episodes=episodes, max_episode_steps=40, task=task)


def test_registered_toys_are_known_by_name_and_their_traits(toys):
    assert "toy_shift" in target_classes() and "toy_random" in optimisers()
    assert pair_reason("toy_shift", "toy_random") is None and pair_reason("scratch", "toy_random") is not None
    config = TrialConfig(target_class="toy_shift", optimiser="toy_random")
    assert config.resolved()["demo_noise"] == 0.2 and config.resolved()["epsilon"] is None
    with pytest.raises(pydantic.ValidationError, match="epsilon applies to hard_switch only, not toy_shift"):
        TrialConfig(target_class="toy_shift", optimiser="toy_random", epsilon=0.1)
    with pytest.raises(pydantic.ValidationError, match="optim.scale"):
        TrialConfig(target_class="toy_shift", optimiser="toy_random", optim={"scale": -1.0})
    with pytest.raises(pydantic.ValidationError, match="demo_timesteps must be > 0 for toy_random"):
        TrialConfig(target_class="toy_shift", optimiser="toy_random", demo_timesteps=0)
    with pytest.raises(ValueError, match="already registered"):
        adapters.register(type("Other", (Shift,), {}))


def test_toys_run_through_run_trial(toys):
    steps: list[int] = []
    result = run_trial({"target_class": "toy_shift", "optimiser": "toy_random", "demo_timesteps": 128,
                        "iterations": 4, "eval_episodes": 3}, bases=random_entries(3), evaluator=fast_eval,
                       report=lambda m, step: steps.append(step))
    assert result.info["chosen_base"] in {"base0", "base1", "base2"}  # the single-base ensemble, one per base
    assert set(result.info["member_losses"]) == {"base0", "base1", "base2"}
    assert result.info["demo_noise"] == 0.2 and result.info["n_trainable_params"] == 3
    assert steps == sorted(steps) and len(steps) == 12
    assert result.metrics["data/demo_timesteps"] == 128 and math.isfinite(result.metrics["train/loss"])
    assert set(result.adapter_state) == {"b"}


def test_toys_plan_in_a_sweep_dry_run(toys):
    text = """
name: toys
space:
  target_class: {grid: [toy_shift, scratch]}
  optimiser: {grid: [toy_random, bc]}
  optim.scale: {grid: [0.05, 0.2], when: {optimiser: toy_random}}
fixed: {demo_timesteps: 64, iterations: 2, eval_episodes: 2}
search: {algorithm: grid}
"""
    plan = plan_trials(parse_spec(text).spec)
    pairs = sorted((t.config["target_class"], t.config["optimiser"], t.config.get("optim", {}).get("scale"))
                   for t in plan.trials)
    assert pairs == [("scratch", "bc", None), ("toy_shift", "bc", None), ("toy_shift", "toy_random", 0.05),
                     ("toy_shift", "toy_random", 0.2)]
    assert list(plan.skipped) == ["scratch x toy_random: toy_random perturbs an adapter over a base"]


def test_unregistered_toys_are_unknown_again():
    assert "toy_shift" not in target_classes() and "toy_random" not in optimisers()
    with pytest.raises(SpecError, match="unknown target_class 'toy_shift'"):
        parse_spec("name: t\nspace:\n  target_class: {grid: [toy_shift]}\nfixed: {optimiser: bc}\n")

"""An optimiser of your own: a (1+1) evolution strategy on the offline loss, with the 1/5th success rule.

Each iteration perturbs the adapter's flat parameter vector once; a candidate with a lower loss on the demos is
kept and the step grows, otherwise the step shrinks. It needs demonstrations and no env, and works with any
class (through the flat view every adapter has). Register it, then name it like any optimiser
(docs/extending.md)::

    from geoadapt import optim
    optim.register(OnePlusOne)
    run_trial({"target_class": "obs_align", "optimiser": "one_plus_one", "optim": {"sigma": 0.05}})
"""

from __future__ import annotations

import math

import pydantic
import torch

from geoadapt.adapters import Adapter
from geoadapt.optim import Budget, FitContext, FitResult, Optimiser
from geoadapt.optim.base import Settings

DEFAULT_ITERATIONS = 300
MAX_PARAMS = 1000  # one perturbation at a time: hopeless on a whole MLP


class OnePlusOneSettings(Settings):
    """A trial's ``optim:`` section (``--optim sigma=0.1``, ``optim.sigma`` in a spec space); unknown keys
    and bad values are refused, naming the field."""

    sigma: float = pydantic.Field(0.05, gt=0.0)
    """initial std of the perturbation"""
    growth: float = pydantic.Field(1.5, gt=1.0)
    """step growth after a success; after a failure the step shrinks by ``growth ** -0.25`` (the 1/5th rule)"""


class OnePlusOne(Optimiser):
    name = "one_plus_one"
    settings_model = OnePlusOneSettings
    # learns_from_demos = needs_demos = True, uses_env = False: the defaults of an offline optimiser

    @classmethod
    def pair_reason(cls, adapter_cls: type[Adapter]) -> str | None:
        """Refuse, with the reason, the classes it cannot train (a sweep skips those pairs and says why)."""
        if not adapter_cls.uses_bases:
            return f"one_plus_one searches small adapters (<= {MAX_PARAMS} numbers); {adapter_cls.name} is a whole MLP"
        return None

    def fit(self, adapter: Adapter, context: FitContext, budget: Budget) -> FitResult:
        s: OnePlusOneSettings = self.settings  # type: ignore[assignment]
        if context.batch is None:
            raise ValueError("one_plus_one needs demonstrations")
        gen = torch.Generator().manual_seed(context.seed)  # no global random state
        best = adapter.get_flat()
        sigma = s.sigma
        with torch.no_grad():
            best_loss = float(context.objective(adapter, context.batch))
            result = FitResult(loss=best_loss)
            for it in range(budget.iterations or DEFAULT_ITERATIONS):
                candidate = best + sigma * torch.randn(best.shape, generator=gen)
                adapter.set_flat(candidate)
                loss = float(context.objective(adapter, context.batch))
                if loss < best_loss:
                    best, best_loss, sigma = candidate, loss, sigma * s.growth
                else:
                    sigma *= s.growth ** -0.25
                result.iterations = it + 1
                metrics = {"train/loss": best_loss, "train/sigma": sigma}
                result.history.append(metrics)
                context.emit(metrics, it + 1)  # to the console, MLflow and Tune, through the trial's sink
            adapter.set_flat(best)
        result.loss = best_loss
        result.diverged = not math.isfinite(best_loss)
        return result

"""Cross-entropy method (Rubinstein 1997) over an adapter's flat parameter vector, on the offline loss.

Each iteration samples ``population`` vectors from a diagonal Gaussian N(mu, sigma^2), evaluates all of them
in one batched call (:meth:`~geoadapt.losses.ImitationLoss.population_losses`) on the same minibatch of demo
timesteps, and refits mu and sigma to the ``elite_frac`` best, smoothed with the previous distribution:

    mu <- (1 - s) mean(elites) + s mu,    sigma <- max((1 - s) std(elites) + s sigma, noise_floor)

The floor keeps the search from collapsing early (a population of 64 with 10% elites and no floor stalled on
CarGoal's observation alignment). Defaults: population 256, 10% elites, sigma0 0.5 from the identity (
around a prior's fit, which the search should refine, not leave), no smoothing, 256 demo rows per iteration,
30 iterations. The result is mu after the last iteration; its loss on all the demos is the ensemble's selection
criterion. One iteration = one population evaluation.
"""

from __future__ import annotations

import math

import pydantic
import torch

from geoadapt.adapters.base import Adapter
from geoadapt.optim.base import Budget, FitContext, FitResult, Optimiser, Settings
from geoadapt.tasks import DEFAULT_TASK

DEFAULT_ITERATIONS = 30
IDENTITY_INIT_STD = 0.5
PRIOR_INIT_STD = 0.02
MAX_PARAMS = 2000


class CEMSettings(Settings):
    population: int = pydantic.Field(256, ge=4)
    """samples per iteration"""
    elite_frac: float = pydantic.Field(0.1, gt=0.0, le=0.5)
    """fraction of the population refitted to"""
    init_std: float | None = pydantic.Field(None, gt=0.0)
    """initial sigma around the adapter's current parameters (None: 0.5 from the identity, 0.02 around a
    prior's fit, e.g. obs_align's rigid T)"""
    smoothing: float = pydantic.Field(0.0, ge=0.0, lt=1.0)
    """weight of the previous distribution in the refit (0: none; 0.1 was worse on obs_align, 5 seeds)"""
    noise_floor: float = pydantic.Field(0.01, ge=0.0)
    """lower bound on sigma"""
    minibatch: int = pydantic.Field(256, ge=0)
    """demo timesteps per iteration, shared by the whole population (0: all of them)"""
    chunk_size: int = pydantic.Field(0, ge=0)
    """vmap chunk (0: the whole population at once)"""


class CEM(Optimiser):
    name = "cem"
    settings_model = CEMSettings

    @classmethod
    def pair_reason(cls, adapter_cls: type[Adapter]) -> str | None:
        if not adapter_cls.uses_bases:
            return (f"cem searches low-dimensional adapters (<= {MAX_PARAMS} numbers); {adapter_cls.name} is a "
                    "whole MLP policy (thousands of parameters): use bc, sgd, awr or ppo")
        return None

    def resolved_budget(self, budget: Budget, task: str = DEFAULT_TASK) -> dict[str, int | None]:
        return {"iterations": budget.iterations or DEFAULT_ITERATIONS, "env_steps": None}

    def fit(self, adapter: Adapter, context: FitContext, budget: Budget) -> FitResult:
        s: CEMSettings = self.settings  # type: ignore[assignment]
        batch, objective = context.batch, context.objective
        if batch is None:
            raise ValueError("cem needs demonstrations")
        iterations = self.resolved_budget(budget)["iterations"]
        gen = torch.Generator().manual_seed(int(context.seed))
        mu = adapter.get_flat()
        init_std = s.init_std or (PRIOR_INIT_STD if context.prior_fitted else IDENTITY_INIT_STD)
        sigma = torch.full_like(mu, init_std)
        n_elite = max(2, math.ceil(s.elite_frac * s.population))
        chunk = s.chunk_size or None
        n = len(batch)
        result = FitResult(loss=float("nan"))
        for it in range(iterations):
            rows = batch if not s.minibatch or s.minibatch >= n else batch.rows(
                torch.randperm(n, generator=gen)[: s.minibatch])
            noise = torch.randn((s.population - 1, mu.numel()), generator=gen)
            pop = torch.cat([mu.unsqueeze(0), mu + sigma * noise])  # the current mean competes too
            losses = objective.population_losses(adapter, rows, pop, chunk)
            losses = torch.nan_to_num(losses, nan=float("inf"))
            elites = pop[torch.topk(losses, n_elite, largest=False).indices]
            mu = (1 - s.smoothing) * elites.mean(0) + s.smoothing * mu
            sigma = ((1 - s.smoothing) * elites.std(0) + s.smoothing * sigma).clamp(min=s.noise_floor)
            metrics = {"train/loss": float(losses[0]), "train/elite_loss": float(losses.min()),
                       "train/sigma_mean": float(sigma.mean()), "train/iteration": float(it + 1)}
            result.history.append(metrics)
            if torch.isfinite(mu).all():
                adapter.set_flat(mu)  # the adapter holds the current mean, so a report can evaluate it
            context.emit(metrics, it + 1)
            result.iterations = it + 1
            if not torch.isfinite(mu).all():
                result.diverged = True
                break
        if not result.diverged:
            adapter.set_flat(mu)
        with torch.no_grad():
            result.loss = float(objective(adapter, batch))
        result.diverged = result.diverged or not math.isfinite(result.loss)
        return result

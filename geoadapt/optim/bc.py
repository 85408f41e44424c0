"""Behavioural cloning: minibatch maximum likelihood of the demo actions with Adam (the switching classes
minimise the switching loss instead). One iteration = one minibatch gradient step."""

from __future__ import annotations

import math
from typing import Literal

import pydantic
import torch

from geoadapt.adapters.base import Adapter
from geoadapt.kernels import adam
from geoadapt.optim.base import Budget, FitContext, FitResult, Optimiser, Settings
from geoadapt.optim.sgd import resolve_objective
from geoadapt.tasks import DEFAULT_TASK

DEFAULT_ITERATIONS = 1000


class BCSettings(Settings):
    lr: float = pydantic.Field(3e-3, gt=0.0)
    """Adam learning rate"""
    batch_size: int = pydantic.Field(256, ge=1)
    """demo timesteps per gradient step"""
    weight_decay: float = pydantic.Field(0.0, ge=0.0)
    """Adam (L2) weight decay"""
    loss: Literal["default", "nll", "nll_raw", "mse", "mse_executed"] = "default"
    """offline loss (see :mod:`geoadapt.optim.sgd`)"""


class BC(Optimiser):
    name = "bc"
    settings_model = BCSettings

    def resolved_budget(self, budget: Budget, task: str = DEFAULT_TASK) -> dict[str, int | None]:
        return {"iterations": budget.iterations or DEFAULT_ITERATIONS, "env_steps": None}

    def fit(self, adapter: Adapter, context: FitContext, budget: Budget) -> FitResult:
        s: BCSettings = self.settings  # type: ignore[assignment]
        batch = context.batch
        if batch is None:
            raise ValueError("bc needs demonstrations")
        objective = resolve_objective(context.objective, s.loss)
        params = [p for _, p in adapter.trainable()]
        opt = adam(params, lr=s.lr, weight_decay=s.weight_decay)
        gen = torch.Generator().manual_seed(int(context.seed))
        iterations = self.resolved_budget(budget)["iterations"]
        n = len(batch)
        perm, pos = torch.randperm(n, generator=gen), 0
        result = FitResult(loss=float("nan"))
        for it in range(iterations):
            if pos + s.batch_size > n:
                perm, pos = torch.randperm(n, generator=gen), 0
            rows = batch.rows(perm[pos:pos + s.batch_size])
            pos += s.batch_size
            loss = objective(adapter, rows)
            if not torch.isfinite(loss):
                result.diverged = True
                break
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            result.iterations = it + 1
            if it == 0 or (it + 1) % context.report_every == 0 or it == iterations - 1:
                metrics = {"train/loss": float(loss.detach()), "train/iteration": float(it + 1)}
                result.history.append(metrics)
                context.emit(metrics, it + 1)
        with torch.no_grad():
            result.loss = float(objective(adapter, batch))
        result.diverged = result.diverged or not math.isfinite(result.loss)
        return result

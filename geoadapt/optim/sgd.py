"""Full-batch gradient descent on the offline loss (the paper's "SGD").

Every iteration takes the gradient on all demo timesteps (plus a small proximal term towards the initial,
identity adapter) and a heavy-ball step. The step size adapts
("bold driver"): if the loss rose, the step is undone and the rate halved (momentum cleared); otherwise the
rate grows by ``lr_growth``. That makes the default work across adapters whose loss scales differ by orders
of magnitude (an NLL under a base's small std vs. a cross-entropy). It stops after ``iterations`` (3,000) or
once 100 iterations gained less than ``tol`` (0.1%) of the loss. Action re-alignment's least-squares head needs that
long: 0.78 mean success after 500 iterations, 0.96 when it stops by ``tol`` (about 1,500 per base; shipped
store, 2,000 demo timesteps, 5 seeds). One iteration = one full-batch gradient.
"""

from __future__ import annotations

import math
from typing import Literal

import pydantic
import torch

from geoadapt.adapters.base import Adapter
from geoadapt.losses import ImitationLoss
from geoadapt.optim.base import Budget, FitContext, FitResult, Optimiser, Settings
from geoadapt.tasks import DEFAULT_TASK

DEFAULT_ITERATIONS = 3000
TOL_WINDOW = 100


class SGDSettings(Settings):
    lr: float = pydantic.Field(0.05, gt=0.0)
    """initial step size"""
    momentum: float = pydantic.Field(0.9, ge=0.0, lt=1.0)
    """heavy-ball momentum"""
    lr_growth: float = pydantic.Field(1.05, ge=1.0)
    """step-size growth after an iteration that lowered the loss"""
    weight_decay: float = pydantic.Field(1e-3, ge=0.0)
    """proximal L2 term ``weight_decay / 2 * ||theta - theta_0||^2`` towards the initial (identity) adapter, i.e.
    towards the base policy; for action re-alignment this is ridge regression on pi_-1 features"""
    tol: float = pydantic.Field(1e-3, ge=0.0)
    """stop once ``TOL_WINDOW`` (100) iterations lowered the loss by less than this fraction (0: never)"""
    loss: Literal["default", "nll", "nll_raw", "mse", "mse_executed"] = "default"
    """offline loss minimised (and reported): the class's default, or BC NLL censored / raw, or MSE of the mean"""


def resolve_objective(context_objective: ImitationLoss, choice: str) -> ImitationLoss:
    if choice == "default" or context_objective.kind == "switch":
        return context_objective
    return ImitationLoss(choice, context_objective.alpha)  # type: ignore[arg-type]


class SGD(Optimiser):
    name = "sgd"
    settings_model = SGDSettings

    def resolved_budget(self, budget: Budget, task: str = DEFAULT_TASK) -> dict[str, int | None]:
        return {"iterations": budget.iterations or DEFAULT_ITERATIONS, "env_steps": None}

    def fit(self, adapter: Adapter, context: FitContext, budget: Budget) -> FitResult:
        s: SGDSettings = self.settings  # type: ignore[assignment]
        if context.batch is None:
            raise ValueError("sgd needs demonstrations")
        objective = resolve_objective(context.objective, s.loss)
        params = [p for _, p in adapter.trainable()]
        iterations = self.resolved_budget(budget)["iterations"]
        lr = s.lr
        velocity = [torch.zeros_like(p) for p in params]
        prev_loss, prev_params = math.inf, [p.detach().clone() for p in params]
        theta0 = [p.detach().clone() for p in params]

        def total(loss: torch.Tensor) -> torch.Tensor:
            if not s.weight_decay:
                return loss
            prox = sum(((p - p0) ** 2).sum() for p, p0 in zip(params, theta0, strict=True))
            return loss + 0.5 * s.weight_decay * prox

        result = FitResult(loss=float("nan"))
        window_start = math.inf
        for it in range(iterations):
            result.iterations = it + 1  # a rejected step uses up its iteration too
            loss = total(objective(adapter, context.batch))
            value = float(loss.detach())
            if not math.isfinite(value) or value > prev_loss:
                with torch.no_grad():  # undo the last step, halve the rate
                    for p, old, v in zip(params, prev_params, velocity, strict=True):
                        p.copy_(old)
                        v.zero_()
                lr *= 0.5
                if lr < 1e-12:
                    result.diverged = not math.isfinite(prev_loss)
                    break
                continue
            prev_loss = value
            if it % TOL_WINDOW == 0:
                if s.tol and math.isfinite(window_start) and window_start - value < s.tol * abs(window_start):
                    break  # converged
                window_start = value
            grads = torch.autograd.grad(loss, params)
            with torch.no_grad():
                for p, g, v, old in zip(params, grads, velocity, prev_params, strict=True):
                    old.copy_(p)
                    v.mul_(s.momentum).add_(g)
                    p.sub_(lr * v)
            lr *= s.lr_growth
            metrics = {"train/loss": value, "train/lr": lr, "train/iteration": float(it + 1)}
            result.history.append(metrics)
            context.emit(metrics, it + 1)
        with torch.no_grad():
            final = float(total(objective(adapter, context.batch)))
            if not math.isfinite(final) or final > prev_loss:  # the last step overshot: keep the best point
                for p, old in zip(params, prev_params, strict=True):
                    p.copy_(old)
            result.loss = float(objective(adapter, context.batch))  # the data loss, without the proximal term
        result.diverged = result.diverged or not math.isfinite(result.loss)
        return result

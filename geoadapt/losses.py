"""Training losses of the paper (section 4): behavioural cloning and the switching loss.

All are written on closed-form log-likelihoods so that a whole population of flat parameter vectors is
evaluated in one ``torch.func.vmap`` over ``functional_call`` (:meth:`ImitationLoss.population_losses`: CEM and
the rigid prior of observation alignment reach it through the objective they are given).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from torch import nn
from torch.func import functional_call, vmap

from geoadapt.adapters.base import Adapter
from geoadapt.adapters.soft_switch import DEFAULT_ALPHA
from geoadapt.demos import Demos

LossKind = Literal["nll", "nll_raw", "mse", "mse_executed", "switch"]

#: rows (members x demo timesteps) per vmapped chunk: large enough to amortise Python overhead, small enough
#: that the activations stay in cache (one huge batch is memory-bound and slower than a loop).
ROWS_PER_CHUNK = 16_384


@dataclass(frozen=True)
class DemoBatch:
    """Demo timesteps as tensors. ``obs_next[t]`` is the next demo state of the same episode and
    ``has_next[t]`` says whether there is one (false at an episode's last timestep: no pair across episodes).
    ``posterior[t]`` is p(tau | s_t, a_t) over the bases (switching classes only)."""

    obs: torch.Tensor
    actions: torch.Tensor
    obs_next: torch.Tensor
    has_next: torch.Tensor
    posterior: torch.Tensor | None = None

    def __len__(self) -> int:
        return len(self.obs)

    def rows(self, idx: torch.Tensor) -> DemoBatch:
        post = None if self.posterior is None else self.posterior[idx]
        return DemoBatch(self.obs[idx], self.actions[idx], self.obs_next[idx], self.has_next[idx], post)


def adjacent_pairs(episode: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the next timestep and whether it is in the same episode (pairs never cross episodes)."""
    episode = np.asarray(episode)
    nxt = np.minimum(np.arange(len(episode)) + 1, len(episode) - 1)
    has_next = np.zeros(len(episode), dtype=bool)
    has_next[:-1] = episode[1:] == episode[:-1]
    return nxt, has_next


def demo_batch(demos: Demos, adapter: Adapter | None = None) -> DemoBatch:
    """Tensors of ``demos``; with a switching ``adapter``, the bases' posterior of every demo action
    (``Adapter.demo_posterior``)."""
    obs = torch.as_tensor(demos.obs, dtype=torch.float32)
    actions = torch.as_tensor(demos.actions, dtype=torch.float32)
    nxt, has_next = adjacent_pairs(demos.episode)
    posterior = adapter.demo_posterior(obs, actions) if adapter is not None else None
    return DemoBatch(obs, actions, obs[torch.as_tensor(nxt)], torch.as_tensor(has_next), posterior)


def cross_entropy(p: torch.Tensor, log_q: torch.Tensor) -> torch.Tensor:
    """CE[p, q] = -sum_tau p(tau) log q(tau), per row."""
    return -(p * log_q).sum(-1)


def switching_loss(log_w: torch.Tensor, log_w_next: torch.Tensor, posterior: torch.Tensor,
                   has_next: torch.Tensor, alpha: float) -> torch.Tensor:
    """The paper's switching loss (section 4.2):

        L = alpha CE[W(s), p(tau | s, a)] + (1 - alpha) CE[W(s), W(s')]

    with CE[W(s), q] = -sum_tau q(tau) log W(s, tau) (W(s) is fitted to the second argument), the first term
    averaged over all demo timesteps and the second over adjacent pairs (s, s') of the same episode.
    Gradients flow through both W(s) and W(s'), as the equation is written.
    """
    first = cross_entropy(posterior, log_w).mean()
    mask = has_next.to(log_w.dtype)
    second = (cross_entropy(log_w_next.exp(), log_w) * mask).sum() / mask.sum().clamp(min=1.0)
    return alpha * first + (1.0 - alpha) * second


def nll_loss(adapter: Adapter, obs: torch.Tensor, actions: torch.Tensor,
             weights: torch.Tensor | None = None, censored: bool = True) -> torch.Tensor:
    """Behavioural cloning: mean negative log-likelihood of the demo actions (optionally weighted, for AWR).

    Demo actions are executed actions (inside the action box). ``censored`` (``nll``): their likelihood under
    the policy's Gaussian censored to the box (:func:`geoadapt.adapters.base.censored_log_prob`), which does
    not penalise a saturated base mean; otherwise (``nll_raw``) the plain Gaussian density of the demo action,
    which pulls the mean itself onto the demo action (a per-dimension weighted MSE for a fixed std)."""
    nll = -adapter.log_prob(obs, actions, censored=censored)
    if weights is None:
        return nll.mean()
    return (weights * nll).sum() / weights.sum().clamp(min=1e-12)


def mse_loss(adapter: Adapter, obs: torch.Tensor, actions: torch.Tensor, executed: bool = False) -> torch.Tensor:
    """Squared error of the mean action (for a mixture: the W-weighted mean of the bases' means). ``executed``
    (``mse_executed``): of the action the env executes, the mean clipped to the action box, so a base mean
    saturated beyond the bound a demo action sits on costs nothing (no std enters: bases with different
    stds compare fairly in the ensemble)."""
    mean = adapter.mean_action(obs)
    if executed:
        mean = adapter.clip(mean)
    return (mean - actions).pow(2).sum(-1).mean()


@dataclass(frozen=True)
class ImitationLoss:
    """The offline loss an optimiser minimises: ``nll`` (BC), ``mse``, or ``switch`` (with ``alpha``)."""

    kind: LossKind = "nll"
    alpha: float = DEFAULT_ALPHA

    def __call__(self, adapter: Adapter, batch: DemoBatch) -> torch.Tensor:
        if self.kind in ("nll", "nll_raw"):
            return nll_loss(adapter, batch.obs, batch.actions, censored=self.kind == "nll")
        if self.kind in ("mse", "mse_executed"):
            return mse_loss(adapter, batch.obs, batch.actions, executed=self.kind == "mse_executed")
        if self.kind == "switch":
            if batch.posterior is None:
                raise ValueError("the switching loss needs a switching adapter and the bases' posterior")
            # Adapter.log_weights: a class that does not switch refuses, naming the switching loss
            return switching_loss(adapter.log_weights(batch.obs), adapter.log_weights(batch.obs_next),
                                  batch.posterior, batch.has_next, self.alpha)
        raise ValueError(f"unknown loss {self.kind!r}")

    @torch.no_grad()
    def population_losses(self, adapter: Adapter, batch: DemoBatch, population: torch.Tensor,
                          chunk_size: int | None = None) -> torch.Tensor:
        """Loss of every row of ``population`` [P, D] (flat parameter vectors of ``adapter``) on ``batch``, in
        one vmapped call: [P].

        ``chunk_size`` members per vectorised chunk (None: about :data:`ROWS_PER_CHUNK` rows per chunk)."""
        if chunk_size is None:
            chunk_size = max(1, ROWS_PER_CHUNK // max(1, len(batch)))
        if chunk_size >= len(population):
            chunk_size = None
        return vmap(_member_loss(adapter, self, batch), chunk_size=chunk_size)(population)

    @torch.no_grad()
    def population_losses_loop(self, adapter: Adapter, batch: DemoBatch, population: torch.Tensor) -> torch.Tensor:
        """The same numbers with a Python loop over the population (the baseline of ``geoadapt bench cem``)."""
        loss = _member_loss(adapter, self, batch)
        return torch.stack([loss(p) for p in population])


class _LossOf(nn.Module):
    """``objective(adapter, batch)`` as a module, so ``functional_call`` can swap the adapter's parameters."""

    def __init__(self, adapter: Adapter, objective: ImitationLoss) -> None:
        super().__init__()
        self.adapter = adapter
        self.objective = objective

    def forward(self, batch: DemoBatch) -> torch.Tensor:
        return self.objective(self.adapter, batch)


def _member_loss(adapter: Adapter, objective: ImitationLoss, batch: DemoBatch):
    """The loss of one flat parameter vector of ``adapter`` on ``batch`` (the adapter's own tensors untouched)."""
    wrapper = _LossOf(adapter, objective)

    def loss(flat: torch.Tensor) -> torch.Tensor:
        params = {f"adapter.{k}": v for k, v in adapter.unflatten(flat).items()}
        return functional_call(wrapper, params, (batch,))

    return loss


def default_objective(adapter: Adapter, alpha: float | None) -> ImitationLoss:
    """The loss the adapter's class declares (``Adapter.default_loss``): the switching loss for the switching
    classes (``alpha``; None: :data:`~geoadapt.adapters.soft_switch.DEFAULT_ALPHA`), BC with the class's
    likelihood (``Adapter.bc_loss``) for every other class."""
    return ImitationLoss(adapter.default_loss(), DEFAULT_ALPHA if alpha is None else float(alpha))

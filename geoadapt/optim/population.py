"""Batched evaluation of a whole population of flat parameter vectors (``torch.func.functional_call`` + ``vmap``)."""

from __future__ import annotations

import torch
from torch import nn
from torch.func import functional_call, vmap

from geoadapt.adapters.base import Adapter
from geoadapt.losses import DemoBatch, Objective

#: rows (members x demo timesteps) per vmapped chunk: large enough to amortise Python overhead, small enough
#: that the activations stay in cache (one huge batch is memory-bound and slower than a loop).
ROWS_PER_CHUNK = 16_384


class _LossOf(nn.Module):
    """``objective(adapter, batch)`` as a module, so ``functional_call`` can swap the adapter's parameters."""

    def __init__(self, adapter: Adapter, objective: Objective) -> None:
        super().__init__()
        self.adapter = adapter
        self.objective = objective

    def forward(self, batch: DemoBatch) -> torch.Tensor:
        return self.objective(self.adapter, batch)


def _member_loss(adapter: Adapter, objective: Objective, batch: DemoBatch):
    wrapper = _LossOf(adapter, objective)

    def loss(flat: torch.Tensor) -> torch.Tensor:
        params = {f"adapter.{k}": v for k, v in adapter.unflatten(flat).items()}
        return functional_call(wrapper, params, (batch,))

    return loss


@torch.no_grad()
def population_losses(adapter: Adapter, objective: Objective, batch: DemoBatch, population: torch.Tensor,
                      chunk_size: int | None = None) -> torch.Tensor:
    """Loss of every row of ``population`` [P, D] on ``batch``, in one vmapped call: [P].

    ``chunk_size`` members per vectorised chunk (None: about :data:`ROWS_PER_CHUNK` rows per chunk)."""
    if chunk_size is None:
        chunk_size = max(1, ROWS_PER_CHUNK // max(1, len(batch)))
    if chunk_size >= len(population):
        chunk_size = None
    return vmap(_member_loss(adapter, objective, batch), chunk_size=chunk_size)(population)


@torch.no_grad()
def population_losses_loop(adapter: Adapter, objective: Objective, batch: DemoBatch,
                           population: torch.Tensor) -> torch.Tensor:
    """The same numbers with a Python loop over the population (the baseline of ``geoadapt bench cem``)."""
    loss = _member_loss(adapter, objective, batch)
    return torch.stack([loss(p) for p in population])

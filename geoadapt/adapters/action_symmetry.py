"""The prior of the classes that map actions: T(a) as an actuator symmetry the task declares, ranked by the demos.

A task declares on its :class:`~geoadapt.tasks.Geometry` what its actuators may do: drive an action dimension
inverted (``action_flips``: a motor wired the other way), swap two (``action_swaps``: crossed wiring), bias one
(``action_offsets``: a misaligned rack). Every combination is a map ``T(a) = M a + o``, M a signed permutation
and o a shift on the offset dimensions: the isometries of the action space the task admits. Where the actuator
changed by one of them, the inverse is among these maps, and the base composed with it acts in the changed task
as it acted in its own (paper eq. 2 with A = M, b = o, exactly).

Why a search and not the optimiser alone (measured, docs/results/actuator.md): the censored likelihood is convex in
(A, b), so SGD from the identity does cross A = 0 and reaches the same minimum as from the exact map; but that
minimum is not the exact map. On CarGoal with the steering mirrored and offset, the full affine fit of the goal's
own base scales the steering down (A_steer -0.1 to -0.8, where -1 is exact) and mixes in gas and brake, fits the
demo's actions better than the exact map does and drives worse (0.26-1.00 success where the exact map drives
1.00). Restricted to the declared symmetries, the loss ranks the exact sign first (3.6-5.1 against 12-23 for the
identity). An offset of a few hundredths is another matter: against a base whose steering saturates (its means beyond
the box on 74% of the demo's states), the demo's actions hardly constrain it (the loss changes by 5% over +-0.5 of
the box, its minimum wherever the expert's style puts it), and the closed loop absorbs it (the exact sign with any
offset in +-0.5 drives 0.99-1.00): the search finds the exact offset where the demos identify it (the tests' hand-made
data), and a harmless one where they do not.

:func:`fit_action_prior` tries every signed permutation; each offset dimension is searched on a grid over a quarter
of the action box's half-width either side of 0 (on CarGoal +-0.15 rad of the wheels' angle), then a finer grid about
its best (coordinate-wise: the BC losses are sums over action dimensions, so
each offset is found independently); all candidates of a step are evaluated in one batched call on the adapter's
own loss (the objective's :meth:`~geoadapt.losses.ImitationLoss.population_losses`). The identity is the first
candidate, so a tie keeps it. The adapter says how a map of its action becomes its parameters
(``action_map_flat``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from geoadapt.tasks.base import Geometry

if TYPE_CHECKING:  # annotations only: geoadapt.losses builds on the adapters package
    from geoadapt.losses import DemoBatch, ImitationLoss


def symmetry_maps(act_dim: int, geometry: Geometry) -> torch.Tensor:
    """The signed permutations ``[C, D, D]`` the task's declared flips and swaps generate, the identity first: the
    map's row i takes action dimension perm(i) with sign s_i (``mean_i = s_i mu_perm(i)``)."""
    declared = (*geometry.action_flips, *(i for pair in geometry.action_swaps for i in pair))
    if any(not 0 <= i < act_dim for i in declared):
        raise ValueError(f"the geometry's action flips and swaps {declared} lie outside act_dim {act_dim}")
    maps = []
    for swapped in itertools.product((False, True), repeat=len(geometry.action_swaps)):
        perm = list(range(act_dim))
        for on, (i, j) in zip(swapped, geometry.action_swaps, strict=True):
            if on:
                perm[i], perm[j] = perm[j], perm[i]
        for signs in itertools.product((1.0, -1.0), repeat=len(geometry.action_flips)):
            m = torch.eye(act_dim)[perm]
            for i, sign in zip(geometry.action_flips, signs, strict=True):
                m[i] *= sign
            maps.append(m)
    return torch.stack(maps)


@dataclass(frozen=True)
class ActionPrior:
    """The symmetry found: its signed permutation ``matrix`` (rows), ``offset`` per action dimension, its loss on all
    the demos, and how many candidates were ranked."""

    matrix: tuple[tuple[float, ...], ...]
    offset: tuple[float, ...]
    loss: float
    candidates: int

    def as_info(self, geometry: Geometry) -> dict[str, float]:
        """``sign_i`` of every flippable dimension, ``from_i`` of every swappable one (the action it takes),
        ``offset_i`` of every offset dimension, the loss and the number of candidates."""
        m = torch.tensor(self.matrix)
        swappable = sorted({i for pair in geometry.action_swaps for i in pair})
        out = {f"sign_{i}": float(m[i].sum()) for i in geometry.action_flips}
        out.update({f"from_{i}": float(m[i].abs().argmax()) for i in swappable})
        out.update({f"offset_{i}": round(self.offset[i], 4) for i in geometry.action_offsets})
        return {**out, "loss": self.loss, "candidates": float(self.candidates)}


@dataclass(frozen=True)
class ActionSearch:
    """Each offset on ``grid`` values over ``span`` of the action box's half-width either side of 0, then ``fine``
    values within one grid step either side of the best, on at most ``rows`` demo timesteps."""

    grid: int = 21
    fine: int = 21
    span: float = 0.25
    rows: int = 1024


def fit_action_prior(adapter, objective: ImitationLoss, batch: DemoBatch, generator: torch.Generator,
                     geometry: Geometry, search: ActionSearch = ActionSearch()) -> ActionPrior:
    """Set ``adapter`` (a class mapping its base's action, with ``action_map_flat``) to the declared symmetry of
    lowest ``objective`` on ``batch`` (module docstring), and return it."""
    rows = batch if len(batch) <= search.rows else batch.rows(
        torch.randperm(len(batch), generator=generator)[: search.rows])
    low, high = (torch.tensor(v) for v in adapter.action_box)
    maps = symmetry_maps(len(low), geometry)
    offsets = torch.zeros(len(maps), len(low))

    def losses(m: torch.Tensor, o: torch.Tensor) -> torch.Tensor:
        flat = adapter.action_map_flat(m, o)
        return torch.nan_to_num(objective.population_losses(adapter, rows, flat), nan=math.inf)

    for d in geometry.action_offsets:
        if not 0 <= d < len(low):
            raise ValueError(f"the geometry's action offset {d} lies outside act_dim {len(low)}")
        step = 2 * search.span * float(high[d] - low[d]) / 2 / (search.grid - 1)
        for values in (torch.linspace(-(search.grid - 1) / 2, (search.grid - 1) / 2, search.grid) * step,
                       torch.linspace(-step, step, search.fine)):
            trial = offsets.repeat_interleave(len(values), 0)
            trial[:, d] += values.repeat(len(maps))
            scores = losses(maps.repeat_interleave(len(values), 0), trial).reshape(len(maps), len(values))
            offsets[:, d] += values[scores.argmin(1)]
    best = int(losses(maps, offsets).argmin())
    adapter.set_flat(adapter.action_map_flat(maps[best:best + 1], offsets[best:best + 1])[0])
    with torch.no_grad():
        loss = float(objective(adapter, batch))
    return ActionPrior(tuple(tuple(float(v) for v in row) for row in maps[best]),
                       tuple(float(v) for v in offsets[best]), loss, len(maps))

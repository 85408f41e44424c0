"""Target policy classes of the paper (section 3) and the baselines, by name.

``build_adapter(name, bases, base_index, epsilon, seed)``: single-base classes use ``bases[base_index]``,
switching classes all bases, ``scratch`` none. Deterministic evaluation mode: see
:mod:`geoadapt.adapters.base`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from geoadapt.adapters.action_align import ActionAlign
from geoadapt.adapters.action_realign import ActionRealign
from geoadapt.adapters.base import Adapter, SingleBaseAdapter
from geoadapt.adapters.hard_switch import HardSwitch, hysteresis
from geoadapt.adapters.obs_align import ObsAlign
from geoadapt.adapters.residual import Residual
from geoadapt.adapters.scratch import Scratch
from geoadapt.adapters.soft_switch import SoftSwitch
from geoadapt.policies.mlp import GaussianMLPPolicy

ADAPTERS: dict[str, type[Adapter]] = {
    "obs_align": ObsAlign,
    "action_align": ActionAlign,
    "action_realign": ActionRealign,
    "soft_switch": SoftSwitch,
    "hard_switch": HardSwitch,
    "residual": Residual,
    "scratch": Scratch,
}


def build_adapter(name: str, bases: Sequence[GaussianMLPPolicy], base_index: int | None = None,
                  epsilon: float | None = None, seed: int = 0) -> Adapter:
    """A fresh (identity-initialised where the class has an identity) adapter of class ``name``."""
    if name not in ADAPTERS:
        raise ValueError(f"unknown target class {name!r}; known: {', '.join(ADAPTERS)}")
    cls = ADAPTERS[name]
    gen = torch.Generator().manual_seed(int(seed))
    if cls is Scratch:
        config = bases[0].config if bases else None
        return Scratch(config, generator=gen)
    if not bases:
        raise ValueError(f"{name} needs base policies")
    if cls is HardSwitch:
        return HardSwitch(bases, epsilon=0.0 if epsilon is None else epsilon, generator=gen)
    if cls is SoftSwitch:
        return SoftSwitch(bases, generator=gen)
    base = bases[0 if base_index is None else base_index]
    if cls is Residual:
        return Residual(base, generator=gen)
    return cls(base)


__all__ = ["ADAPTERS", "Adapter", "SingleBaseAdapter", "build_adapter", "hysteresis"]

"""Optimisers by name, behind one interface (:class:`~geoadapt.optim.base.Optimiser`): :data:`OPTIMISERS` is the
only list. A new optimiser is one file and one :func:`register` call (or a line in :data:`OPTIMISERS`)."""

from __future__ import annotations

from geoadapt.optim.awr import AWR
from geoadapt.optim.base import Budget, FitContext, FitResult, Optimiser
from geoadapt.optim.bc import BC
from geoadapt.optim.cem import CEM
from geoadapt.optim.ppo import PPO
from geoadapt.optim.sgd import SGD

OPTIMISERS: dict[str, type[Optimiser]] = {"cem": CEM, "sgd": SGD, "bc": BC, "awr": AWR, "ppo": PPO}


def register(cls: type[Optimiser]) -> type[Optimiser]:
    """Add an optimiser to :data:`OPTIMISERS` under its ``name`` (usable as a class decorator); trials, sweep
    specs and the report then know it. A name taken by another optimiser is refused."""
    if not (isinstance(cls, type) and issubclass(cls, Optimiser)) or not getattr(cls, "name", ""):
        raise ValueError(f"{cls!r} is not a named Optimiser subclass")
    if OPTIMISERS.get(cls.name, cls) is not cls:
        raise ValueError(f"optimiser {cls.name!r} is already registered ({OPTIMISERS[cls.name].__name__})")
    OPTIMISERS[cls.name] = cls
    return cls


__all__ = ["OPTIMISERS", "Budget", "FitContext", "FitResult", "Optimiser", "register"]

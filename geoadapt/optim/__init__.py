"""Optimisers by name, behind one interface (:class:`~geoadapt.optim.base.Optimiser`)."""

from __future__ import annotations

from geoadapt.optim.awr import AWR
from geoadapt.optim.base import Budget, FitContext, FitResult, Optimiser
from geoadapt.optim.bc import BC
from geoadapt.optim.cem import CEM
from geoadapt.optim.ppo import PPO
from geoadapt.optim.sgd import SGD

OPTIMISERS: dict[str, type[Optimiser]] = {"cem": CEM, "sgd": SGD, "bc": BC, "awr": AWR, "ppo": PPO}

__all__ = ["OPTIMISERS", "Budget", "FitContext", "FitResult", "Optimiser"]

"""A target policy class of your own: the frozen base policy on shifted observations, pi_base(a | s + b).

A translation is the simplest geometric re-use of a base: a base that drives to goal g drives to g - b when it
sees every state moved by b. The class holds only its own parameters (``b``, ``obs_dim`` numbers); the base stays
frozen and outside ``parameters()``. Register it, then name it like any class (docs/extending.md)::

    from geoadapt import adapters
    adapters.register(ObsShift)
    run_trial({"target_class": "obs_shift", "optimiser": "sgd", "demo_timesteps": 500})
"""

from __future__ import annotations

import pydantic
import torch
from torch import nn

from geoadapt.adapters import ClassFields, SingleBaseAdapter
from geoadapt.policies.mlp import GaussianMLPPolicy


class ObsShiftFields(ClassFields):
    """The class's own trial fields and their defaults: here, a little DART noise in the demonstrator, so the
    demos also show how to recover from the states a slightly wrong policy drifts into."""

    demo_noise: float = pydantic.Field(0.1, ge=0.0, allow_inf_nan=False)


class ObsShift(SingleBaseAdapter):
    """Mean ``mu_base(s + b)``, the base's own std. ``b`` starts at 0: the untrained adapter is the base.

    A single-base class: a trial fits one per base policy (the paper's ensemble) and keeps the lowest-loss one.
    """

    name = "obs_shift"
    geometric = True  # the report sets it against the residual and learning from scratch
    fields_model = ObsShiftFields

    def __init__(self, base: GaussianMLPPolicy) -> None:
        super().__init__(base)  # freezes the base and keeps it out of the registered modules
        self.b = nn.Parameter(torch.zeros(base.config.obs_dim))

    def mean_log_std(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """What a unimodal class implements; ``log_prob``, ``distribution``, ``act`` and the flat parameter view
        (CEM's population under ``vmap``) come from :class:`geoadapt.adapters.Adapter`."""
        return self.base(obs + self.b), self.base.log_std

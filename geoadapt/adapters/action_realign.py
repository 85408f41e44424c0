"""Action re-alignment (paper eq. 3): an affine T_theta(h) on the base's penultimate features h = pi_-1(s)."""

from __future__ import annotations

import torch
from torch import nn

from geoadapt.adapters.base import FrozenOf, SingleBaseAdapter, affine
from geoadapt.policies.mlp import GaussianMLPPolicy


class ActionRealign(SingleBaseAdapter):
    """Mean ``A h + b`` with ``h = pi_-1(s)`` (the base's normaliser and hidden layers, frozen).

    Trainable: A (act_dim x feature_dim), b (act_dim), initialised to the base's own last layer, so the
    untrained adapter is the base policy (the identity in the sense of "changes nothing"). Std: the base's.

    BC likelihood: the raw Gaussian density (``nll_raw``), i.e. a least-squares fit of the new head's mean to
    the demo actions. The censored likelihood lets a free linear head push means far past the bounds the demo
    actions sit on; that fits the demos as well but drives worse (measured on the shipped store: about 50%
    vs 95% success at 2,000 demo timesteps).
    """

    name = "action_realign"
    geometric = True
    needs_features = True
    bc_loss = "nll_raw"
    report_trajectory_first = True

    def __init__(self, base: GaussianMLPPolicy) -> None:
        super().__init__(base)
        self.A = nn.Parameter(base.mean_head.weight.detach().clone())
        self.b = nn.Parameter(base.mean_head.bias.detach().clone())
        #: h = pi_-1(obs), reused for the same unmodified demo tensor (the base is frozen)
        self.features = FrozenOf(base.features)

    def mean_log_std(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return affine(self.features(obs), self.A, self.b), self.base.log_std

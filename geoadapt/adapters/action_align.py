"""Action alignment (paper eq. 2): an affine T_theta applied to the base policy's action, T(a) = A a + b."""

from __future__ import annotations

import torch

from geoadapt.adapters.base import FrozenOf, SingleBaseAdapter, affine, identity_affine
from geoadapt.policies.mlp import GaussianMLPPolicy


class ActionAlign(SingleBaseAdapter):
    """Mean ``A mu_base(s) + b``; the per-dimension std is the base's.

    Trainable: A (act_dim x act_dim), b (act_dim), initialised to the identity. The paper finds this class
    weak: the base's last layer has already discarded what a new task needs (hence action re-alignment).
    """

    name = "action_align"
    geometric = True

    def __init__(self, base: GaussianMLPPolicy) -> None:
        super().__init__(base)
        self.A, self.b = identity_affine(base.config.act_dim)
        #: mu_base(obs), reused for the same unmodified demo tensor (the base is frozen)
        self.base_mean = FrozenOf(base)

    def mean_log_std(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return affine(self.base_mean(obs), self.A, self.b), self.base.log_std

"""Residual policy (Silver et al. 2018, the paper's nearest prior work): mean mu_base(s) + f_theta(s)."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from geoadapt.adapters.base import Adapter, ClassFields, FrozenOf, SingleBaseAdapter
from geoadapt.adapters.switch_net import small_mlp
from geoadapt.policies.mlp import GaussianMLPPolicy

RESIDUAL_HIDDEN = (32,)


class Residual(SingleBaseAdapter):
    """``f`` is a small tanh MLP on the base's normalised observation with a zero last layer, so the untrained
    adapter is the base policy. Std: the base's."""

    name = "residual"

    @classmethod
    def build(cls, bases: Sequence[GaussianMLPPolicy], base_index: int | None, fields: ClassFields,
              generator: torch.Generator) -> Adapter:
        return cls(bases[0 if base_index is None else base_index], generator=generator)

    def __init__(self, base: GaussianMLPPolicy, generator: torch.Generator | None = None) -> None:
        super().__init__(base)
        c = base.config
        self.f = small_mlp(c.obs_dim, RESIDUAL_HIDDEN, c.act_dim, generator, last_gain=0.0)
        #: (mu_base(s), the normalised s), reused for the same unmodified demo tensor (the base is frozen)
        self.base_part = FrozenOf(self._base_part)

    def _base_part(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.base(obs), self.base.obs_norm(obs)

    def mean_log_std(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        base_mean, normalised = self.base_part(obs)
        return base_mean + self.f(normalised), self.base.log_std


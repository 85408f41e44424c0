"""A fresh Gaussian MLP policy with no base (the baseline): BC from scratch with ``bc``, PPO from scratch
with ``ppo``."""

from __future__ import annotations

import torch

from geoadapt.adapters.base import Adapter
from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig, RunningNorm


class Scratch(Adapter):
    """Wraps a new :class:`GaussianMLPPolicy` (same architecture as the bases); all of it is trainable,
    including its log std. Its observation normaliser (``obs_norm``) is its own: PPO updates it from
    rollouts, the offline optimisers set it from the demos."""

    name = "scratch"
    uses_bases = False

    def __init__(self, config: PolicyConfig | None = None, generator: torch.Generator | None = None) -> None:
        super().__init__([])
        self.policy = GaussianMLPPolicy(config, generator=generator)

    @property
    def obs_norm(self) -> RunningNorm:
        return self.policy.obs_norm

    def mean_log_std(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.policy(obs), self.policy.log_std

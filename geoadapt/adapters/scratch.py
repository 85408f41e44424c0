"""A fresh Gaussian MLP policy with no base (the baseline): BC from scratch with ``bc``, PPO from scratch
with ``ppo``."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from geoadapt.adapters.base import Adapter, ClassFields
from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig, RunningNorm


class Scratch(Adapter):
    """Wraps a new :class:`GaussianMLPPolicy` (same architecture as the bases); all of it is trainable,
    including its log std. Its observation normaliser (``obs_norm``) is its own: PPO updates it from
    rollouts, the offline optimisers set it from the demos."""

    name = "scratch"
    uses_bases = False

    @classmethod
    def build(cls, bases: Sequence[GaussianMLPPolicy], base_index: int | None, fields: ClassFields,
              generator: torch.Generator) -> Adapter:
        """The bases (if any are given) only lend their architecture."""
        if not bases:
            raise ValueError("scratch without bases is sized by its task: build_adapter('scratch', [], task=...)")
        return cls(bases[0].config, generator=generator)

    @classmethod
    def build_for_task(cls, task: Any, fields: ClassFields, generator: torch.Generator) -> Adapter:
        """No bases: the bases' architecture (:class:`PolicyConfig`'s hidden sizes) at the task's sizes."""
        return cls(PolicyConfig.of_task(task), generator=generator)

    def __init__(self, config: PolicyConfig, generator: torch.Generator | None = None) -> None:
        super().__init__([])
        self.policy = GaussianMLPPolicy(config, generator=generator)

    @property
    def obs_norm(self) -> RunningNorm:
        return self.policy.obs_norm

    def observe_demos(self, obs: torch.Tensor) -> None:
        """The offline data sets the normaliser (PPO updates it from its rollouts instead)."""
        self.obs_norm.update(obs)

    def mean_log_std(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.policy(obs), self.policy.log_std

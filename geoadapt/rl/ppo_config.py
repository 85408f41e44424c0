"""PPO's settings, :class:`PPOConfig`, each checked when the config is built (the algorithm: :mod:`geoadapt.rl.ppo`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class PPOConfig:
    """PPO settings. Defaults are the ones that train a CarGoal base policy (see the feasibility notes)."""

    total_env_steps: int = 200_000
    """budget in env steps (timesteps summed over the sub-envs); training runs as many whole rollouts of
    ``num_envs * num_steps`` as fit in it, so it never takes more (it must hold at least one rollout)"""
    num_envs: int = 16
    """number of parallel cars in the vector env (used by callers that build the env from the config)"""
    num_steps: int = 64
    """timesteps per car per rollout (the rollout holds ``num_envs * num_steps`` transitions)"""
    epochs: int = 10
    """passes over each rollout"""
    minibatches: int = 2
    """minibatches per pass (minibatch size = rollout size / minibatches)"""
    lr: float = 2e-3
    """Adam learning rate"""
    anneal_lr: bool = True
    """decay the learning rate linearly to 0 over the budget"""
    gamma: float = 0.96
    """discount factor"""
    gae_lambda: float = 0.95
    """GAE lambda (bias-variance trade-off of the advantage estimate)"""
    clip: float = 0.2
    """surrogate clipping coefficient epsilon: the ratio is clipped to [1 - clip, 1 + clip]"""
    ent_coef: float = 0.0
    """entropy bonus coefficient"""
    vf_coef: float = 0.5
    """value loss coefficient"""
    max_grad_norm: float = 0.5
    """global gradient-norm clip"""
    norm_adv: bool = True
    """normalise advantages per minibatch"""
    update_obs_norm: bool = True
    """update the policy's (and value net's) ``obs_norm`` running moments from each rollout"""
    clip_vloss: bool = True
    """clip the value update around the old values, as in the PPO paper's implementation"""
    target_kl: float | None = None
    """stop an update's epochs early once the approximate KL exceeds this (None: never)"""
    adam_eps: float = 1e-5
    """Adam epsilon (CleanRL's value)"""

    def __post_init__(self) -> None:
        for name in ("total_env_steps", "num_envs", "num_steps", "epochs", "minibatches"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"PPOConfig.{name} must be a positive integer, got {value!r}")
        for name in ("lr", "gamma", "gae_lambda", "clip", "ent_coef", "vf_coef", "max_grad_norm", "adam_eps"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not np.isfinite(value) or value < 0:
                raise ValueError(f"PPOConfig.{name} must be a finite non-negative number, got {value!r}")
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 <= self.gae_lambda <= 1.0:
            raise ValueError("PPOConfig.gamma and PPOConfig.gae_lambda must lie in [0, 1]")
        if (self.num_envs * self.num_steps) % self.minibatches:
            raise ValueError(
                f"PPOConfig.minibatches={self.minibatches} must divide num_envs * num_steps = "
                f"{self.num_envs * self.num_steps}"
            )

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def minibatch_size(self) -> int:
        return self.batch_size // self.minibatches

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


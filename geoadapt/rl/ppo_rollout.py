"""PPO's rollout: :class:`PolicySampler` draws the actions, :func:`collect_rollout` takes a :class:`RolloutBatch`
from a rollout stream (values and log-probs in one batched pass, time-limit cuts bootstrapped), and
:func:`compute_gae` gives its generalised advantage estimates."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.distributions import Distribution, Independent, Normal

from geoadapt.rollout import Episodes, RolloutStream


def sample_action(dist: Distribution, generator: torch.Generator) -> torch.Tensor:
    """Draw one sample per row from ``dist`` with ``generator`` (never the global generator).

    Gaussian policies (``Normal`` or ``Independent(Normal)``) are sampled as ``mean + std * noise``; any other
    distribution samples under a forked, freshly seeded global generator that is restored afterwards.
    """
    base = dist.base_dist if isinstance(dist, Independent) else dist
    if isinstance(base, Normal):
        noise = torch.randn(base.loc.shape, generator=generator, dtype=base.loc.dtype)
        return base.loc + base.scale * noise
    seed = int(torch.randint(0, 2**62, (1,), generator=generator))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return dist.sample()



@contextmanager
def no_distribution_validation() -> Iterator[None]:
    """Skip torch.distributions argument checks (a third of a small minibatch's cost) while training;
    the previous setting is restored on exit. The policy's own distributions are well-formed by design."""
    previous = Distribution._validate_args
    Distribution.set_default_validate_args(False)
    try:
        yield
    finally:
        Distribution.set_default_validate_args(previous)


class PolicySampler:
    """PPO's rollout actor: one action per car drawn from ``policy.distribution`` with ``generator``
    (:func:`sample_action`), without gradients or distribution argument checks. Picklable, so that a remote
    rollout source can run it (``generator`` is the state it carries back)."""

    def __init__(self, policy: nn.Module, generator: torch.Generator) -> None:
        self.policy, self.generator = policy, generator

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad(), no_distribution_validation():
            dist = self.policy.distribution(torch.as_tensor(obs, dtype=torch.float32))
            return sample_action(dist, self.generator).numpy()


@dataclass
class RolloutBatch:
    """One PPO rollout, time-major ``[T, N]``: observations, actions, their log-probs under the rollout's policy,
    values, rewards (time-limit cuts already bootstrapped), dones, the values after the rollout, and the
    episodes that ended."""

    obs: torch.Tensor
    actions: torch.Tensor
    logp: torch.Tensor
    values: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    last_values: np.ndarray
    episodes: Episodes

    @property
    def size(self) -> int:
        return int(self.rewards.size)


def collect_rollout(stream: RolloutStream, actor: PolicySampler, value_net: nn.Module, steps: int,
                    gamma: float) -> RolloutBatch:
    """``steps`` decisions per car, then the values and log-probs of the whole rollout in one batched pass each
    (the policy and value net do not change during the rollout, so this equals computing them step by step).
    An episode cut by the time limit is bootstrapped: ``r += gamma * V(s_final)``."""
    with torch.no_grad():
        segment = stream.collect(actor, steps)
        num_steps, num_envs = segment.rewards.shape
        batch = num_steps * num_envs
        obs = torch.as_tensor(segment.obs, dtype=torch.float32)
        actions = torch.as_tensor(segment.actions, dtype=torch.float32)
        flat_obs = obs.reshape(batch, -1)
        cut_t, cut_i = np.nonzero(segment.cut)  # by step, then car
        n_cut = len(cut_t)
        extra = [torch.as_tensor(segment.next_obs[cut_t, cut_i], dtype=torch.float32)] if n_cut else []
        last = torch.as_tensor(segment.last_obs, dtype=torch.float32)
        all_values = value_net(torch.cat([flat_obs, *extra, last])).numpy().astype(np.float64)
        rewards = segment.rewards.copy()
        if n_cut:
            rewards[cut_t, cut_i] += gamma * all_values[batch:batch + n_cut]
        logp = actor.policy.distribution(flat_obs).log_prob(actions.reshape(batch, *actions.shape[2:]))
    return RolloutBatch(obs=obs, actions=actions, logp=logp.reshape(num_steps, num_envs),
                        values=all_values[:batch].reshape(num_steps, num_envs), rewards=rewards,
                        dones=segment.dones, last_values=all_values[batch + n_cut:], episodes=segment.episodes)


def compute_gae(
    rewards: np.ndarray,
    values: np.ndarray,
    dones: np.ndarray,
    last_values: np.ndarray,
    gamma: float,
    gae_lambda: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation (Schulman et al. 2016), arrays of shape ``(T, N)``.

    ``dones[t]`` is true when the episode ended *at* transition ``t`` (terminated or truncated; truncated
    episodes are bootstrapped by the caller through their reward), ``values[t] = V(s_t)`` and
    ``last_values = V(s_T)`` for the observation after the rollout. With
    ``delta_t = r_t + gamma (1 - d_t) V(s_{t+1}) - V(s_t)``:
    ``A_t = delta_t + gamma lambda (1 - d_t) A_{t+1}``; returns ``(advantages, returns = A + V)``.
    """
    steps = rewards.shape[0]
    advantages = np.zeros_like(values, dtype=np.float64)
    next_values = np.asarray(last_values, dtype=np.float64)
    last_gae = np.zeros_like(next_values)
    for t in reversed(range(steps)):
        nonterminal = 1.0 - dones[t].astype(np.float64)
        delta = rewards[t] + gamma * next_values * nonterminal - values[t]
        last_gae = delta + gamma * gae_lambda * nonterminal * last_gae
        advantages[t] = last_gae
        next_values = values[t]
    return advantages, advantages + values

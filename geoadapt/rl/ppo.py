"""Proximal Policy Optimisation (clipped surrogate, GAE) over a vectorised CarGoal, for any policy module.

One iteration reads top to bottom in ``_train``, in the manner of CleanRL's ``ppo_continuous_action.py``:
:func:`collect_rollout` takes ``num_envs x num_steps`` timesteps from a rollout stream (:mod:`geoadapt.rollout`:
the vector env here, or a remote worker's) with :class:`PolicySampler` and computes values and log-probs in one
batched pass, :func:`compute_gae` gives the generalised advantage estimates, and :func:`ppo_update` runs
``epochs`` passes of ``minibatches`` minibatches of the clipped objective (:func:`ppo_loss`) with a value loss and
an entropy bonus, Adam and gradient-norm clipping; :func:`update_metrics` reports it. The rollout's parts are in
:mod:`geoadapt.rl.ppo_rollout`, the update's in :mod:`geoadapt.rl.ppo_update`, the settings in
:mod:`geoadapt.rl.ppo_config`.

The policy is any ``nn.Module`` with ``distribution(obs) -> torch.distributions.Distribution``; only its
parameters with ``requires_grad=True`` are optimised, so frozen base policies inside an adapter stay frozen;
modules' train/eval modes are left as the caller set them (a frozen base stays in eval mode).
The value function is a separate network (default :class:`ValueNet`, a fresh tanh MLP with its own
observation normaliser).

The vector env autoresets in ``SAME_STEP`` mode: an episode cut by the time limit is bootstrapped from
``info["final_obs"]`` (``r += gamma * V(s_final)``, as Stable-Baselines3 does), a terminated one is not.

Determinism: the env is reset with ``seed``, and action noise, minibatch permutations and the default value
net's initial weights come from ``torch.Generator`` objects seeded from ``seed``; no global random state is
read or changed, so the same policy, config and seed give the same numbers.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
import torch
from gymnasium.vector import VectorEnv
from torch import nn

from geoadapt.kernels import adam
from geoadapt.policies.mlp import RunningNorm, init_linear_, mlp
from geoadapt.rl.ppo_config import PPOConfig
from geoadapt.rl.ppo_rollout import PolicySampler, collect_rollout, compute_gae, no_distribution_validation
from geoadapt.rl.ppo_update import ppo_update, update_metrics
from geoadapt.rollout import Rollout, RolloutStream


@dataclass
class PPOResult:
    """What :func:`train_ppo` returns: env steps taken, one metrics dict per update, wall time (s), and the
    process CPU time (s; unlike wall time, barely affected by other processes sharing the cores)."""

    env_steps: int
    history: list[dict[str, float]] = field(default_factory=list)
    wall_s: float = 0.0
    cpu_s: float = 0.0


class ValueNet(nn.Module):
    """State-value network ``obs -> norm -> tanh MLP -> scalar`` with its own observation normaliser."""

    def __init__(self, obs_dim: int, hidden: tuple[int, ...] = (64, 64), generator: torch.Generator | None = None):
        super().__init__()
        self.obs_norm = RunningNorm(obs_dim)
        self.body = mlp((obs_dim, *hidden))
        self.out = nn.Linear(hidden[-1] if hidden else obs_dim, 1)
        # CleanRL's initialisation: orthogonal, gain sqrt(2) in the body, 1 at the output.
        generator = generator if generator is not None else torch.Generator().manual_seed(0)
        for layer in self.body:
            if isinstance(layer, nn.Linear):
                init_linear_(layer, 2**0.5, generator)
        init_linear_(self.out, 1.0, generator)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.out(self.body(self.obs_norm(obs))).squeeze(-1)



def _trainable(modules: Iterable[nn.Module]) -> list[nn.Parameter]:
    seen: set[int] = set()
    params = []
    for module in modules:
        for p in module.parameters():
            if p.requires_grad and id(p) not in seen:
                seen.add(id(p))
                params.append(p)
    return params


def train_ppo(
    policy: nn.Module,
    env: VectorEnv | RolloutStream,
    config: PPOConfig,
    seed: int,
    *,
    value_net: nn.Module | None = None,
    on_update: Callable[[dict[str, float], int], None] | None = None,
) -> PPOResult:
    """Train ``policy`` in place with PPO on ``env`` for ``config.total_env_steps`` env steps.

    ``env`` is a vector env with ``SAME_STEP`` autoreset (``info["final_obs"]``), reset here with ``seed``, or a
    rollout stream already opened with ``seed`` (:mod:`geoadapt.rollout`: a local or remote source); its
    ``num_envs`` sets the rollout width (``config.num_envs`` is what callers build it with).
    ``on_update(metrics, env_steps)`` is called after every update with ``train/...`` metrics. Returns a
    :class:`PPOResult`.
    """
    stream = Rollout(env, seed) if isinstance(env, VectorEnv) else env
    with no_distribution_validation():
        return _train(policy, stream, config, seed, value_net, on_update)


def _iterations(config: PPOConfig, num_envs: int) -> int:
    batch = num_envs * config.num_steps
    if batch % config.minibatches:
        raise ValueError(f"minibatches={config.minibatches} must divide num_envs * num_steps = {batch}")
    iterations = config.total_env_steps // batch  # whole rollouts within the budget, never beyond it
    if iterations < 1:
        raise ValueError(f"total_env_steps={config.total_env_steps} is less than one rollout ({batch} env steps)")
    return iterations


def _obs_norms(*modules: nn.Module) -> list[RunningNorm]:
    norms = [m.obs_norm for m in modules if isinstance(getattr(m, "obs_norm", None), RunningNorm)]
    return list({id(n): n for n in norms}.values())


def _train(
    policy: nn.Module,
    stream: RolloutStream,
    config: PPOConfig,
    seed: int,
    value_net: nn.Module | None,
    on_update: Callable[[dict[str, float], int], None] | None,
) -> PPOResult:
    start_time, start_cpu = time.perf_counter(), time.process_time()
    iterations = _iterations(config, stream.num_envs)
    gen = torch.Generator().manual_seed(int(seed))
    if value_net is None:
        value_net = ValueNet(int(np.prod(stream.obs_shape)), generator=torch.Generator().manual_seed(int(seed) + 1))
    params = _trainable((policy, value_net))
    if not params:
        raise ValueError("the policy and value net have no trainable parameters")
    optimizer = adam(params, lr=config.lr, eps=config.adam_eps)
    norms = _obs_norms(policy, value_net)
    actor = PolicySampler(policy, gen)
    result = PPOResult(env_steps=0)
    for iteration in range(iterations):
        lr_now = config.lr * (1.0 - iteration / iterations) if config.anneal_lr else config.lr
        for group in optimizer.param_groups:
            group["lr"] = lr_now
        rollout_start = time.perf_counter()
        rollout = collect_rollout(stream, actor, value_net, config.num_steps, config.gamma)
        rollout_s = time.perf_counter() - rollout_start
        result.env_steps += rollout.size
        advantages, returns = compute_gae(rollout.rewards, rollout.values, rollout.dones, rollout.last_values,
                                          config.gamma, config.gae_lambda)
        stats = ppo_update(policy, value_net, optimizer, params, rollout, advantages, returns, gen, config)
        if config.update_obs_norm:
            # After the update, so that each update's ratio starts at exactly 1 (the rollout's normaliser).
            for norm in norms:
                norm.update(rollout.obs.reshape(rollout.size, -1))
        metrics = update_metrics(rollout, returns, stats, lr_now)
        metrics.update({
            "train/env_steps": float(result.env_steps),
            "train/iteration": float(iteration + 1),
            "train/early_stop": float(stats.stopped_early),
            "train/skipped_nonfinite": float(stats.skipped),
            "train/rollout_s": rollout_s,
            "train/env_steps_per_s": result.env_steps / (time.perf_counter() - start_time),
        })
        result.history.append(metrics)
        if on_update is not None:
            on_update(metrics, result.env_steps)
    result.wall_s = time.perf_counter() - start_time
    result.cpu_s = time.process_time() - start_cpu
    return result

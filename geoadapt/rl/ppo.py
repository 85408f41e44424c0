"""Proximal Policy Optimisation (clipped surrogate, GAE) over a vectorised CarGoal, for any policy module.

One iteration reads top to bottom in ``_train``, in the manner of CleanRL's ``ppo_continuous_action.py``:
:func:`collect_rollout` takes ``num_envs x num_steps`` timesteps from a rollout stream (:mod:`geoadapt.rollout`:
the vector env here, or a remote worker's) with :class:`PolicySampler` and computes values and log-probs in one
batched pass, :func:`compute_gae` gives the generalised advantage estimates, and :func:`ppo_update` runs
``epochs`` passes of ``minibatches`` minibatches of the clipped objective (:func:`ppo_loss`) with a value loss and
an entropy bonus, Adam and gradient-norm clipping; :func:`update_metrics` reports it.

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

import math
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from gymnasium.vector import VectorEnv
from torch import nn
from torch.distributions import Distribution, Independent, Normal

from geoadapt.policies.mlp import RunningNorm, init_linear_, mlp
from geoadapt.rollout import Episodes, Rollout, RolloutStream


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


def ppo_loss(
    new_logprob: torch.Tensor,
    old_logprob: torch.Tensor,
    advantages: torch.Tensor,
    new_values: torch.Tensor,
    old_values: torch.Tensor,
    returns: torch.Tensor,
    entropy: torch.Tensor,
    config: PPOConfig,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The PPO objective on one minibatch (to minimise), and its parts.

    Clipped surrogate (Schulman et al. 2017, eq. 7) with ``r = exp(log pi - log pi_old)``:
    ``L_clip = -mean(min(r A, clip(r, 1 - eps, 1 + eps) A))``; value loss
    ``L_v = 0.5 mean(max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2))`` (or the plain squared
    error without ``clip_vloss``); total ``L_clip - ent_coef * mean(H) + vf_coef * L_v``. ``advantages``
    are normalised here when ``config.norm_adv``.
    """
    if config.norm_adv and advantages.numel() > 1:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    log_ratio = new_logprob - old_logprob
    ratio = log_ratio.exp()
    pg_loss = torch.max(-advantages * ratio, -advantages * ratio.clamp(1.0 - config.clip, 1.0 + config.clip)).mean()
    if config.clip_vloss:
        v_clipped = old_values + (new_values - old_values).clamp(-config.clip, config.clip)
        v_loss = 0.5 * torch.max((new_values - returns) ** 2, (v_clipped - returns) ** 2).mean()
    else:
        v_loss = 0.5 * ((new_values - returns) ** 2).mean()
    entropy_mean = entropy.mean()
    loss = pg_loss + config.vf_coef * v_loss
    if config.ent_coef:
        loss = loss - config.ent_coef * entropy_mean
    with torch.no_grad():
        approx_kl = ((ratio - 1.0) - log_ratio).mean()  # the low-variance estimator k3
        clip_frac = ((ratio - 1.0).abs() > config.clip).float().mean()
    parts = {"policy_loss": pg_loss, "value_loss": v_loss, "entropy": entropy_mean, "approx_kl": approx_kl,
             "clip_frac": clip_frac}
    return loss, parts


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


def _entropy(dist: Distribution, logp: torch.Tensor) -> torch.Tensor:
    """Per-sample entropy: exact where the distribution implements it, else the Monte-Carlo estimate
    ``-log pi(a|s)`` at the rollout's actions (mixtures such as soft switching have no closed form)."""
    try:
        return dist.entropy()
    except NotImplementedError:
        return -logp


def _trainable(modules: Iterable[nn.Module]) -> list[nn.Parameter]:
    seen: set[int] = set()
    params = []
    for module in modules:
        for p in module.parameters():
            if p.requires_grad and id(p) not in seen:
                seen.add(id(p))
                params.append(p)
    return params


def _adam(params: list[nn.Parameter], config: PPOConfig) -> torch.optim.Adam:
    """Adam, fused into one kernel where this torch supports it on these tensors (4x faster on CPU)."""
    try:
        return torch.optim.Adam(params, lr=config.lr, eps=config.adam_eps, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=config.lr, eps=config.adam_eps, foreach=True)


@contextmanager
def _no_distribution_validation() -> Iterator[None]:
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
        with torch.no_grad(), _no_distribution_validation():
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


@dataclass
class UpdateStats:
    """What one update did: the minibatch means of the loss parts, the last gradient norm, the minibatches
    skipped as non-finite, and whether the target KL stopped it early."""

    means: dict[str, float]
    grad_norm: float
    skipped: int
    stopped_early: bool


def ppo_update(policy: nn.Module, value_net: nn.Module, optimizer: torch.optim.Optimizer,
               params: list[nn.Parameter], rollout: RolloutBatch, advantages: np.ndarray, returns: np.ndarray,
               generator: torch.Generator, config: PPOConfig) -> UpdateStats:
    """``config.epochs`` passes of ``config.minibatches`` minibatches of the clipped objective (:func:`ppo_loss`)
    over the flattened rollout, with gradient-norm clipping; a non-finite minibatch keeps the weights."""
    batch = rollout.size
    minibatch = batch // config.minibatches
    b_obs = rollout.obs.reshape(batch, -1)
    b_act = rollout.actions.reshape(batch, *rollout.actions.shape[2:])
    b_logp = rollout.logp.reshape(batch)
    b_val = torch.as_tensor(rollout.values.reshape(batch), dtype=torch.float32)
    b_adv = torch.as_tensor(advantages.reshape(batch), dtype=torch.float32)
    b_ret = torch.as_tensor(returns.reshape(batch), dtype=torch.float32)
    sums: dict[str, float] = {}
    n_minibatches, grad_norm, skipped, stopped_early = 0, 0.0, 0, False
    for _ in range(config.epochs):
        perm = torch.randperm(batch, generator=generator)
        for start in range(0, batch, minibatch):
            idx = perm[start:start + minibatch]
            dist = policy.distribution(b_obs[idx])
            new_logp = dist.log_prob(b_act[idx])
            loss, parts = ppo_loss(new_logp, b_logp[idx], b_adv[idx], value_net(b_obs[idx]), b_val[idx],
                                   b_ret[idx], _entropy(dist, new_logp), config)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = float(nn.utils.clip_grad_norm_(params, config.max_grad_norm))
            if math.isfinite(grad_norm):
                optimizer.step()
            else:  # a diverged minibatch: keep the weights, report it, never crash
                skipped += 1
            for key, value in (("loss", loss), *parts.items()):
                sums[key] = sums.get(key, 0.0) + float(value.detach())
            n_minibatches += 1
        if config.target_kl is not None and float(parts["approx_kl"]) > config.target_kl:
            stopped_early = True
            break
    return UpdateStats({k: v / n_minibatches for k, v in sums.items()}, grad_norm, skipped, stopped_early)


def _mean(values: np.ndarray) -> float:
    return float(np.mean(values)) if len(values) else float("nan")


def update_metrics(rollout: RolloutBatch, returns: np.ndarray, stats: UpdateStats, lr: float) -> dict[str, float]:
    """The ``train/...`` metrics of one update: its losses, the value fit, and the rollout's episodes."""
    b_ret = torch.as_tensor(returns.reshape(rollout.size), dtype=torch.float32)
    b_val = torch.as_tensor(rollout.values.reshape(rollout.size), dtype=torch.float32)
    var_ret = float(b_ret.var())
    explained = float("nan") if var_ret == 0 else 1.0 - float((b_ret - b_val).var()) / var_ret
    episodes = rollout.episodes
    metrics = {f"train/{k}": v for k, v in stats.means.items()}
    metrics.update({
        "train/explained_variance": explained,
        "train/grad_norm": stats.grad_norm,
        "train/lr": lr,
        "train/episodes": float(len(episodes)),
        "train/episode_return": _mean(episodes.returns),
        "train/episode_length": _mean(episodes.lengths),
        "train/success_rate": _mean(episodes.success),
    })
    return metrics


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
    with _no_distribution_validation():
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
    optimizer = _adam(params, config)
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

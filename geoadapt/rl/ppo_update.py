"""PPO's update: the clipped objective on one minibatch (:func:`ppo_loss`), the epochs of minibatches over a
rollout (:func:`ppo_update`) and the ``train/...`` metrics of one update (:func:`update_metrics`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.distributions import Distribution

from geoadapt.rl.ppo_config import PPOConfig
from geoadapt.rl.ppo_rollout import RolloutBatch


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


def _entropy(dist: Distribution, logp: torch.Tensor) -> torch.Tensor:
    """Per-sample entropy: exact where the distribution implements it, else the Monte-Carlo estimate
    ``-log pi(a|s)`` at the rollout's actions (mixtures such as soft switching have no closed form)."""
    try:
        return dist.entropy()
    except NotImplementedError:
        return -logp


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

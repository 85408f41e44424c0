"""Training one base policy: a seeded Gaussian MLP, PPO on its goal, and a 200-episode measurement.

Three settings differ from the generic :class:`~geoadapt.rl.ppo_config.PPOConfig` defaults, all measured on CarGoal
(goal (30, 0), 200k env steps, success over 200 deterministic episodes):

* training episodes are cut at 200 timesteps (``TRAIN_MAX_EPISODE_STEPS``; a good policy needs ~55) and
  bootstrapped, so a car stuck early (standing still, or stopped just past the goal) does not fill rollouts
  with 1000 useless timesteps. The objective is unchanged (truncation is bootstrapped from the value of the
  last observation); evaluation uses the env's own 1000-step limit. With 1000-step episodes and gamma 0.96,
  four seeds reached 30-87%; with the cut, 95-97%.
* ``gamma = 0.99`` (a 8 s horizon at 12.5 Hz rather than 2 s), which values the +10 success bonus from
  further away: with the cut as well, 100% on every seed tried.
* 64 cars x 16 steps per rollout instead of 16 x 64 (the same 1024 transitions and minibatches): the
  pymunk-batched env steps 64 cars for little more than the cost of 16, so training takes ~25% less CPU;
  100% on all three base goals (seed 0) and on (30, 0) with seeds 1 and 2.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import torch

from geoadapt.evaluation import PolicyActor, evaluate
from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig
from geoadapt.policies.store import StoreEntry
from geoadapt.rl.ppo import train_ppo
from geoadapt.rl.ppo_config import PPOConfig
from geoadapt.tasks import DEFAULT_TASK, Goal, Task, get_task

BASE_PPO_CONFIG = PPOConfig(**get_task(DEFAULT_TASK).base_ppo)  # CarGoal's (each task declares its own)
TRAIN_MAX_EPISODE_STEPS = get_task(DEFAULT_TASK).train_steps
EVAL_EPISODES = 200
EVAL_SEED = 10_000


def init_policy_(policy: GaussianMLPPolicy, generator: torch.Generator) -> GaussianMLPPolicy:
    """Re-draw a :class:`GaussianMLPPolicy`'s weights from ``generator`` (same scheme as its constructor:
    orthogonal, gain sqrt(2) in the body and 0.01 at the head, zero biases), for seeded initialisation."""
    return policy.reinit_(generator)


def seeded_policy(config: PolicyConfig | None, seed: int, task: str | Task = DEFAULT_TASK) -> GaussianMLPPolicy:
    """A fresh policy whose initial weights depend only on ``seed``; ``config`` None: the default architecture at
    ``task``'s sizes."""
    config = config if config is not None else PolicyConfig.of_task(get_task(task, require=False))
    return init_policy_(GaussianMLPPolicy(config), torch.Generator().manual_seed(int(seed)))


def base_ppo_config(task: str | Task = DEFAULT_TASK) -> PPOConfig:
    """The PPO settings a task's base policies are trained with (``Task.base_ppo`` over the defaults)."""
    return PPOConfig(**get_task(task).base_ppo)


def train_base_policy(
    goal: Goal,
    seed: int,
    steps: int | None = None,
    *,
    task: str | Task = DEFAULT_TASK,
    ppo: PPOConfig | None = None,
    policy_config: PolicyConfig | None = None,
    policy: GaussianMLPPolicy | None = None,
    eval_episodes: int = EVAL_EPISODES,
    on_update: Callable[[dict[str, float], int], None] | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> StoreEntry:
    """Train a base policy of ``task`` for ``goal`` with PPO (the task's settings, ``ppo`` to override) for
    ``steps`` env steps (None: the settings' budget), then measure its success rate over ``eval_episodes``
    deterministic episodes (:func:`geoadapt.evaluation.evaluate`, seed 10000). ``policy``: the (seeded) policy to
    train in place, for callers that watch it during training (default: :func:`seeded_policy` of ``seed``).
    ``env_kwargs``: the task's parameters (``Task.env_kwargs``) for training and the measurement alike (a tighter
    time limit among them also cuts the training episodes)."""
    spec = get_task(task)
    ppo = ppo or base_ppo_config(spec)
    config = replace(ppo, total_env_steps=int(steps if steps is not None else ppo.total_env_steps))
    env_kwargs = dict(env_kwargs or {})
    limit = min(spec.train_steps, int(env_kwargs.get("max_episode_steps") or spec.train_steps))
    env = spec.make_vec(config.num_envs, goal=goal, **{**env_kwargs, "max_episode_steps": limit})
    if policy is None:
        policy = seeded_policy(policy_config or PolicyConfig.of_task(spec), seed)
    result = train_ppo(policy, env, config, seed, on_update=on_update)
    recorded_env = spec.env_config(env, config.num_envs)
    env.close()
    policy.freeze()
    scores = evaluate(PolicyActor(policy), goal, episodes=eval_episodes, seed=EVAL_SEED, task=spec, **env_kwargs)
    return StoreEntry(
        name=spec.goal_name(goal),
        goal=tuple(float(v) for v in goal),
        seed=int(seed),
        policy=policy,
        env=recorded_env,
        ppo=config.to_dict(),
        env_steps=result.env_steps,
        success_rate=scores["eval/success_rate"],
        eval_episodes=int(eval_episodes),
        mean_return=scores["eval/mean_return"],
        extra={"eval_seed": EVAL_SEED, "train_wall_s": round(result.wall_s, 3),
               "train_cpu_s": round(result.cpu_s, 3),
               "final_train_success_rate": result.history[-1]["train/success_rate"]},
    )

"""Training one base policy: a seeded Gaussian MLP, PPO on its goal, and a 200-episode measurement.

Three settings differ from the generic :class:`~geoadapt.rl.ppo.PPOConfig` defaults, all measured on CarGoal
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
from dataclasses import asdict, replace
from typing import Any

import gymnasium as gym
import torch

from geoadapt.envs import ENV_ID, MAX_EPISODE_STEPS
from geoadapt.evaluation import PolicyActor, evaluate
from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig
from geoadapt.policies.store import StoreEntry
from geoadapt.rl.ppo import PPOConfig, train_ppo
from geoadapt.tasks import Goal, goal_name

BASE_PPO_CONFIG = PPOConfig(gamma=0.99, num_envs=64, num_steps=16)
TRAIN_MAX_EPISODE_STEPS = 200
EVAL_EPISODES = 200
EVAL_SEED = 10_000


def init_policy_(policy: GaussianMLPPolicy, generator: torch.Generator) -> GaussianMLPPolicy:
    """Re-draw a :class:`GaussianMLPPolicy`'s weights from ``generator`` (same scheme as its constructor:
    orthogonal, gain sqrt(2) in the body and 0.01 at the head, zero biases), for seeded initialisation."""
    return policy.reinit_(generator)


def seeded_policy(config: PolicyConfig | None, seed: int) -> GaussianMLPPolicy:
    """A fresh policy whose initial weights depend only on ``seed``."""
    return init_policy_(GaussianMLPPolicy(config), torch.Generator().manual_seed(int(seed)))


def env_config(env: Any, num_envs: int) -> dict[str, Any]:
    """The training env's configuration as recorded in a manifest entry."""
    return {
        "id": ENV_ID,
        "num_envs": int(num_envs),
        "max_episode_steps": env.max_episode_steps,
        "eval_max_episode_steps": MAX_EPISODE_STEPS,
        "frame_skip": env.frame_skip,
        "goal_radius": env.goal_radius,
        "arena_half_size": env.arena_half_size,
        "start_radius": env.start_radius,
        "reward_weights": asdict(env.reward_weights),
        "car_params": asdict(env.params),
    }


def train_base_policy(
    goal: Goal,
    seed: int,
    steps: int = BASE_PPO_CONFIG.total_env_steps,
    *,
    ppo: PPOConfig = BASE_PPO_CONFIG,
    policy_config: PolicyConfig | None = None,
    eval_episodes: int = EVAL_EPISODES,
    on_update: Callable[[dict[str, float], int], None] | None = None,
) -> StoreEntry:
    """Train a base policy for ``goal`` with PPO for ``steps`` env steps, then measure its success rate over
    ``eval_episodes`` deterministic episodes (:func:`geoadapt.evaluation.evaluate`, seed 10000)."""
    config = replace(ppo, total_env_steps=int(steps))
    env = gym.make_vec(ENV_ID, num_envs=config.num_envs, goal=goal, max_episode_steps=TRAIN_MAX_EPISODE_STEPS)
    policy = seeded_policy(policy_config, seed)
    result = train_ppo(policy, env, config, seed, on_update=on_update)
    recorded_env = env_config(env, config.num_envs)
    env.close()
    policy.freeze()
    scores = evaluate(PolicyActor(policy), goal, episodes=eval_episodes, seed=EVAL_SEED)
    return StoreEntry(
        name=goal_name(goal),
        goal=(float(goal[0]), float(goal[1])),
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

"""Sawyer reach base policies: a seeded Gaussian MLP, PPO on its goal, a 200-episode measurement, the store.

The same recipe as CarGoal's (:mod:`geoadapt.rl.base_policies`) on :class:`~geoadapt.envs.sawyer.
SawyerReachVectorEnv`: the policy's initial weights depend only on the seed, PPO trains it for a budget of env
steps, and the frozen policy's success rate is measured over 200 deterministic episodes from seed 10000 (one
episode per sub-env, :func:`evaluate_sawyer`). :data:`SAWYER_PPO_CONFIG` holds the settings that train every
base goal to the bar (its comment says what was measured).

Retrain the shipped store (``geoadapt/data/sawyer_reach``)::

    python -m geoadapt.rl.sawyer_bases --out geoadapt/data/sawyer_reach
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from geoadapt.envs.sawyer import (
    ACT_DIM,
    BASE_AZIMUTHS_DEG,
    BASE_GOALS,
    OBS_DIM,
    SAWYER_ENV_ID,
    SawyerReachVectorEnv,
    check_goal,
    goal_at,
)
from geoadapt.evaluation import PolicyActor, _Deterministic, _switches
from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig
from geoadapt.policies.store import StoreEntry, save_store
from geoadapt.rl.ppo import PPOConfig, train_ppo
from geoadapt.rollout import Rollout

SAWYER_POLICY_CONFIG = PolicyConfig(obs_dim=OBS_DIM, act_dim=ACT_DIM)
#: PPO for a Sawyer base: CarGoal's base settings (gamma 0.99, 64 arms x 16 steps per rollout, lr 2e-3 annealed,
#: 10 epochs x 2 minibatches) on the env's own 150-step episodes, 200k env steps. Measured (success over
#: deterministic episodes from seed 10000): 200k steps gave 200/200 on each of the three base goals (seed 0,
#: about 55 s of one core each, episodes of ~15-19 steps); 30,720 steps already gave 98-100% over 100 episodes on
#: the 90-degree goal and on the target for seeds 0, 1 and 2 (about 10 s each). The 200k budget buys sharper
#: policies (action std ~0.4) and margin.
SAWYER_PPO_CONFIG = PPOConfig(total_env_steps=200_000, gamma=0.99, num_envs=64, num_steps=16)
EVAL_EPISODES = 200
EVAL_SEED = 10_000


def default_sawyer_store_path() -> Path:
    """The Sawyer store shipped inside the package: ``geoadapt/data/sawyer_reach``."""
    return Path(__file__).resolve().parent.parent / "data" / "sawyer_reach"


def sawyer_goal_name(goal: Sequence[float]) -> str:
    """A stable, filesystem-safe name: ``az90`` for a goal on the goal circle at a whole azimuth in degrees,
    else its coordinates in millimetres, e.g. ``goal_m375_650_250``."""
    g = check_goal(goal)
    az = math.degrees(math.atan2(g[1], g[0]))
    if abs(az - round(az)) < 1e-9 and math.dist(g, goal_at(round(az))) < 1e-9:
        return f"az{round(az)}"
    return "goal_" + "_".join(f"{round(v * 1000):d}".replace("-", "m") for v in g)


def seeded_policy(config: PolicyConfig | None, seed: int) -> GaussianMLPPolicy:
    """A fresh Sawyer policy whose initial weights depend only on ``seed``."""
    return GaussianMLPPolicy(config or SAWYER_POLICY_CONFIG).reinit_(torch.Generator().manual_seed(int(seed)))


def evaluate_sawyer(actor: Any, goal: Sequence[float], episodes: int = 100, seed: int = EVAL_SEED,
                    **env_kwargs: Any) -> dict[str, Any]:
    """Score ``actor`` (``act(obs) -> actions``, deterministic) on ``goal`` as
    :func:`geoadapt.evaluation.evaluate` scores CarGoal: ``episodes`` arms reset together with ``seed``, the
    first episode of each scored. Returns ``eval/success_rate``, ``eval/mean_return``, ``eval/switch_rate``,
    ``eval/mean_episode_length``, ``eval/episodes``."""
    rollout = Rollout(SawyerReachVectorEnv(num_envs=int(episodes), goal=goal, **env_kwargs), seed)
    wrapped = _Deterministic(actor)
    segment = rollout.first_episodes(wrapped)
    rollout.close()
    scored = segment.episodes
    returns, lengths, success = (np.empty(episodes, dtype=a.dtype) for a in (scored.returns, scored.lengths,
                                                                              scored.success))
    returns[scored.car], lengths[scored.car], success[scored.car] = scored.returns, scored.lengths, scored.success
    switches = _switches(wrapped.choices, lengths)
    decisions_after_first = max(int(lengths.sum()) - episodes, 1)
    return {
        "eval/success_rate": float(success.mean()),
        "eval/mean_return": float(returns.mean()),
        "eval/switch_rate": float(switches / decisions_after_first) if switches is not None else 0.0,
        "eval/mean_episode_length": float(lengths.mean()),
        "eval/episodes": int(episodes),
    }


def sawyer_env_config(env: SawyerReachVectorEnv, num_envs: int) -> dict[str, Any]:
    """The training env's configuration as recorded in a manifest entry."""
    return {
        "id": SAWYER_ENV_ID,
        "num_envs": int(num_envs),
        "max_episode_steps": env.max_episode_steps,
        "eval_max_episode_steps": env.max_episode_steps,
        "frame_skip": env.frame_skip,
        "hand_init_radius": env.hand_init_radius,
        "hand_init_dz": env.hand_init_dz,
        "settle_frames": env.settle_frames,
        "reward_weights": asdict(env.reward_weights),
    }


def train_sawyer_base_policy(
    goal: Sequence[float],
    seed: int,
    steps: int = SAWYER_PPO_CONFIG.total_env_steps,
    *,
    ppo: PPOConfig = SAWYER_PPO_CONFIG,
    policy_config: PolicyConfig | None = None,
    eval_episodes: int = EVAL_EPISODES,
    on_update: Callable[[dict[str, float], int], None] | None = None,
    **env_kwargs: Any,
) -> StoreEntry:
    """Train a Sawyer base policy for ``goal`` with PPO for ``steps`` env steps (``ppo.num_envs`` arms), then
    measure its success rate over ``eval_episodes`` deterministic episodes (:func:`evaluate_sawyer`, seed
    10000). ``env_kwargs`` go to :class:`SawyerReachVectorEnv` for training and evaluation alike."""
    goal = check_goal(goal)
    config = replace(ppo, total_env_steps=int(steps))
    env = SawyerReachVectorEnv(num_envs=config.num_envs, goal=goal, **env_kwargs)
    policy = seeded_policy(policy_config, seed)
    result = train_ppo(policy, env, config, seed, on_update=on_update)
    recorded_env = sawyer_env_config(env, config.num_envs)
    env.close()
    policy.freeze()
    scores = evaluate_sawyer(PolicyActor(policy), goal, episodes=eval_episodes, seed=EVAL_SEED, **env_kwargs)
    return StoreEntry(
        name=sawyer_goal_name(goal),
        goal=goal,
        seed=int(seed),
        policy=policy,
        env=recorded_env,
        ppo=config.to_dict(),
        env_steps=result.env_steps,
        success_rate=scores["eval/success_rate"],
        eval_episodes=int(eval_episodes),
        mean_return=scores["eval/mean_return"],
        extra={"eval_seed": EVAL_SEED, "eval_mean_episode_length": scores["eval/mean_episode_length"],
               "train_wall_s": round(result.wall_s, 3), "train_cpu_s": round(result.cpu_s, 3),
               "final_train_success_rate": result.history[-1]["train/success_rate"]},
    )


def train_sawyer_base_policies(
    out: str | Path | None = None,
    goals: Sequence[Sequence[float]] = BASE_GOALS,
    seed: int = 0,
    steps: int = SAWYER_PPO_CONFIG.total_env_steps,
    *,
    ppo: PPOConfig = SAWYER_PPO_CONFIG,
    log: Callable[[str], None] | None = None,
) -> list[StoreEntry]:
    """Train one base per goal (seed ``seed`` each) and save them as a store at ``out`` (default: the shipped
    Sawyer store)."""
    entries = []
    for goal in goals:
        entry = train_sawyer_base_policy(goal, seed, steps, ppo=ppo)
        entries.append(entry)
        if log is not None:
            log(f"{entry.name}: success {entry.success_rate:.3f} over {entry.eval_episodes} episodes, "
                f"{entry.env_steps} env steps, {entry.extra['train_wall_s']:.0f} s")
    save_store(out if out is not None else default_sawyer_store_path(), entries)
    return entries


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Train the Sawyer reach base policies and save their store.")
    parser.add_argument("--out", default=str(default_sawyer_store_path()))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=SAWYER_PPO_CONFIG.total_env_steps)
    parser.add_argument("--azimuths", type=float, nargs="+", default=list(BASE_AZIMUTHS_DEG),
                        help="base goal azimuths in degrees on the goal circle")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    goals = [goal_at(a) for a in args.azimuths]
    entries = train_sawyer_base_policies(args.out, goals, args.seed, args.steps,
                                         log=lambda s: print(s, file=sys.stderr, flush=True))
    print(json.dumps([{"name": e.name, "goal": list(e.goal), "success_rate": e.success_rate,
                       "env_steps": e.env_steps, "train_wall_s": e.extra["train_wall_s"]} for e in entries]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

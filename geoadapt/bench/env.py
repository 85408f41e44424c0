"""``geoadapt bench env``: env steps/s and physics steps/s of CarGoal, and the expert's success rate."""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

from geoadapt.commands._args import positive_int
from geoadapt.envs import ENV_ID, CarGoalEnv
from geoadapt.expert import expert_action
from geoadapt.tasks import BASE_GOALS, TARGET_GOAL


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=positive_int, default=20000, help="env steps for the single-env timings")
    p.add_argument("--vector-steps", type=positive_int, default=300, help="env steps for each vector timing")
    p.add_argument("--episodes", type=positive_int, default=200, help="expert episodes per goal")
    p.add_argument("--seed", type=int, default=0)


def _time_single(env: gym.Env, steps: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    actions = rng.uniform([-1, 0, 0], [1, 1, 1], size=(1000, 3)).astype(np.float32)
    env.reset(seed=seed)
    start = time.perf_counter()
    for t in range(steps):
        _, _, terminated, truncated, _ = env.step(actions[t % 1000])
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def _time_vector(num_envs: int, steps: int, seed: int) -> float:
    env = gym.make_vec(ENV_ID, num_envs=num_envs)
    rng = np.random.default_rng(seed)
    actions = rng.uniform([-1, 0, 0], [1, 1, 1], size=(50, num_envs, 3)).astype(np.float32)
    env.reset(seed=seed)
    start = time.perf_counter()
    for t in range(steps):
        env.step(actions[t % 50])
    return steps * num_envs / (time.perf_counter() - start)


def expert_success(goal: tuple[float, float], episodes: int, seed: int) -> float:
    env = gym.make_vec(ENV_ID, num_envs=episodes, goal=goal)
    obs, _ = env.reset(seed=seed)
    done = np.zeros(episodes, bool)
    success = np.zeros(episodes, bool)
    while not done.all():
        obs, _, terminated, truncated, info = env.step(expert_action(obs, np.asarray(goal)))
        ended = (terminated | truncated) & ~done
        success[ended] = info["is_success"][ended]
        done |= terminated | truncated
    return float(success.mean())


def run(args: argparse.Namespace) -> dict:
    frame_skip = CarGoalEnv().frame_skip
    result: dict = {"frame_skip": frame_skip, "physics_hz": 50}
    single_class = _time_single(CarGoalEnv(), args.steps, args.seed)
    single_make = _time_single(gym.make(ENV_ID), args.steps, args.seed)
    result["single_class"] = {"env_steps_per_s": single_class, "physics_steps_per_s": single_class * frame_skip}
    result["single_make"] = {"env_steps_per_s": single_make, "physics_steps_per_s": single_make * frame_skip}
    for n in (16, 64, 256):
        rate = _time_vector(n, args.vector_steps, args.seed)
        result[f"vector_{n}"] = {"env_steps_per_s": rate, "physics_steps_per_s": rate * frame_skip}
    result["expert_success_rate"] = {
        f"{g[0]:g},{g[1]:g}": expert_success(g, args.episodes, args.seed) for g in (*BASE_GOALS, TARGET_GOAL)
    }
    return result

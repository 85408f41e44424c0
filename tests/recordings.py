"""Recordings nobody here tuned, for the demo-source tests: a person at the wheel of CarGoal (noisy, late steering,
no knowledge of the expert), and Minari datasets made with Minari's own ``create_dataset_from_buffers``."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np

from geoadapt.envs import ENV_ID

#: A goal no shipped base was trained for (the bases' are 30 m away at 0, 90 and 180 degrees): 25 m at 127 degrees.
PERSON_GOAL = (-15.0, 20.0)


def person_episode(goal: tuple[float, float], seed: int, steer_noise: float = 0.15, deadband: float = 0.5,
                   delay: int = 4) -> dict[str, np.ndarray]:
    """One CarGoal episode driven as a person drives: they react to what they saw ``delay`` steps ago, steer only
    once the heading looks wrong by more than ``deadband`` rad (then at full lock until it looks right), with noise
    on the wheel; gas until a cruising speed, and the brake near the goal. Minari's episode arrays: T + 1
    observations, T actions, rewards, terminations, truncations."""
    env = gym.make(ENV_ID, goal=goal)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    observations, actions, rewards, terminations, truncations = [obs], [], [], [], []
    steering = 0.0
    while True:
        seen = observations[max(0, len(observations) - 1 - delay)]
        x, y, cos, sin, vx, vy = (float(v) for v in seen[:6])
        error = (np.arctan2(goal[1] - y, goal[0] - x) - np.arctan2(sin, cos) + np.pi) % (2 * np.pi) - np.pi
        if abs(error) > deadband:
            steering = float(np.sign(error))
        elif abs(error) < 0.1:
            steering = 0.0
        speed, distance = np.hypot(vx, vy), np.hypot(goal[0] - x, goal[1] - y)
        gas = 0.7 if speed < (12.0 if distance > 10.0 else 5.0) else 0.0
        brake = 0.5 if distance < 10.0 and speed > 6.0 else 0.0
        action = np.clip([steering + steer_noise * rng.standard_normal(), gas, brake], [-1, 0, 0], [1, 1, 1])
        obs, reward, terminated, truncated, _ = env.step(action.astype(np.float32))
        observations.append(obs)
        actions.append(action.astype(np.float32))
        rewards.append(reward)
        terminations.append(terminated)
        truncations.append(truncated)
        if terminated or truncated:
            env.close()
            return {"observations": np.array(observations), "actions": np.array(actions),
                    "rewards": np.array(rewards), "terminations": np.array(terminations),
                    "truncations": np.array(truncations)}


def minari_dataset(dataset_id: str, episodes: list[dict[str, Any]], env: Any = None, **kwargs: Any) -> Any:
    """A local Minari dataset of ``episodes`` (Minari's episode arrays), made with ``create_dataset_from_buffers``
    on ``env`` (a Gymnasium env or id; None: give ``observation_space`` and ``action_space``)."""
    import minari
    from minari.data_collector.episode_buffer import EpisodeBuffer

    buffers = [EpisodeBuffer(id=i, **ep) for i, ep in enumerate(episodes)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Minari's advice to name an author, an eval env, ...
        return minari.create_dataset_from_buffers(dataset_id, buffers, env=env, data_format="hdf5", **kwargs)

"""Stochastic rollouts of an adapter in the target env, as flat per-car time series (for AWR)."""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch

from geoadapt.adapters.base import Adapter
from geoadapt.envs import ENV_ID
from geoadapt.envs.cargoal import clip_action
from geoadapt.tasks import Goal


@dataclass
class Transitions:
    """Flat transitions ordered in time within each segment. ``terminal``: the episode ended there (no
    bootstrap); ``cut``: the segment ends there without termination (bootstrap from ``next_obs``)."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    terminal: np.ndarray
    cut: np.ndarray

    def __len__(self) -> int:
        return len(self.obs)

    @staticmethod
    def concat(parts: list[Transitions]) -> Transitions:
        return Transitions(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                             ("obs", "actions", "rewards", "next_obs", "terminal", "cut")))

    def tail(self, n: int) -> Transitions:
        return Transitions(self.obs[-n:], self.actions[-n:], self.rewards[-n:], self.next_obs[-n:],
                           self.terminal[-n:], self.cut[-n:])


class Roller:
    """A vector env on the target goal that keeps running across calls (episodes continue between rollouts)."""

    def __init__(self, goal: Goal, num_envs: int, seed: int) -> None:
        self.env = gym.make_vec(ENV_ID, num_envs=num_envs, goal=goal)
        self.obs, _ = self.env.reset(seed=int(seed))
        self.num_envs = num_envs
        self.ep_return = np.zeros(num_envs)
        self.gen = torch.Generator().manual_seed(int(seed) + 7)

    def collect(self, adapter: Adapter, steps: int) -> tuple[Transitions, list[float], list[bool]]:
        """``steps`` decisions per car with actions sampled from the adapter; also finished episodes'
        returns and successes."""
        n = self.num_envs
        cols = {k: [] for k in ("obs", "actions", "rewards", "next_obs", "terminal", "cut")}
        returns: list[float] = []
        successes: list[bool] = []
        for t in range(steps):
            action = adapter.sample(torch.as_tensor(self.obs, dtype=torch.float32), self.gen).numpy()
            action = clip_action(action).astype(np.float32)  # store the executed action (censored likelihood)
            next_obs, reward, terminated, truncated, info = self.env.step(action)
            done = terminated | truncated
            nxt = next_obs.copy()
            if done.any():
                nxt[done] = info["final_obs"][done]
            cut = (truncated & ~terminated) | (~done if t == steps - 1 else np.zeros(n, bool))
            for k, v in (("obs", self.obs), ("actions", action), ("rewards", reward), ("next_obs", nxt),
                         ("terminal", terminated), ("cut", cut)):
                cols[k].append(np.asarray(v))
            self.ep_return += reward
            for i in np.flatnonzero(done):
                returns.append(float(self.ep_return[i]))
                successes.append(bool(info["is_success"][i]))
            self.ep_return[done] = 0.0
            self.obs = next_obs
        # [T, N, ...] -> per-car sequences, car-major, so that each segment is contiguous in time.
        arrays = {k: np.swapaxes(np.stack(v), 0, 1).reshape(n * steps, *np.stack(v).shape[2:])
                  for k, v in cols.items()}
        return Transitions(arrays["obs"].astype(np.float32), arrays["actions"].astype(np.float32),
                           arrays["rewards"].astype(np.float32), arrays["next_obs"].astype(np.float32),
                           arrays["terminal"].astype(bool), arrays["cut"].astype(bool)), returns, successes

    def close(self) -> None:
        self.env.close()

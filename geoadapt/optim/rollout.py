"""Stochastic rollouts of an adapter in the target env, as flat per-car time series (for AWR), taken from a
rollout stream (:mod:`geoadapt.rollout`: a local vector env or a remote worker's)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from geoadapt.adapters.base import Adapter
from geoadapt.rollout import RolloutStream, Segment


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


class ClippedSampler:
    """AWR's rollout actor: one action per car sampled from the adapter with ``generator``, clipped to the action
    box (the executed action is stored, for the censored likelihood). Picklable for remote sources."""

    def __init__(self, adapter: Adapter, generator: torch.Generator) -> None:
        self.adapter, self.generator = adapter, generator

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        action = self.adapter.sample(torch.as_tensor(obs, dtype=torch.float32), self.generator).numpy()
        low, high = self.adapter.action_box  # NaN executes as 0, as the env clips it
        return np.clip(np.nan_to_num(np.asarray(action, dtype=np.float64), nan=0.0), low, high).astype(np.float32)


def segment_transitions(segment: Segment) -> Transitions:
    """A rollout as per-car sequences, car-major, so that each car's segment is contiguous in time; the last
    step of every car is a cut unless its episode terminated there."""
    cut = segment.cut.copy()
    cut[-1] |= ~segment.dones[-1]

    def flat(a: np.ndarray) -> np.ndarray:  # [T, N, ...] -> [N * T, ...]
        return np.swapaxes(a, 0, 1).reshape(a.shape[0] * a.shape[1], *a.shape[2:])

    return Transitions(flat(segment.obs).astype(np.float32), flat(segment.actions).astype(np.float32),
                       flat(segment.rewards).astype(np.float32), flat(segment.next_obs).astype(np.float32),
                       flat(segment.terminated).astype(bool), flat(cut).astype(bool))


class Roller:
    """Stochastic rollouts of an adapter on a stream that keeps running across calls (episodes continue between
    rollouts); actions are drawn from a generator seeded with ``seed + 7``."""

    def __init__(self, stream: RolloutStream, seed: int) -> None:
        self.stream = stream
        self.num_envs = stream.num_envs
        self.gen = torch.Generator().manual_seed(int(seed) + 7)

    def collect(self, adapter: Adapter, steps: int) -> tuple[Transitions, list[float], list[bool]]:
        """``steps`` decisions per car with actions sampled from the adapter; also finished episodes'
        returns and successes."""
        segment = self.stream.collect(ClippedSampler(adapter, self.gen), steps)
        episodes = segment.episodes
        return segment_transitions(segment), [float(r) for r in episodes.returns], [bool(s) for s in episodes.success]

    def close(self) -> None:
        self.stream.close()

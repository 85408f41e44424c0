"""Seeded, vectorised evaluation of any policy in CarGoal, the same for every target class.

Evaluation mode: ``episodes`` cars start together in one :class:`CarGoalVectorEnv` reset with ``seed``
(car ``i`` gets the start state a single env reset with ``seed + i`` gets), each drives exactly one episode
with the actor's *deterministic* action, and the first episode of every car is scored.

An *actor* is anything with

* ``act(obs: Tensor[n, 8]) -> Tensor[n, 3]``: deterministic actions;
* optionally ``reset(mask: ndarray[bool, n])``: called before the first step (all true) and whenever
  episodes start, for stateful actors (hard switching keeps its current base per car);
* optionally ``last_choice: ndarray[int, n]`` set by ``act``: which base policy acted per car, from which
  the switch rate (switches per step) is computed.
"""

from __future__ import annotations

from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch

from geoadapt.envs import ENV_ID


class Actor(Protocol):
    def act(self, obs: torch.Tensor) -> torch.Tensor: ...


def evaluate(
    actor: Any,
    goal: tuple[float, float],
    episodes: int = 100,
    seed: int = 10_000,
    record_trajectory: bool = False,
    **env_kwargs: Any,
) -> dict[str, Any]:
    """Score ``actor`` on ``goal``: ``eval/success_rate``, ``eval/mean_return``, ``eval/switch_rate``,
    ``eval/mean_episode_length``. With ``record_trajectory``, also car 0's ``(x, y)`` path."""
    env = gym.make_vec(ENV_ID, num_envs=episodes, goal=goal, **env_kwargs)
    obs, _ = env.reset(seed=seed)
    if hasattr(actor, "reset"):
        actor.reset(np.ones(episodes, dtype=bool))
    active = np.ones(episodes, dtype=bool)
    returns = np.zeros(episodes)
    lengths = np.zeros(episodes, dtype=np.int64)
    success = np.zeros(episodes, dtype=bool)
    switches = 0
    prev_choice: np.ndarray | None = None
    trajectory = [tuple(map(float, obs[0, :2]))] if record_trajectory else None
    with torch.no_grad():
        while active.any():
            actions = actor.act(torch.as_tensor(obs)).detach().cpu().numpy()
            choice = getattr(actor, "last_choice", None)
            if choice is not None:
                choice = np.asarray(choice).copy()
                if prev_choice is not None:
                    switches += int(((choice != prev_choice) & active & (lengths > 0)).sum())
                prev_choice = choice
            obs, reward, terminated, truncated, info = env.step(actions)
            returns[active] += reward[active]
            lengths[active] += 1
            ended = (terminated | truncated) & active
            success[ended] = info["is_success"][ended]
            if trajectory is not None and active[0]:
                final = info["final_obs"][0] if ended[0] else obs[0]
                trajectory.append((float(final[0]), float(final[1])))
            active &= ~ended
            if ended.any() and hasattr(actor, "reset"):
                actor.reset(ended)
    env.close()
    steps = int(lengths.sum())
    decisions_after_first = max(steps - episodes, 1)
    result: dict[str, Any] = {
        "eval/success_rate": float(success.mean()),
        "eval/mean_return": float(returns.mean()),
        "eval/switch_rate": float(switches / decisions_after_first) if prev_choice is not None else 0.0,
        "eval/mean_episode_length": float(lengths.mean()),
        "eval/episodes": int(episodes),
    }
    if trajectory is not None:
        result["trajectory"] = trajectory
    return result


class PolicyActor:
    """Deterministic actor over a policy module (its ``forward`` gives the action mean)."""

    def __init__(self, policy: torch.nn.Module) -> None:
        self.policy = policy

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        return self.policy(obs)

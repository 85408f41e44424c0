"""Seeded, vectorised evaluation of any policy in a task, the same for every target class.

Evaluation mode: ``episodes`` robots start together in one task vector env (CarGoal's :class:`CarGoalVectorEnv`)
reset with ``seed`` (robot ``i`` gets the start state a single env reset with ``seed + i`` gets), each runs exactly
one episode with the actor's *deterministic* action, and the first episode of every robot is scored.

An *actor* is anything with

* ``act(obs: Tensor[n, obs_dim]) -> Tensor[n, act_dim]``: deterministic actions (the task's sizes; CarGoal's are 8
  and 3);
* optionally ``reset(mask: ndarray[bool, n])``: called before the first step (all true) and whenever
  episodes start, for stateful actors (hard switching keeps its current base per car);
* optionally ``last_choice: ndarray[int, n]`` set by ``act``: which base policy acted per car, from which
  the switch rate (switches per step) is computed.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import torch

from geoadapt.goals import Goal
from geoadapt.rollout import Rollout, Segment
from geoadapt.tasks import DEFAULT_TASK, Task, get_task


class Actor(Protocol):
    def act(self, obs: torch.Tensor) -> torch.Tensor: ...


class _Deterministic:
    """The rollout actor of an evaluation: ``actor.act`` without gradients, recording ``last_choice`` per step."""

    def __init__(self, actor: Any) -> None:
        self.actor = actor
        self.choices: list[np.ndarray | None] = []
        if hasattr(actor, "reset"):
            self.reset = actor.reset

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            actions = self.actor.act(torch.as_tensor(obs)).detach().cpu().numpy()
        choice = getattr(self.actor, "last_choice", None)
        self.choices.append(None if choice is None else np.asarray(choice).copy())
        return actions


def _switches(choices: list[np.ndarray | None], lengths: np.ndarray) -> int | None:
    """Switches of the acting base within each car's scored episode (None: the actor reports no choice)."""
    switches, prev = 0, None
    for t, choice in enumerate(choices):
        if choice is None:
            continue
        if prev is not None:
            switches += int(((choice != prev) & (t < lengths) & (t > 0)).sum())
        prev = choice
    return None if prev is None else switches


def evaluate(
    actor: Any,
    goal: Goal,
    episodes: int = 100,
    seed: int = 10_000,
    record_trajectory: bool = False,
    task: str | Task = DEFAULT_TASK,
    **env_kwargs: Any,
) -> dict[str, Any]:
    """Score ``actor`` on ``goal`` of ``task``: ``eval/success_rate``, ``eval/mean_return``, ``eval/switch_rate``,
    ``eval/mean_episode_length``. With ``record_trajectory``, also car 0's path (the task's position)."""
    task = get_task(task)
    rollout = Rollout(task.make_vec(episodes, goal=goal, **env_kwargs), seed)
    start = task.position(rollout.obs[0]).copy()
    wrapped = _Deterministic(actor)
    segment = rollout.first_episodes(wrapped)
    rollout.close()
    scored = segment.episodes  # exactly one per car
    returns, lengths, success = (np.empty(episodes, dtype=a.dtype) for a in (scored.returns, scored.lengths,
                                                                              scored.success))
    rows = scored.env_index
    returns[rows], lengths[rows], success[rows] = scored.returns, scored.lengths, scored.success
    switches = _switches(wrapped.choices, lengths)
    decisions_after_first = max(int(lengths.sum()) - episodes, 1)
    result: dict[str, Any] = {
        "eval/success_rate": float(success.mean()),
        "eval/mean_return": float(returns.mean()),
        "eval/switch_rate": float(switches / decisions_after_first) if switches is not None else 0.0,
        "eval/mean_episode_length": float(lengths.mean()),
        "eval/episodes": int(episodes),
    }
    if record_trajectory:
        result["trajectory"] = _trajectory(task, start, segment, int(lengths[0]))
    return result


def _trajectory(task: Task, start: np.ndarray, segment: Segment, length: int) -> list[tuple[float, ...]]:
    """Car 0's position from its start to the last observation of its scored episode."""
    path = [tuple(float(v) for v in start)]
    path.extend(tuple(float(v) for v in p) for p in task.position(segment.next_obs[:length, 0]))
    return path


class PolicyActor:
    """Deterministic actor over a policy module (its ``forward`` gives the action mean)."""

    def __init__(self, policy: torch.nn.Module) -> None:
        self.policy = policy

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        return self.policy(obs)

"""One rollout primitive: step a vector env with an actor (PPO, AWR, evaluation and demo collection use it).

A :class:`Rollout` owns a vector env with ``SAME_STEP`` autoreset and the state between calls: the observation to
act on and each car's running episode return and length, so episodes carry on from one call to the next (PPO's
and AWR's rollouts). It steps in one of two ways:

* :meth:`Rollout.collect`: exactly ``steps`` decisions per car (PPO and AWR rollouts; demos with one car);
* :meth:`Rollout.first_episodes`: until every car has ended the episode it is in (evaluation: one per car).

Both return a :class:`Segment`: time-major arrays ``[T, N, ...]`` of what the env gave (the observation before
each step, the executed action, reward, terminated and truncated, the next observation, which is the episode's
last one where an episode ended) and the :class:`Episodes` that ended. What the actor computes on the way (the
base that acted, the demonstrator's label) the actor records itself; values and log-probs of a whole segment
are one batched pass for the caller.

An *actor* is a callable ``obs [n, obs_dim] (ndarray) -> actions [n, act_dim] (ndarray)``, the actions the env
executes. Optionally it has ``reset(mask)``, called with every car before the first step after the env's reset
and with the cars whose counted episode just ended (stateful actors: hard switching's current base), and it
keeps its random state in ``generator`` (a ``torch.Generator``): a remote source carries that state back, so the
caller's generator continues exactly as if the rollout had run here.

Where rollouts come from is injected (samplers as in garage): a :class:`RolloutSource` opens a stream for a goal,
a car count and a seed. :class:`LocalRollouts`, the default, builds the vector env in this process;
:class:`RemoteRollouts` serves streams from worker processes (a sweep's rollout workers) through a ``call``
transport whose worker side is a :class:`StreamServer`. Every source gives the same numbers.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np
from gymnasium.vector import VectorEnv

from geoadapt.tasks import DEFAULT_TASK, Goal, Task, get_task

Actor = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Episodes:
    """The episodes that ended during a rollout, in the order they ended (by step, then by sub-env)."""

    env_index: np.ndarray
    """int64: which sub-env of the vector env (its row: a car, an arm) ran it"""
    returns: np.ndarray
    """float64: the sum of its rewards (including steps before the rollout began)"""
    lengths: np.ndarray
    """int64: its timesteps"""
    success: np.ndarray
    """bool: ``info["is_success"]`` at its last step"""

    def __len__(self) -> int:
        return len(self.env_index)


@dataclass(frozen=True)
class Segment:
    """What one rollout collected: ``T`` steps of ``N`` cars, time-major."""

    obs: np.ndarray
    """[T, N, obs_dim]: the observation each action was chosen on"""
    actions: np.ndarray
    """[T, N, act_dim]: the actions as the actor returned them (what the env executed, before its clipping)"""
    rewards: np.ndarray
    """[T, N] float64"""
    terminated: np.ndarray
    """[T, N] bool: the episode ended at this step (goal reached or arena left)"""
    truncated: np.ndarray
    """[T, N] bool: the episode was cut at this step (time limit)"""
    next_obs: np.ndarray
    """[T, N, obs_dim]: the observation after the step; the episode's last one where it ended"""
    last_obs: np.ndarray
    """[N, obs_dim]: the observation the next rollout starts from"""
    episodes: Episodes

    def __len__(self) -> int:
        return len(self.rewards)

    @property
    def dones(self) -> np.ndarray:
        return self.terminated | self.truncated

    @property
    def cut(self) -> np.ndarray:
        """[T, N]: time-limit cuts (truncated, not terminated): the episodes a learner bootstraps."""
        return self.truncated & ~self.terminated


class _Recorder:
    """Per-step columns of a segment and the episodes that ended."""

    def __init__(self) -> None:
        self.cols: dict[str, list[np.ndarray]] = {k: [] for k in ("obs", "actions", "rewards", "terminated",
                                                                  "truncated", "next_obs")}
        self.episodes: dict[str, list] = {"env_index": [], "returns": [], "lengths": [], "success": []}

    def step(self, **columns: np.ndarray) -> None:
        for key, value in columns.items():
            self.cols[key].append(value)

    def episode(self, env_index: int, ret: float, length: int, success: bool) -> None:
        for key, value in zip(self.episodes, (env_index, ret, length, success), strict=True):
            self.episodes[key].append(value)

    def segment(self, last_obs: np.ndarray) -> Segment:
        e = self.episodes
        episodes = Episodes(np.asarray(e["env_index"], np.int64), np.asarray(e["returns"], np.float64),
                            np.asarray(e["lengths"], np.int64), np.asarray(e["success"], bool))
        return Segment(**{k: np.stack(v) for k, v in self.cols.items()}, last_obs=last_obs, episodes=episodes)


def concat_segments(segments: Sequence[Segment]) -> Segment:
    """Consecutive segments of one stream as one (time-major arrays joined; episodes listed in order)."""
    first, last = segments[0], segments[-1]
    join = {k: np.concatenate([getattr(s, k) for s in segments]) for k in
            ("obs", "actions", "rewards", "terminated", "truncated", "next_obs")}
    episodes = Episodes(*(np.concatenate([getattr(s.episodes, f) for s in segments])
                          for f in ("env_index", "returns", "lengths", "success")))
    return replace(first, **join, last_obs=last.last_obs, episodes=episodes)


def _final_rows(info: dict[str, Any], done: np.ndarray) -> np.ndarray:
    """The last observations of the episodes that ended (``final_obs`` is an array, or an object array of rows
    from Gymnasium's sync vector env)."""
    return np.stack(list(np.asarray(info["final_obs"])[done]))


class Rollout:
    """A vector env with ``SAME_STEP`` autoreset, reset with ``seed``, stepped by actors (module docstring)."""

    def __init__(self, env: VectorEnv, seed: int | None) -> None:
        self.env = env
        self.num_envs = int(env.num_envs)
        self.obs_shape = tuple(env.single_observation_space.shape)
        self.act_shape = tuple(env.single_action_space.shape)
        self.obs, _ = env.reset(seed=None if seed is None else int(seed))
        self._return = np.zeros(self.num_envs)
        self._length = np.zeros(self.num_envs, dtype=np.int64)
        self._fresh = True  # no step since the reset: the actor's reset(all) is due
        self._release: Callable[[bool], np.ndarray] | None = None  # the env's hold_ended, while cars are held

    def collect(self, actor: Actor, steps: int) -> Segment:
        """Exactly ``steps`` decisions per car; every episode that ends is counted."""
        if steps < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        return self._run(actor, steps)

    def first_episodes(self, actor: Actor) -> Segment:
        """Step until every car has ended the episode it is in; only those episodes are counted (and only their
        ends reset the actor). Cars that finish early keep stepping in their next episode meanwhile, unless the env
        can hold them where they ended (``env.hold_ended``: independent sub-envs, so nothing of the counted
        episodes changes); held cars are reset, and their observations refreshed, before the stream's next use."""
        return self._run(actor, None)

    def _run(self, actor: Actor, steps: int | None) -> Segment:
        n = self.num_envs
        reset = getattr(actor, "reset", None)
        if self._fresh and reset is not None:
            reset(np.ones(n, dtype=bool))
        self._fresh = False
        if self._release is not None:  # cars held by the last first_episodes: reset them now
            self.obs, self._release = self._release(False), None
        counted = np.ones(n, dtype=bool)  # whose current episode is still counted
        hold = getattr(self.env, "hold_ended", None) if steps is None else None
        if hold is not None:
            hold(True)
        rec = _Recorder()
        t = 0
        while (t < steps) if steps is not None else counted.any():
            obs = self.obs
            action = np.asarray(actor(obs))
            next_obs, reward, terminated, truncated, info = self.env.step(action)
            reward = np.asarray(reward, dtype=np.float64)
            terminated, truncated = np.asarray(terminated, bool), np.asarray(truncated, bool)
            done = terminated | truncated
            self._return += reward
            self._length += 1
            nxt = next_obs
            ended = done & counted
            if done.any():
                nxt = next_obs.copy()
                nxt[done] = _final_rows(info, done)
                success = np.asarray(info.get("is_success", np.zeros(n, bool)), dtype=bool)
                for i in np.flatnonzero(ended):
                    rec.episode(int(i), float(self._return[i]), int(self._length[i]), bool(success[i]))
                self._return[done] = 0.0
                self._length[done] = 0
            rec.step(obs=obs, actions=action, rewards=reward, terminated=terminated, truncated=truncated,
                     next_obs=nxt)
            if steps is None:
                counted &= ~ended
            if reset is not None and ended.any():
                reset(ended)
            self.obs = next_obs
            t += 1
        self._release = hold
        return rec.segment(self.obs)

    def close(self) -> None:
        self.env.close()


class RolloutStream(Protocol):
    """What a source opens: a :class:`Rollout` here or its proxy on a worker."""

    num_envs: int
    obs_shape: tuple[int, ...]
    act_shape: tuple[int, ...]

    def collect(self, actor: Actor, steps: int) -> Segment: ...

    def first_episodes(self, actor: Actor) -> Segment: ...

    def close(self) -> None: ...


class RolloutSource(Protocol):
    """Opens rollout streams of a task on ``goal`` with ``num_envs`` sub-envs, reset with ``seed``; ``env_kwargs``
    go to the env (``max_episode_steps``, ...)."""

    def open(self, goal: Goal, num_envs: int, seed: int, **env_kwargs: Any) -> RolloutStream: ...


class LocalRollouts:
    """The default source: the task's vector env in this process (CarGoal's is pymunk-batched)."""

    def open(self, goal: Goal, num_envs: int, seed: int, task: str | Task = DEFAULT_TASK, **env_kwargs: Any) -> Rollout:
        return Rollout(get_task(task).make_vec(int(num_envs), goal=goal, **env_kwargs), seed)


def _rng_state(actor: Any) -> Any:
    generator = getattr(actor, "generator", None)
    return None if generator is None else generator.get_state()


class StreamServer:
    """The worker side of :class:`RemoteRollouts`: open streams by key, each a local :class:`Rollout`."""

    def __init__(self, source: RolloutSource | None = None) -> None:
        self.source = source or LocalRollouts()
        self.streams: dict[str, RolloutStream] = {}
        self.opened = 0

    def open(self, key: str, goal: Goal, num_envs: int, seed: int,
             env_kwargs: dict[str, Any]) -> tuple[int, tuple[int, ...], tuple[int, ...]]:
        self.close(key)
        stream = self.streams[key] = self.source.open(goal, num_envs, seed, **env_kwargs)
        self.opened += 1
        return stream.num_envs, stream.obs_shape, stream.act_shape

    def collect(self, key: str, actor: Actor, steps: int) -> tuple[Segment, Any]:
        """The segment, and the actor's generator state after it (None: the actor has none)."""
        return self.streams[key].collect(actor, steps), _rng_state(actor)

    def first_episodes(self, key: str, actor: Actor) -> tuple[Segment, Any]:
        return self.streams[key].first_episodes(actor), _rng_state(actor)

    def close(self, key: str) -> None:
        stream = self.streams.pop(key, None)
        if stream is not None:
            stream.close()

    def stats(self) -> dict[str, int]:
        """Streams open now, and opened since the server started."""
        return {"open": len(self.streams), "opened": self.opened}


#: ``call(worker, op, *args)``: run ``StreamServer.<op>(*args)`` on worker number ``worker`` and return its result
Call = Callable[..., Any]


class RemoteStream:
    """A stream held by a worker's :class:`StreamServer`; the actor travels to it with every rollout."""

    def __init__(self, call: Call, worker: int, key: str, shapes: tuple[int, tuple[int, ...], tuple[int, ...]]):
        self.call, self.worker, self.key = call, worker, key
        self.num_envs, self.obs_shape, self.act_shape = int(shapes[0]), tuple(shapes[1]), tuple(shapes[2])

    def _run(self, op: str, actor: Actor, *args: Any) -> Segment:
        segment, rng_state = self.call(self.worker, op, self.key, actor, *args)
        if rng_state is not None:
            actor.generator.set_state(rng_state)  # type: ignore[attr-defined]
        return segment

    def collect(self, actor: Actor, steps: int) -> Segment:
        return self._run("collect", actor, int(steps))

    def first_episodes(self, actor: Actor) -> Segment:
        return self._run("first_episodes", actor)

    def close(self) -> None:
        self.call(self.worker, "close", self.key)


class RemoteRollouts:
    """Streams served by ``workers`` workers through ``call`` (see :data:`Call`); each stream lives on one worker,
    picked at random (placement only: the numbers do not depend on it)."""

    def __init__(self, call: Call, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"a remote rollout source needs at least one worker, got {workers}")
        self.call, self.workers = call, int(workers)

    def open(self, goal: Goal, num_envs: int, seed: int, **env_kwargs: Any) -> RemoteStream:
        key = uuid.uuid4()
        worker = key.int % self.workers
        shapes = self.call(worker, "open", key.hex, goal, int(num_envs), int(seed), dict(env_kwargs))
        return RemoteStream(self.call, worker, key.hex, shapes)

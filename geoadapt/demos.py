"""Expert demonstrations of a task and their npz file format (shapes below are CarGoal's; a task's own sizes
are ``Task.obs_dim``, ``act_dim`` and ``goal_dim``).

Layout of a demo file (``numpy.savez``, loaded with ``allow_pickle=False``), ``N`` timesteps:

============== ========= ======= ===========================================================
key            shape     dtype   meaning
============== ========= ======= ===========================================================
obs            (N, 8)    float32 observation before the action
actions        (N, 3)    float32 the expert's action (steer, gas, brake)
next_obs       (N, 8)    float32 observation after it (the episode's last one at an end)
rewards        (N,)      float32 reward of the timestep
terminated     (N,)      bool    the episode ended here (goal reached or arena left)
truncated      (N,)      bool    the episode was cut here (time limit, or the file's N-step cut)
episode        (N,)      int64   episode index, 0, 1, ... in order
goal           (2,)      float64 optional: the goal the expert drove to (absent: a recording that names none)
meta           (3,)      int64   format version, seed, frame_skip
noise          ()        float64 optional: std of the demonstrator's action noise (absent: 0)
task           ()        str     optional: the task's name or module:Class (absent: cargoal)
============== ========= ======= ===========================================================

With ``noise`` > 0 the demonstrator is noise-injected as in DART (Laskey et al. 2017): the env executes the
expert's action plus Gaussian noise of that std on every action dimension (clipped to the action box), and
``actions`` records the expert's own (noise-free) action at the state reached. The trajectories then visit the
states a slightly-wrong learner drifts into, labelled with the expert's correction.

Whole episodes are recorded in order; the last one is cut at exactly ``N`` timesteps (and marked
truncated there).

A demo set need not come from the task's expert: :mod:`geoadapt.demo_sources` reads recordings (a person's, another
program's) into the same :class:`Demos`, with ``goal`` None where the recording names no goal and ``origin``
saying where it came from.
"""

from __future__ import annotations

import os
import zipfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from geoadapt.errors import UsageError
from geoadapt.files import atomic_open
from geoadapt.rollout import Rollout, concat_segments
from geoadapt.tasks import DEFAULT_TASK, Goal, Task, as_goal, get_task

FORMAT_VERSION = 1

_SCHEMA: dict[str, tuple[tuple[int | str | None, ...], type]] = {  # None: N; a name: the task's size
    "obs": ((None, "obs_dim"), np.float32),
    "actions": ((None, "act_dim"), np.float32),
    "next_obs": ((None, "obs_dim"), np.float32),
    "rewards": ((None,), np.float32),
    "terminated": ((None,), np.bool_),
    "truncated": ((None,), np.bool_),
    "episode": ((None,), np.int64),
    "goal": (("goal_dim",), np.float64),
    "meta": ((3,), np.int64),
}
#: Arrays of :data:`_SCHEMA` a file may leave out.
_OPTIONAL = frozenset({"goal"})


class DemoFileError(UsageError, ValueError):
    """A demo file is missing, corrupt or mis-shaped; the message names the file and the problem."""


@dataclass(frozen=True)
class Demos:
    """A set of demonstrated timesteps (see the module docstring for the fields): the task's expert's, or a
    recording's (``origin``)."""

    obs: np.ndarray
    actions: np.ndarray
    next_obs: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    episode: np.ndarray
    goal: Goal | None
    """the goal the demonstrator drove to; None: not known (a recording that names no goal)"""
    seed: int
    frame_skip: int
    """simulation steps per decision in the env the demos came from (``Task.frame_skip``; CarGoal's is 4)"""
    noise: float = 0.0
    """std of the expert's DART noise (0 for a recording: no expert made it)"""
    task: str = DEFAULT_TASK
    origin: dict[str, str] | None = None
    """where a recording came from (:func:`geoadapt.demo_sources.load_demo_source`: its source, format, location,
    size, clipped actions); None: the task's expert made these demos (:func:`generate_demos`)"""

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def num_episodes(self) -> int:
        return int(self.episode[-1]) + 1 if len(self.episode) else 0

    @property
    def dones(self) -> np.ndarray:
        return self.terminated | self.truncated

    def take(self, rows: np.ndarray) -> Demos:
        """The timesteps at ``rows`` (in order) as a demo set: episodes renumbered 0, 1, ...; a row whose episode
        continues past the selection is marked truncated (a cut, as the file's last row)."""
        rows = np.asarray(rows, dtype=np.int64)
        episode = self.episode[rows]
        truncated = self.truncated[rows].copy()
        last = np.append(episode[1:] != episode[:-1], True)  # the selection's last row of each episode
        truncated |= last & ~self.terminated[rows]
        renumbered = np.concatenate([[0], np.cumsum(episode[1:] != episode[:-1])]).astype(np.int64)
        return replace(self, obs=self.obs[rows], actions=self.actions[rows], next_obs=self.next_obs[rows],
                       rewards=self.rewards[rows], terminated=self.terminated[rows], truncated=truncated,
                       episode=renumbered)

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "obs": self.obs,
            "actions": self.actions,
            "next_obs": self.next_obs,
            "rewards": self.rewards,
            "terminated": self.terminated,
            "truncated": self.truncated,
            "episode": self.episode,
            **({"goal": np.asarray(self.goal, dtype=np.float64)} if self.goal is not None else {}),
            "meta": np.array([FORMAT_VERSION, self.seed, self.frame_skip], dtype=np.int64),
            **({"noise": np.float64(self.noise)} if self.noise else {}),
            **({"task": np.asarray(self.task)} if self.task != DEFAULT_TASK else {}),
        }


def split_demos(demos: Demos, held_fraction: float = 0.25) -> tuple[Demos, Demos]:
    """``(fit, held)``: the last ``held_fraction`` of the episodes (at least one) held out for model selection,
    the rest to fit; a set of one episode holds out the last ``held_fraction`` of its timesteps instead."""
    n = demos.num_episodes
    if n >= 2:
        held_episodes = max(1, round(held_fraction * n))
        held = demos.episode >= n - held_episodes
    else:
        cut = max(1, min(len(demos) - 1, round((1.0 - held_fraction) * len(demos))))
        held = np.arange(len(demos)) >= cut
    return demos.take(np.flatnonzero(~held)), demos.take(np.flatnonzero(held))


def fold_demos(demos: Demos, folds: int = 4) -> list[tuple[Demos, Demos]]:
    """``[(fit, held), ...]``: ``folds`` contiguous groups of the episodes (as many as there are episodes, when
    fewer), each held out once while the others fit, so every row is held out exactly once. A set of one episode
    has the one split of :func:`split_demos` (its last quarter held out): cut into blocks of time, its folds would
    fit on an episode with a hole in it, and chose worse on the generalisation targets (docs/results/
    task_variation.md)."""
    n = demos.num_episodes
    if n < 2:
        return [split_demos(demos)]
    k = min(folds, n)
    group = demos.episode * k // n
    return [(demos.take(np.flatnonzero(group != j)), demos.take(np.flatnonzero(group == j))) for j in range(k)]


class _Demonstrator:
    """The scripted expert as a rollout actor: it executes its action plus DART noise (drawn from ``rng``,
    clipped to the action box) and records its own noise-free action, the label, at every step."""

    def __init__(self, task: Task, goal: Goal, noise: float, rng: np.random.Generator, low: np.ndarray,
                 high: np.ndarray, env_params: dict | None = None):
        self.task, self.goal, self.noise, self.rng, self.low, self.high = task, np.asarray(goal), noise, rng, low, high
        self.env_params = env_params or {}
        self.labels: list[np.ndarray] = []

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        action = self.task.expert(obs, self.goal, **self.env_params)
        self.labels.append(action[0])
        if self.noise > 0.0:
            return np.clip(action + self.noise * self.rng.standard_normal(self.task.act_dim), self.low,
                           self.high).astype(np.float32)
        return action


def generate_demos(goal: Goal, timesteps: int | None, seed: int, noise: float = 0.0, task: str | Task = DEFAULT_TASK,
                   episodes: int | None = None, **env_kwargs) -> Demos:
    """Roll the scripted expert for exactly ``timesteps`` timesteps of whole episodes (the last one cut), or for
    exactly ``episodes`` whole episodes.

    The first episode is reset with ``seed``, later ones continue the env's generator: the same goal,
    count, seed and ``noise`` always give the same demos. ``noise`` > 0: DART noise injection (module
    docstring), drawn from its own generator seeded with ``seed``. One car, in the task's demo env
    (``Task.make_demo_env``; CarGoal's is the single-car env, its scalar physics, stepped as a one-car vector env).
    """
    if (timesteps is None) == (episodes is None):
        raise ValueError("give either timesteps or episodes")
    if (timesteps if timesteps is not None else episodes) <= 0:
        raise ValueError(f"{'timesteps' if timesteps is not None else 'episodes'} must be positive")
    if not (noise >= 0.0 and np.isfinite(noise)):
        raise ValueError(f"noise must be a finite std >= 0, got {noise}")
    name = task if isinstance(task, str) else task.name
    task = get_task(task)
    goal = task.check_goal(goal)
    env = task.make_demo_env(goal, **env_kwargs)
    frame_skip = task.frame_skip(env)
    rollout = Rollout(env, seed)
    space = env.single_action_space
    expert = _Demonstrator(task, goal, noise, np.random.default_rng([int(seed), 0xDA27]), space.low, space.high,
                           env_kwargs)
    if episodes is not None:  # whole episodes, one after another: the same stream as that many timesteps
        segment = concat_segments([rollout.first_episodes(expert) for _ in range(int(episodes))])
    else:
        segment = rollout.collect(expert, timesteps)
    rollout.close()
    dones = segment.dones[:, 0]
    truncated = segment.truncated[:, 0].copy()
    truncated[-1] |= not segment.terminated[-1, 0]  # the file's N-step cut
    return Demos(
        obs=np.asarray(segment.obs[:, 0], np.float32),
        actions=np.asarray(expert.labels, np.float32),
        next_obs=np.asarray(segment.next_obs[:, 0], np.float32),
        rewards=np.asarray(segment.rewards[:, 0], np.float32),
        terminated=np.asarray(segment.terminated[:, 0], bool),
        truncated=truncated,
        episode=np.concatenate([[0], np.cumsum(dones[:-1])]).astype(np.int64),
        goal=goal,
        seed=int(seed),
        frame_skip=int(frame_skip),
        noise=float(noise),
        task=name,
    )


def save_demos(demos: Demos, path: str | os.PathLike) -> Path:
    """Write atomically (:func:`geoadapt.files.atomic_open`: complete or not at all, with the umask's mode)."""
    path = Path(path)
    with atomic_open(path, "wb") as f:
        np.savez(f, **demos.arrays())
    return path


def load_demos(path: str | os.PathLike) -> Demos:
    """Load and validate a demo file against its task's sizes; raises :class:`DemoFileError` naming the file and
    the problem."""
    path = Path(path)
    if not path.is_file():
        raise DemoFileError(f"{path}: no such demo file")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise DemoFileError(f"{path}: not a readable npz demo file ({exc})") from None
    missing = sorted(set(_SCHEMA) - _OPTIONAL - set(arrays))
    if missing:
        raise DemoFileError(f"{path}: missing array(s) {', '.join(missing)}")
    n = len(arrays["obs"])
    task_name = str(arrays["task"]) if "task" in arrays else DEFAULT_TASK
    try:
        task = get_task(task_name, require=False)
    except UsageError as exc:
        raise DemoFileError(f"{path}: {exc}") from None
    for key, (shape, dtype) in _SCHEMA.items():
        if key not in arrays:
            continue  # an optional array left out
        arr = arrays[key]
        expected = tuple(n if s is None else getattr(task, s) if isinstance(s, str) else s for s in shape)
        if arr.dtype != dtype:
            raise DemoFileError(f"{path}: array {key!r} has dtype {arr.dtype}, expected {np.dtype(dtype)}")
        if arr.shape != expected:
            raise DemoFileError(f"{path}: array {key!r} has shape {arr.shape}, expected {expected}")
    if n == 0:
        raise DemoFileError(f"{path}: holds no timesteps")
    version, seed, frame_skip = (int(v) for v in arrays["meta"])
    if version != FORMAT_VERSION:
        raise DemoFileError(f"{path}: format version {version}, this geoadapt reads {FORMAT_VERSION}")
    for key in ("obs", "actions", "next_obs", "rewards", "goal"):
        if key in arrays and not np.isfinite(arrays[key]).all():
            raise DemoFileError(f"{path}: array {key!r} holds non-finite values")
    ep = arrays["episode"]
    if ep[0] != 0 or np.any(np.diff(ep) < 0) or np.any(np.diff(ep) > 1):
        raise DemoFileError(f"{path}: array 'episode' must count 0, 1, ... in order")
    return Demos(
        obs=arrays["obs"],
        actions=arrays["actions"],
        next_obs=arrays["next_obs"],
        rewards=arrays["rewards"],
        terminated=arrays["terminated"],
        truncated=arrays["truncated"],
        episode=ep,
        goal=as_goal(arrays["goal"], task.goal_dim) if "goal" in arrays else None,
        seed=seed,
        frame_skip=frame_skip,
        noise=float(arrays["noise"]) if "noise" in arrays else 0.0,
        task=task_name,
    )

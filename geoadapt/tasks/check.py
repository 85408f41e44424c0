"""``check_task(task)``: a task's conventions (:mod:`geoadapt.tasks.base`) verified, not trusted.

In the spirit of Gymnasium's ``utils/env_checker.py``: each convention is one small function, run in
:data:`CONVENTIONS`' order, and the first one a task breaks stops the check with a :class:`TaskCheckError` whose
one-line message names the task and the convention (``task dot: autoreset: ...``). An exception raised by the
task's own code while a convention is checked (its env, its expert) is that convention broken, in one line too.

The conventions:

* ``pickle``: the task object pickles and unpickles (trials ship it to worker processes);
* ``goals``: every base goal and the default target have ``goal_dim`` coordinates and pass
  :meth:`~geoadapt.tasks.Task.check_goal`, which refuses a goal of another size;
* ``geometry``: the geometry's observation indices lie within ``obs_dim``, its action indices within ``act_dim``,
  and its position groups have ``goal_dim`` coordinates (a translation of the goal moves them);
* ``spaces``: the vector env's single observation and action spaces are float32 ``Box`` spaces of shapes
  ``(obs_dim,)`` and ``(act_dim,)``, and a reset returns ``(num_envs, obs_dim)`` observations;
* ``action box``: :attr:`~geoadapt.tasks.Task.action_bounds` is the action space's box;
* ``expert``: the expert's actions for ``n`` observations are ``(n, act_dim)``, finite and inside the action box;
* ``is_success``: every step's ``info["is_success"]`` is a bool array with one entry per sub-env;
* ``autoreset``: ``SAME_STEP``: the step that ends an episode returns the next episode's first observation, and
  ``info["final_obs"]`` (rows where ``info["_final_obs"]``) the last one of the episode that ended;
* ``determinism``: one env reset twice with one seed starts from the same observations, and two envs reset with one
  seed and stepped with the same actions give the same observations;
* ``seeding``: sub-env ``i`` of an env reset with ``seed`` starts as a one-sub-env env reset with ``seed + i``.

The env conventions run on short episodes where the task's env parameters have ``max_episode_steps``; the expert
drives, so an episode also ends on success (a task with no expert: seeded draws from the action box).

A part the task does not declare (:class:`~geoadapt.tasks.base.NotDeclared`: the goals, geometry or expert of a task
over a bare Gymnasium env ID) leaves its convention *not declared*, not broken: what needs it refuses in one line.
:func:`check_conventions` gives each convention's verdict (``geoadapt check-task`` prints them);
:func:`check_users_task` runs the check on a task the project's tests do not cover, as ``adapt`` and ``sweep run``
do.
"""

from __future__ import annotations

import pickle
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from geoadapt.goals import Goal
from geoadapt.tasks.base import TASKS, NotDeclared, Task, TaskError, get_task

SEED = 123
SHORT_EPISODE = 5  # decisions per episode in the autoreset check, where the task lets a trial set its time limit


class TaskCheckError(TaskError):
    """A task that breaks one of its conventions: ``convention`` names it, the message says how, in one line."""

    def __init__(self, task: Task, convention: str, detail: str) -> None:
        self.task_name, self.convention = getattr(task, "name", repr(task)), convention
        detail = " ".join(str(detail).split())  # one line, whatever the task's own error said
        super().__init__(f"task {self.task_name}: {convention}: {detail}")


class _Broken(Exception):
    """Raised inside a check: the convention is broken (the message says how)."""


def _require(ok: Any, detail: str) -> None:
    if not ok:
        raise _Broken(detail)


def _target(task: Task) -> Goal | None:
    """The task's default target, None where it declares none (its env's own default goal)."""
    try:
        return task.target_goal
    except NotDeclared:
        return None


@contextmanager
def _vec(task: Task, num_envs: int, **kwargs: Any) -> Iterator[Any]:
    env = task.make_vec(num_envs, goal=_target(task), **kwargs)
    try:
        yield env
    finally:
        close = getattr(env, "close", None)
        if close is not None:
            close()


def _values(bounds: Any) -> list[float]:
    return [float(v) for v in np.asarray(bounds, dtype=np.float64).ravel()]


def _expert_actions(task: Task, obs: np.ndarray) -> np.ndarray:
    goals = np.tile(np.asarray(task.target_goal, dtype=np.float64), (len(obs), 1))
    return np.asarray(task.expert(np.asarray(obs), goals), dtype=np.float32)


class _Driver:
    """The actions the env conventions are checked with: the expert's on the target, or, for a task that declares
    no expert (or no target), seeded draws from the action box (one driver per rollout: the same draws each time)."""

    def __init__(self, task: Task) -> None:
        self.task, self.rng = task, np.random.default_rng(SEED)
        self.expert = _target(task) is not None

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if self.expert:
            try:
                return _expert_actions(self.task, obs)
            except NotDeclared:
                self.expert = False
        low, high = (np.asarray(b, dtype=np.float64) for b in self.task.action_bounds)
        return self.rng.uniform(low, high, (len(obs), len(low))).astype(np.float32)


# -- the object -------------------------------------------------------------------------------------------------
def check_pickle(task: Task) -> None:
    try:
        copy = pickle.loads(pickle.dumps(task))
    except Exception as exc:  # noqa: BLE001 - whatever stops pickling is the convention broken
        raise _Broken(f"the task object does not pickle ({type(exc).__name__}: {exc})") from None
    _require(type(copy) is type(task) and copy.name == task.name, "the task object does not unpickle as itself")


def check_goals(task: Task) -> None:
    _require(isinstance(task.goal_dim, int) and task.goal_dim >= 1, f"goal_dim {task.goal_dim!r} is not a positive "
             "integer")
    _require(len(task.base_goals) >= 1, "no base goals")
    goals = [(f"base goal {g!r}", g) for g in task.base_goals] + [(f"target {task.target_goal!r}", task.target_goal)]
    for label, goal in goals:
        _require(len(goal) == task.goal_dim, f"{label} has {len(goal)} coordinates, goal_dim is {task.goal_dim}")
        try:
            checked = task.check_goal(goal)
        except NotDeclared:
            raise
        except ValueError as exc:
            raise _Broken(f"check_goal refuses {label}: {exc}") from None
        _require(len(checked) == task.goal_dim, f"check_goal gives {checked!r} for {label}, not goal_dim "
                 f"({task.goal_dim}) coordinates")
    wrong = (*task.target_goal, 0.0)
    try:
        task.check_goal(wrong)
    except ValueError:
        return
    raise _Broken(f"check_goal accepts {wrong!r}, a goal of {len(wrong)} coordinates (goal_dim is {task.goal_dim})")


def check_geometry(task: Task) -> None:
    geometry = task.geometry
    for group in (*geometry.positions, *geometry.planar_vectors):
        _require(all(0 <= i < task.obs_dim for i in group), f"observation indices {tuple(group)} outside "
                 f"obs_dim {task.obs_dim}")
    for pair in (*geometry.action_vectors, *geometry.action_swaps, geometry.action_flips, geometry.action_offsets):
        _require(all(0 <= i < task.act_dim for i in pair), f"action indices {tuple(pair)} outside act_dim "
                 f"{task.act_dim}")
    _require(geometry.shift_dim == task.goal_dim, f"positions are groups of {geometry.shift_dim} indices, goals "
             f"have goal_dim {task.goal_dim} coordinates")


# -- the envs ---------------------------------------------------------------------------------------------------
def _check_box(space: Any, shape: tuple[int, ...], label: str) -> None:
    _require(isinstance(space, spaces.Box), f"the single {label} space is {type(space).__name__}, not a Box")
    _require(space.dtype == np.float32, f"the single {label} space is {space.dtype}, not float32")
    _require(space.shape == shape, f"the single {label} space has shape {space.shape}, {label[:3]}_dim gives "
             f"{shape}")


def check_spaces(task: Task) -> None:
    with _vec(task, 2) as env:
        _check_box(env.single_observation_space, (task.obs_dim,), "observation")
        _check_box(env.single_action_space, (task.act_dim,), "action")
        obs, _ = env.reset(seed=SEED)
        _require(np.shape(obs) == (2, task.obs_dim), f"a 2-sub-env reset gives observations of shape "
                 f"{np.shape(obs)}, not (2, {task.obs_dim})")
        _require(np.asarray(obs).dtype == np.float32, f"a reset gives {np.asarray(obs).dtype} observations, not "
                 "float32")


def check_action_box(task: Task) -> None:
    low, high = (np.asarray(b, dtype=np.float64) for b in task.action_bounds)
    _require(low.shape == high.shape == (task.act_dim,), f"action_box bounds have {low.size} and {high.size} "
             f"values, act_dim is {task.act_dim}")
    _require(np.all(low < high), f"action_box low {_values(low)} is not below high {_values(high)}")
    with _vec(task, 1) as env:
        space = env.single_action_space
        _require(np.allclose(space.low, low) and np.allclose(space.high, high),
                 f"action_box {_values(low)}..{_values(high)} is not the action space's box "
                 f"{_values(space.low)}..{_values(space.high)}")


def _short(task: Task) -> dict[str, Any]:
    if "max_episode_steps" in task.params_model.model_fields:
        return task.env_kwargs({"max_episode_steps": SHORT_EPISODE})
    return {}


def check_autoreset(task: Task) -> None:
    limit = SHORT_EPISODE if _short(task) else task.max_episode_steps
    with _vec(task, 2, **_short(task)) as env:
        mode = getattr(env, "metadata", {}).get("autoreset_mode")
        _require(mode in (None, AutoresetMode.SAME_STEP, AutoresetMode.SAME_STEP.value),
                 f"the env declares autoreset_mode {mode}, not SAME_STEP")
        obs, _ = env.reset(seed=SEED)
        drive = _Driver(task)
        for _ in range(limit + 1):
            obs, _, terminated, truncated, info = env.step(drive(obs))
            done = np.asarray(terminated) | np.asarray(truncated)
            if done.any():
                break
        _require(done.any(), f"no episode ended within max_episode_steps ({limit}) decisions")
        _require("final_obs" in info and "_final_obs" in info, "the step that ends an episode has no "
                 "info['final_obs'] / info['_final_obs'] (SAME_STEP autoreset)")
        mask = np.asarray(info["_final_obs"], dtype=bool)
        _require(np.array_equal(mask, done), f"info['_final_obs'] {mask.tolist()} is not the sub-envs whose episode "
                 f"ended {done.tolist()}")
        final = np.asarray(info["final_obs"])
        for i in np.flatnonzero(done):
            _require(np.shape(final[i]) == (task.obs_dim,), f"info['final_obs'][{i}] has shape {np.shape(final[i])}")
            _require(not np.array_equal(final[i], obs[i]), f"sub-env {i}'s episode ended, but the step returned its "
                     "last observation, not the next episode's first (SAME_STEP autoreset)")


def check_is_success(task: Task) -> None:
    with _vec(task, 2) as env:
        obs, _ = env.reset(seed=SEED)
        drive = _Driver(task)
        for _ in range(3):
            obs, _, _, _, info = env.step(drive(obs))
            _require("is_success" in info, "a step's info has no 'is_success'")
            flags = np.asarray(info["is_success"])
            _require(flags.shape == (2,) and flags.dtype == bool, f"info['is_success'] is {flags.dtype} of shape "
                     f"{flags.shape}, not one bool per sub-env (2,)")


def check_seeding(task: Task) -> None:
    with _vec(task, 2) as pair, _vec(task, 1) as one:
        both, _ = pair.reset(seed=SEED)
        for i in (0, 1):
            alone, _ = one.reset(seed=SEED + i)
            _require(np.array_equal(np.asarray(both)[i], np.asarray(alone)[0]),
                     f"sub-env {i} of an env reset with seed {SEED} does not start as a 1-sub-env env reset "
                     f"with seed {SEED + i} (seed + i)")


def _trajectory(task: Task, steps: int = 3) -> list[np.ndarray]:
    with _vec(task, 2) as env:
        obs, _ = env.reset(seed=SEED)
        out = [np.asarray(obs).copy()]
        drive = _Driver(task)
        for _ in range(steps):
            obs, *_ = env.step(drive(obs))
            out.append(np.asarray(obs).copy())
    return out


def check_determinism(task: Task) -> None:
    with _vec(task, 2) as env:
        again = [np.asarray(env.reset(seed=SEED)[0]).copy() for _ in range(2)]
    _require(np.array_equal(*again), f"one env reset twice with seed {SEED} starts from different observations")
    first, second = _trajectory(task), _trajectory(task)
    for t, (a, b) in enumerate(zip(first, second, strict=True)):
        _require(np.array_equal(a, b), f"two envs reset with seed {SEED} differ after {t} step(s) of the same "
                 "actions")


def check_expert(task: Task) -> None:
    with _vec(task, 2) as env:
        obs, _ = env.reset(seed=SEED)
    if _target(task) is None:  # not declared: the expert's own absence first, else the target it is checked on
        task.expert(np.asarray(obs), np.zeros((len(obs), task.goal_dim)))
        task.target_goal  # noqa: B018 - raises NotDeclared
    actions = _expert_actions(task, obs)
    _require(actions.shape == (2, task.act_dim), f"the expert gives actions of shape {actions.shape} for 2 "
             f"observations, not (2, {task.act_dim})")
    _require(np.all(np.isfinite(actions)), "the expert gives a non-finite action")
    low, high = (np.asarray(b, dtype=np.float32) for b in task.action_bounds)
    _require(np.all(actions >= low - 1e-6) and np.all(actions <= high + 1e-6),
             f"the expert's action {actions.tolist()} is outside the action box {_values(low)}..{_values(high)}")


#: The conventions, in the order they are checked (cheap and static first): (name, check).
CONVENTIONS: tuple[tuple[str, Callable[[Task], None]], ...] = (
    ("pickle", check_pickle),
    ("goals", check_goals),
    ("geometry", check_geometry),
    ("spaces", check_spaces),
    ("action box", check_action_box),
    ("expert", check_expert),  # before the checks it drives
    ("is_success", check_is_success),
    ("autoreset", check_autoreset),
    ("determinism", check_determinism),
    ("seeding", check_seeding),
)


@dataclass(frozen=True)
class Verdict:
    """One convention's verdict: ``status`` ``ok``, ``not declared`` (a part the task leaves out), ``broken`` (the
    first one broken: ``detail`` says how) or ``not checked`` (after the broken one)."""

    convention: str
    status: str
    detail: str = ""


def _one_line(exc: BaseException) -> str:
    """What a check's exception says: its message (a convention broken, or the task's own one-line error), else the
    exception's type and its message's first line (the task's own code failing)."""
    if isinstance(exc, _Broken | TaskError):
        return " ".join(str(exc).split())
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}".rstrip(": ")


def check_conventions(task: str | Task) -> list[Verdict]:
    """Each of ``task``'s conventions checked in :data:`CONVENTIONS`' order (the module docstring), up to the first it
    breaks; :class:`TaskError` for a task that cannot be found."""
    task = get_task(task)
    verdicts: list[Verdict] = []
    for convention, check in CONVENTIONS:
        if verdicts and verdicts[-1].status in ("broken", "not checked"):
            verdicts.append(Verdict(convention, "not checked"))
            continue
        try:
            check(task)
        except NotDeclared as exc:
            verdicts.append(Verdict(convention, "not declared", _one_line(exc)))
        except Exception as exc:  # noqa: BLE001 - the task's own code failing is the convention broken
            verdicts.append(Verdict(convention, "broken", _one_line(exc)))
        else:
            verdicts.append(Verdict(convention, "ok"))
    return verdicts


def check_task(task: str | Task) -> Task:
    """Verify ``task``'s conventions (module docstring); the task, if it keeps every one it declares. Raises
    :class:`TaskCheckError` for the first it breaks, and :class:`TaskError` for a task that cannot be found."""
    task = get_task(task)
    for verdict in check_conventions(task):
        if verdict.status == "broken":
            raise TaskCheckError(task, verdict.convention, verdict.detail)
    return task


def check_users_task(task: str | Task) -> Task:
    """:func:`check_task` for a task the project's own tests do not check (a dotted path, a Gymnasium env ID that no
    registered task wraps); a registered task as it is. What ``adapt`` and ``sweep run`` call before any trial."""
    task = get_task(task)
    return task if TASKS.get(task.name) is type(task) else check_task(task)

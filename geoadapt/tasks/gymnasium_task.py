"""Tasks over Gymnasium env IDs: a robot that already has an env registered with Gymnasium, its goal one of the env's
keyword arguments.

:class:`GymnasiumTask` builds the task's vector env with ``gymnasium.make_vec(ID, vectorization_mode="sync",
vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP}, goal=...)`` and gives it geoadapt's conventions
(:class:`SameStepInfo`): Gymnasium's ``SyncVectorEnv`` keeps an ended episode's last observation in an object array
and that step's info under ``info["final_info"]`` (its top level then holds the next episode's reset info), where
geoadapt reads one ``(num_envs, obs_dim)`` ``info["final_obs"]`` and every sub-env's ``info["is_success"]`` of the
step itself. The SyncVectorEnv resets sub-env ``i`` with ``seed + i``.

What the env says, the task reads from it: ``obs_dim`` and ``act_dim`` (1-D ``Box`` spaces; observations of another
float dtype, such as MuJoCo's float64, are cast to float32), ``action_box``, ``max_episode_steps`` (the ID's registered
time limit) and ``goal_dim`` (the declared goals' size, else the env's default goal's). A subclass declares the rest, as
any task does: ``base_goals``, ``target_goal``, ``geometry``, ``expert``, ``goal_reaching``, ``check_goal``'s
workspace. What it leaves undeclared raises :class:`~geoadapt.tasks.base.NotDeclared`, in one line naming what to
declare, where something needs it; so ``gym:ID`` alone is a task for what needs none of it (``check-task``, evaluating
a store on its own goals, ``pretrain --goals``) and is refused in one line elsewhere.

Names (:data:`geoadapt.tasks.base.RESOLVERS`): ``gym:ID`` (``gym:module:ID`` imports the module first, as
``gymnasium.make`` does: what a fresh process, a sweep's worker, needs to find an env registered on import), or a
bare ID in Gymnasium's registry. An ID that a registered task declares as its ``env_id`` is that task
(``geoadapt/CarGoal-v0`` is ``cargoal``, its shipped store and expert with it); any other is a :class:`GymnasiumTask`
over it, named ``gym:ID``.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pydantic
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec, VectorizeMode, load_env_creator
from gymnasium.vector import AutoresetMode, VectorWrapper

from geoadapt.goals import Goal
from geoadapt.tasks.base import RESOLVERS, TASKS, EnvParams, IntParam, NotDeclared, Task, TaskError, get_task

PREFIX = "gym:"
_SUBCLASS = "in a GymnasiumTask subclass (docs/extending.md)"


class GymParams(EnvParams):
    """The parameter of a Gymnasium env that geoadapt sets: its time limit (``gymnasium.make``'s own
    ``max_episode_steps``). A subclass's ``params_model`` adds the env's own keyword arguments."""

    max_episode_steps: IntParam | None = pydantic.Field(None, ge=1, le=1_000_000, description="decisions per "
                                                        "episode, the time limit [the task's max_episode_steps]")


def env_spec(env_id: str) -> EnvSpec:
    """The registered spec of ``env_id`` (``module:ID``: the module imported first); :class:`TaskError` in one line."""
    module, _, name = env_id.rpartition(":")
    if module:
        try:
            importlib.import_module(module)
        except Exception as exc:  # any failure to import is the user's module, named in one line
            raise TaskError(f"task {PREFIX}{env_id}: module {module} does not import ({type(exc).__name__}: "
                            f"{exc})") from None
    try:
        return gym.spec(name)
    except gym.error.Error as exc:
        raise TaskError(f"task {PREFIX}{env_id}: {exc}") from None


def _as_float32(obs: Any) -> np.ndarray:
    return np.asarray(obs, dtype=np.float32)


def float32_observations(env: gym.Env) -> gym.Env:
    """``env`` with observations of another float dtype (MuJoCo's float64) cast to float32, geoadapt's dtype (the
    space's bounds cast too)."""
    space = env.observation_space
    if isinstance(space, spaces.Box) and space.dtype != np.float32 and np.issubdtype(space.dtype, np.floating):
        box = spaces.Box(space.low.astype(np.float32), space.high.astype(np.float32), dtype=np.float32)
        return gym.wrappers.TransformObservation(env, _as_float32, box)
    return env


_VECTOR_KEYS = ("final_obs", "_final_obs", "final_info", "_final_info")


def step_info(info: Mapping[str, Any], done: np.ndarray) -> dict[str, Any]:
    """Every sub-env's info of the step itself: a SyncVectorEnv files an ended sub-env's under ``final_info`` (and its
    top level holds the next episode's reset info), which replaces that sub-env's row of each array key and its mask.
    ``final_obs`` / ``final_info`` and their masks are left out."""
    out = {k: v for k, v in info.items() if k not in _VECTOR_KEYS}
    final = info.get("final_info", {})
    n = len(done)
    for key, value in final.items():
        if key.startswith("_") or not isinstance(value, np.ndarray) or value.shape[:1] != (n,):
            continue
        here = out.get(key)
        if isinstance(here, np.ndarray) and here.shape == value.shape:
            merged = here.astype(np.result_type(here, value), copy=True)
        elif key not in out:
            merged = np.zeros_like(value)
        else:  # an array of another shape at the top level: not the same quantity, left as it is
            continue
        rows = done & np.asarray(final.get(f"_{key}", np.zeros(n, bool)), bool)
        merged[rows] = value[rows]
        mask = np.array(out.get(f"_{key}", np.zeros(n, bool)), dtype=bool)
        mask[done] = rows[done]
        out[key], out[f"_{key}"] = merged, mask
    return out


class SameStepInfo(VectorWrapper):
    """A ``SyncVectorEnv`` in ``SAME_STEP`` autoreset with geoadapt's info conventions (module docstring):
    ``info["final_obs"]`` one ``(num_envs, obs_dim)`` array (the returned observation in the rows of sub-envs that did
    not end, as :class:`~geoadapt.envs.vector.CarGoalVectorEnv` gives it), ``info["_final_obs"]`` the ended sub-envs,
    and ``info["is_success"]`` one bool per sub-env read from the step's own info under ``success_key`` (None: an
    episode succeeds when it terminates)."""

    def __init__(self, env: Any, success_key: str | None, task_name: str) -> None:
        super().__init__(env)
        self.success_key, self.task_name = success_key, task_name

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.env.step(actions)
        terminated, truncated = np.asarray(terminated, bool), np.asarray(truncated, bool)
        done = terminated | truncated
        out = step_info(info, done)
        out["is_success"], out["_is_success"] = self._success(out, terminated), np.ones(len(done), bool)
        if done.any():
            final = np.array(obs, copy=True)
            for i in np.flatnonzero(done):
                final[i] = info["final_obs"][i]
            out["final_obs"], out["_final_obs"] = final, done
        return obs, reward, terminated, truncated, out

    def _success(self, info: Mapping[str, Any], terminated: np.ndarray) -> np.ndarray:
        if self.success_key is None:
            return terminated.copy()
        key, n = self.success_key, len(terminated)
        present = np.asarray(info.get(f"_{key}", np.zeros(n, bool)), bool) if key in info else np.zeros(n, bool)
        if not present.all():
            raise TaskError(f"task {self.task_name}: the env's step info has no {key!r} for sub-env "
                            f"{int(np.flatnonzero(~present)[0])}: set success_key to the info key that says an "
                            "episode succeeded (None: success is termination)")
        return np.asarray(info[key]).astype(bool)


class _Undeclared:
    """Stands for a declaration a task lacks (its geometry): reading any attribute of it raises :class:`NotDeclared`,
    so that only what uses it is refused (a trial with ``prior: identity`` passes the geometry on unread)."""

    def __init__(self, message: str) -> None:
        self._message = message

    def __getattr__(self, attr: str) -> Any:
        if attr.startswith("__"):
            raise AttributeError(attr)
        raise NotDeclared(self._message)


class GymnasiumTask(Task):
    """A task over a Gymnasium env ID (module docstring). A subclass sets ``name`` and ``env_id`` and declares what
    geoadapt cannot read from the env; ``GymnasiumTask(ID)`` is the task ``gym:ID`` itself."""

    env_id: ClassVar[str] = ""
    """the Gymnasium env ID (``module:ID`` imports the module first)"""
    goal_kwarg: ClassVar[str] = "goal"
    """the env's keyword argument that takes the goal, a tuple of ``goal_dim`` numbers"""
    make_kwargs: ClassVar[Mapping[str, Any]] = {}
    """further keyword arguments of every ``gymnasium.make`` of the env"""
    wrappers: ClassVar[Sequence[Callable[[gym.Env], gym.Env]]] = ()
    """wrappers applied to each single env, in order (``FlattenObservation`` for a dict observation)"""
    success_key: ClassVar[str | None] = "is_success"
    """the key of the step info that says an episode succeeded; None: an episode succeeds when it terminates"""
    params_model = GymParams

    def __init__(self, env_id: str | None = None) -> None:
        if env_id is not None:
            self.env_id = env_id  # type: ignore[misc]  # the task gym:ID: its ID on the instance
        if not self.env_id:
            raise TaskError(f"task {type(self).__name__} sets no env_id (the Gymnasium env ID it wraps)")
        spec = env_spec(self.env_id)  # an unknown ID is refused here, in one line
        if spec.entry_point is None:
            raise TaskError(f"task {self.name}: env {self.env_id} registers no entry_point (a single env), which "
                            "GymnasiumTask vectorises in a SyncVectorEnv")
        if self._goal_parameter(spec) is False:
            raise TaskError(f"task {self.name}: env {self.env_id} takes no keyword argument {self.goal_kwarg!r}: set "
                            f"goal_kwarg to the one that takes the goal {_SUBCLASS}")
        self._spaces: tuple[Any, Any, dict[str, Any]] | None = None

    @property
    def name(self) -> str:  # type: ignore[override]  # a subclass's own name (a class attribute) comes first
        return PREFIX + self.env_id

    # -- what the env says ----------------------------------------------------------------------------------------
    def _probe(self) -> tuple[Any, Any, dict[str, Any]]:
        """The single env's observation and action spaces and its metadata, read once from one env built and closed."""
        if self._spaces is None:
            goal = self._declared("target_goal")
            env = self._single(self._make_kwargs(goal, {}, limit=False))
            try:
                self._spaces = (env.observation_space, env.action_space, dict(env.metadata))
            finally:
                env.close()
        return self._spaces

    def _box(self, space: Any, label: str) -> spaces.Box:
        if not isinstance(space, spaces.Box) or len(space.shape) != 1:
            raise TaskError(f"task {self.name}: env {self.env_id}'s {label} space is {space}, not a 1-D Box: add a "
                            f"wrapper that flattens it (wrappers = (gymnasium.wrappers.Flatten...,)) {_SUBCLASS}")
        return space

    @property
    def obs_dim(self) -> int:  # type: ignore[override]
        return int(self._box(self._probe()[0], "observation").shape[0])

    @property
    def act_dim(self) -> int:  # type: ignore[override]
        return int(self._box(self._probe()[1], "action").shape[0])

    @property
    def action_box(self) -> tuple[tuple[float, ...], tuple[float, ...]]:  # type: ignore[override]
        space = self._box(self._probe()[1], "action")
        return tuple(float(v) for v in space.low), tuple(float(v) for v in space.high)

    @property
    def max_episode_steps(self) -> int:  # type: ignore[override]
        limit = env_spec(self.env_id).max_episode_steps
        if limit is None:
            raise NotDeclared(f"task {self.name} declares no max_episode_steps and env {self.env_id} registers no "
                              f"time limit: declare max_episode_steps {_SUBCLASS} (every rollout runs whole episodes)")
        return int(limit)

    @property
    def goal_dim(self) -> int:  # type: ignore[override]
        target, bases = self._declared("target_goal"), self._declared("base_goals")
        goal = target if target else (bases[0] if bases else self._default_goal())
        if goal is None:
            raise NotDeclared(f"task {self.name} declares no goal_dim, and env {self.env_id} has no default "
                              f"{self.goal_kwarg!r} to read it from: declare goal_dim or the goals {_SUBCLASS}")
        return len(goal)

    def _goal_parameter(self, spec: EnvSpec) -> inspect.Parameter | bool | None:
        """The env constructor's parameter that takes the goal; True: a ``**kwargs`` that may; False: none takes it;
        None: its signature cannot be read."""
        try:
            creator = spec.entry_point if callable(spec.entry_point) else load_env_creator(spec.entry_point)
            params = inspect.signature(creator).parameters
        except (TypeError, ValueError, ImportError, AttributeError):
            return None
        if self.goal_kwarg in params:
            return params[self.goal_kwarg]
        return any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())

    def _default_goal(self) -> Goal | None:
        """The goal the env takes when given none: its registered kwargs', else its constructor's default."""
        spec = env_spec(self.env_id)
        kwargs = {**spec.kwargs, **self.make_kwargs}
        if self.goal_kwarg in kwargs:
            value = kwargs[self.goal_kwarg]
        else:
            param = self._goal_parameter(spec)
            value = param.default if isinstance(param, inspect.Parameter) else None
        try:
            return None if value is None or value is inspect.Parameter.empty else tuple(float(v) for v in value)
        except (TypeError, ValueError):
            return None

    # -- what a subclass declares ---------------------------------------------------------------------------------
    def _declared(self, attr: str) -> Any:
        try:
            return getattr(self, attr)
        except NotDeclared:
            return None

    @property
    def base_goals(self) -> tuple[Goal, ...]:  # type: ignore[override]
        raise NotDeclared(f"task {self.name} declares no base_goals (the goals its base policies were trained on): "
                          f"give pretrain --goals, or declare base_goals {_SUBCLASS}")

    @property
    def target_goal(self) -> Goal:  # type: ignore[override]
        raise NotDeclared(f"task {self.name} declares no target_goal: give the goal (--goal; goal: or targets: in a "
                          f"spec), or declare target_goal {_SUBCLASS}")

    @property
    def geometry(self) -> Any:  # type: ignore[override]
        return _Undeclared(f"task {self.name} declares no geometry (which observations are positions that move with "
                           f"the goal), which prior: rigid and prior: states need: set prior: identity, or declare "
                           f"geometry {_SUBCLASS}")

    def expert(self, obs: np.ndarray, goals: np.ndarray, **env_params: Any) -> np.ndarray:
        raise NotDeclared(f"task {self.name} declares no expert, which demos from the expert need: declare "
                          f"expert(obs, goals) {_SUBCLASS}")

    def check_goal(self, goal: Sequence[float]) -> Goal:
        if not len(goal) and self._declared("target_goal") is None:
            self.target_goal  # noqa: B018 - raises NotDeclared, naming the goal to give
        return super().check_goal(goal)

    def position(self, obs: np.ndarray) -> np.ndarray:
        """The robot's position (the geometry's first group); none, zero numbers, where no geometry is declared."""
        try:
            return super().position(obs)
        except NotDeclared:
            return np.asarray(obs)[..., :0]

    def env_defaults(self) -> dict[str, Any]:
        limit = self._declared("max_episode_steps")
        return {} if limit is None else {"max_episode_steps": limit}

    # -- the envs -------------------------------------------------------------------------------------------------
    def _make_kwargs(self, goal: Goal | None, kwargs: Mapping[str, Any], limit: bool = True) -> dict[str, Any]:
        """The keyword arguments of ``gymnasium.make``: ``make_kwargs``, then ``kwargs`` (a trial's env parameters),
        the task's time limit unless they set one (``limit``), and the goal under ``goal_kwarg``."""
        out = {**self.make_kwargs, **kwargs}
        if limit and out.get("max_episode_steps") is None:
            out["max_episode_steps"] = self.max_episode_steps
        if goal is not None:
            if not len(goal):  # a trial's goal left empty: its task's target, which this task may not declare
                self.target_goal  # noqa: B018 - raises NotDeclared if it does not
            out[self.goal_kwarg] = tuple(float(v) for v in goal)
        return out

    def make_vec(self, num_envs: int, goal: Goal | None = None, **kwargs: Any) -> SameStepInfo:
        env = gym.make_vec(self.env_id, num_envs=int(num_envs), vectorization_mode=VectorizeMode.SYNC,
                           vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP},
                           wrappers=[*self.wrappers, float32_observations], **self._make_kwargs(goal, kwargs))
        return SameStepInfo(env, self.success_key, self.name)

    def make_env(self, goal: Goal | None = None, **kwargs: Any) -> gym.Env:
        """``gymnasium.make`` of the env, with the task's wrappers: sub-env 0 of :meth:`make_vec`, as a single env."""
        return self._single(self._make_kwargs(goal, kwargs))

    def _single(self, make_kwargs: dict[str, Any]) -> gym.Env:
        env = gym.make(self.env_id, **make_kwargs)
        for wrapper in (*self.wrappers, float32_observations):
            env = wrapper(env)
        return env

    def make_render_env(self, goal: Goal, **kwargs: Any) -> gym.Env | None:
        if "rgb_array" not in self._probe()[2].get("render_modes", ()):
            return None
        return self.make_env(goal, render_mode="rgb_array", **kwargs)

    def env_config(self, env: Any, num_envs: int) -> dict[str, Any]:
        return {"task": self.name, "id": self.env_id, "num_envs": int(num_envs), **self.env_defaults()}


def resolve(name: str) -> Task | None:
    """``gym:ID``, or a bare ID in Gymnasium's registry, as a task (module docstring); None: not such a name."""
    if name.startswith(PREFIX):
        env_id = name[len(PREFIX):]
    elif ":" not in name and name in gym.registry:
        env_id = name
    else:
        return None
    if not env_id:
        raise TaskError(f"task {name!r}: gym:ENV_ID names a Gymnasium env ID (e.g. gym:geoadapt/CarGoal-v0)")
    bare = env_id.rpartition(":")[2]
    owner = next((cls for cls in TASKS.values() if cls.env_id and cls.env_id.rpartition(":")[2] == bare), None)
    if owner is not None:
        env_spec(env_id)  # gym:module:ID imports its module all the same
        return get_task(owner.name, require=False)
    return GymnasiumTask(env_id)


if resolve not in RESOLVERS:
    RESOLVERS.append(resolve)

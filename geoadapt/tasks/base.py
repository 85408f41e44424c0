"""The task interface: everything geoadapt needs to know about a robot and its goals, in one object.

A task is a subclass of :class:`Task` that declares, as class attributes and methods:

* its envs, single and vectorised (:meth:`Task.make_vec`, :meth:`Task.make_demo_env`, :meth:`Task.make_render_env`),
  with the conventions of :class:`geoadapt.envs.vector.CarGoalVectorEnv` (``SAME_STEP`` autoreset,
  ``info["final_obs"]``, ``info["is_success"]`` per sub-env, sub-env ``i`` reset with ``seed + i``);
* its goals: how many coordinates (``goal_dim``), the base goals the shipped base policies were trained on, the
  default target, and :meth:`Task.check_goal` (refusing a goal outside the robot's workspace);
* its expert (:meth:`Task.expert`), its success signal (``info["is_success"]``) and episode limits, and whether
  success is a place the robot reaches (:attr:`Task.goal_reaching`, what the state evidence needs);
* its geometry (:class:`Geometry`): which observation dimensions are positions that move with the goal, which are
  planar vectors that rotate, so that geometric priors (:mod:`geoadapt.adapters.rigid`) come from the task's own
  symmetry, not from one robot's constants;
* its shipped base-policy store (:meth:`Task.store_path`) and the optional package extra it needs;
* its env parameters (:attr:`Task.params_model`, validated by :meth:`Task.env_kwargs`): what a trial's ``env:`` may
  set (a dynamics variant, a start distribution, the time limit), passed as keyword arguments to the task's envs.

Tasks are found by name in :data:`TASKS` (:func:`register` adds one), by Gymnasium env ID (``gym:ENV_ID``,
:mod:`geoadapt.tasks.gymnasium_task`) or by dotted path, ``mypkg.tasks:MyTask`` (:func:`get_task`).
:func:`geoadapt.tasks.check_task` verifies these conventions (:mod:`geoadapt.tasks.check`).
"""

from __future__ import annotations

import importlib
import importlib.util
import numbers
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, ClassVar

import gymnasium as gym
import numpy as np
import pydantic

from geoadapt.errors import UsageError
from geoadapt.goals import Goal, as_goal, goal_name, parse_goal

DATA_DIR = Path(__file__).resolve().parent.parent / "data"


class TaskError(UsageError):
    """An unknown task, a dotted path that does not import or is not a task, or a task without its extra."""


class NotDeclared(TaskError, ValueError):
    """A part of a task it does not declare (its goals, geometry, expert: a task over a bare Gymnasium env ID,
    :mod:`geoadapt.tasks.gymnasium_task`), raised in one line naming what to declare by whatever needs it. A
    ``ValueError`` too, so that a goal check refused for it is the goal field's error; :func:`check_task` reports the
    convention as not declared rather than broken."""


@dataclass(frozen=True)
class Geometry:
    """The symmetry a task's observations declare.

    ``positions``: groups of observation indices, each a point (x, y[, z]) in the frame the goal lives in; a
    translation of the goal moves every group by the same shift, and a rotation about the vertical axis rotates
    the first two coordinates of each. ``planar_vectors``: index pairs (a heading, a velocity) that rotate with the
    plane and do not translate. ``action_vectors``: action index pairs that are world-frame vectors on the plane (a
    Cartesian displacement), which a rotation of the frame would rotate too: an observation alignment alone cannot
    express a rotation of such a task (its actions would need rotating back), only its translations.
    ``length_scale``: a typical distance of the task (metres), the scale of a prior's search over shifts.

    What the task's actuators may do, the symmetries of its action space (the candidates of action alignment's
    prior, :mod:`geoadapt.adapters.action_symmetry`): ``action_flips``, action indices an actuator may drive
    inverted (a motor wired the other way); ``action_swaps``, disjoint index pairs it may swap (crossed wiring);
    ``action_offsets``, indices it may bias (a misaligned rack). None declared: the identity alone."""

    positions: tuple[tuple[int, ...], ...]
    planar_vectors: tuple[tuple[int, int], ...] = ()
    action_vectors: tuple[tuple[int, int], ...] = ()
    length_scale: float = 1.0
    action_flips: tuple[int, ...] = ()
    action_swaps: tuple[tuple[int, int], ...] = ()
    action_offsets: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        dims = {len(p) for p in self.positions}
        if not self.positions or len(dims) != 1 or dims.pop() not in (2, 3):
            raise ValueError("Geometry.positions must be one or more groups of 2 or of 3 indices, all alike")
        swapped = [i for pair in self.action_swaps for i in pair]
        if any(len(pair) != 2 for pair in self.action_swaps) or len(set(swapped)) != len(swapped):
            raise ValueError("Geometry.action_swaps must be disjoint pairs of action indices")

    @property
    def obs_rotation(self) -> bool:
        """A rotation of the frame maps the task onto itself through the observations alone (its actions do not
        rotate: CarGoal's steer, gas and brake are the car's own)."""
        return not self.action_vectors

    @property
    def shift_dim(self) -> int:
        """Coordinates of a translation: 2 on the plane, 3 in space."""
        return len(self.positions[0])


def _real(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError("must be a number")
    return float(value)


def _integer(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError("must be an integer")
    return int(value)


#: Field types of an env parameter model: a real number (any int or float, NumPy's included; not a bool or a
#: string), an integer. Bounds go on the field: ``mass: RealParam | None = pydantic.Field(None, gt=0)``.
RealParam = Annotated[float, pydantic.BeforeValidator(_real)]
IntParam = Annotated[int, pydantic.BeforeValidator(_integer)]


class EnvParams(pydantic.BaseModel):
    """Base of a task's env parameter model (:attr:`Task.params_model`): unknown keys refused, numbers finite. Every
    field is Optional, None meaning "the env's default". With no fields (this class): a task without parameters."""

    model_config = pydantic.ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def _first(info: Mapping[str, Any]) -> dict[str, Any]:
    """Sub-env 0's entries of a one-sub-env vector env's ``info`` (its arrays; masks and ``final_obs`` left out)."""
    return {k: v[0] for k, v in info.items() if not k.startswith("_") and k != "final_obs"
            and isinstance(v, np.ndarray) and len(v) == 1}


class VectorAsEnv(gym.Env):
    """A one-sub-env vector env (``SAME_STEP`` autoreset) as a single Gymnasium env: an episode's last step returns
    its last observation (``final_obs``), and :meth:`reset` starts the next one.

    :meth:`reset` seeds the env's own ``np_random`` as Gymnasium's ``Env.reset`` does (``super().reset(seed=seed)``,
    what ``gymnasium.utils.env_checker.check_env`` verifies); the vector env draws the episode's start from its
    own generators, seeded with the same seed. Observations are copies: none is shared with a later step's."""

    def __init__(self, venv: Any) -> None:
        self.venv = venv
        self.observation_space, self.action_space = venv.single_observation_space, venv.single_action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, info = self.venv.reset(seed=seed, **({"options": options} if options else {}))
        return np.array(obs[0], copy=True), _first(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.venv.step(np.asarray(action)[None])
        done = bool(terminated[0] or truncated[0])
        last = info["final_obs"][0] if done else obs[0]
        return np.array(last, copy=True), float(reward[0]), bool(terminated[0]), bool(truncated[0]), _first(info)

    def close(self) -> None:
        self.venv.close()


class Task:
    """A task (module docstring). Subclasses set the class attributes and implement :meth:`make_vec` and
    :meth:`expert`; the rest have defaults."""

    name: ClassVar[str]
    obs_dim: ClassVar[int]
    act_dim: ClassVar[int]
    goal_dim: ClassVar[int] = 2
    base_goals: ClassVar[tuple[Goal, ...]]
    target_goal: ClassVar[Goal]
    max_episode_steps: ClassVar[int]
    """episode limit of evaluation and demos"""
    train_episode_steps: ClassVar[int | None] = None
    """episode limit of PPO training (base policies, online optimisers); None: ``max_episode_steps``"""
    geometry: ClassVar[Geometry]
    action_box: ClassVar[tuple[tuple[float, ...], tuple[float, ...]] | None] = None
    """(low, high) of the action box the env clips actions into (None: [-1, 1] on every dimension)"""
    store: ClassVar[str] = ""
    """the shipped base-policy store: a directory under ``geoadapt/data`` (empty: none shipped)"""
    extra: ClassVar[str | None] = None
    """the package extra the task needs (``pip install 'geoadapt[extra]'``), checked by :meth:`require`"""
    requires: ClassVar[tuple[str, ...]] = ()
    """the importable modules the extra provides"""
    expert_version: ClassVar[str] = "v1"
    """bump when the expert or the env changes behaviour, so that cached demo sets are not reused"""
    base_ppo: ClassVar[dict[str, Any]] = {}
    """PPO settings of its base policies, over the PPOConfig defaults (geoadapt.rl.base_policies)"""
    goal_reaching: ClassVar[bool] = False
    """success is a place: an episode succeeds, and terminates, when the robot's position (the geometry's first
    position group) reaches the goal, from one start distribution for every goal. What the state evidence
    (:mod:`geoadapt.evidence`: obs_align's default ``states`` prior, ``selection: states``) needs; a task that does
    not declare it is refused there in one line"""
    env_id: ClassVar[str | None] = None
    """the Gymnasium env ID registered for the task's env (None: none): ``--task ID`` and ``--task gym:ID`` name this
    task, its store and expert with it (:mod:`geoadapt.tasks.gymnasium_task`)"""
    params_model: ClassVar[type[pydantic.BaseModel]] = EnvParams
    """the env parameters a trial may set (its ``env:``): a pydantic model with ``extra="forbid"``, every field
    Optional with None meaning the env's default; validated and turned into env kwargs by :meth:`env_kwargs`"""

    # -- dependencies ---------------------------------------------------------------------------------------
    def require(self) -> None:
        """Raise :class:`TaskError` naming the extra to install when a module the task needs is missing."""
        for module in self.requires:
            try:
                missing = importlib.util.find_spec(module) is None
            except (ImportError, ValueError):  # a module blocked (None in sys.modules) or broken is missing too
                missing = True
            if missing:
                raise TaskError(f"task {self.name} needs the {self.extra!r} extra: pip install "
                                f"'geoadapt[{self.extra}]' (module {module} is not installed)")

    # -- goals ------------------------------------------------------------------------------------------------
    def check_goal(self, goal: Sequence[float]) -> Goal:
        """``goal`` as this task's goal; ``ValueError`` naming the problem (wrong size, not finite, outside the
        workspace)."""
        return as_goal(goal, self.goal_dim)

    def parse_goal(self, text: str) -> Goal:
        return self.check_goal(parse_goal(text, self.goal_dim))

    def goal_name(self, goal: Sequence[float]) -> str:
        return goal_name(goal)

    @property
    def action_bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        return self.action_box or ((-1.0,) * self.act_dim, (1.0,) * self.act_dim)

    @property
    def train_steps(self) -> int:
        return self.train_episode_steps or self.max_episode_steps

    # -- parameters ---------------------------------------------------------------------------------------------
    def env_kwargs(self, params: Mapping[str, Any] | None, *, label: str = "env") -> dict[str, Any]:
        """``params`` (a trial's ``env:``) validated against :attr:`params_model`, as the keyword arguments of
        :meth:`make_vec`, :meth:`make_env` and :meth:`make_demo_env`: only the keys given (None values dropped), so
        every other parameter stays the env's own default. ``ValueError`` in one line, prefixed with ``label``,
        naming an unknown key (and the known ones) or a bad value."""
        if params is None:
            return {}
        if not isinstance(params, Mapping):
            raise ValueError(f"{label}: expected a mapping of parameter names to values, got {type(params).__name__}")
        known = self.params_model.model_fields
        for key in params:
            if key not in known:
                raise ValueError(f"{label}: unknown parameter {key!r} (known: {', '.join(sorted(known)) or 'none'})")
        try:
            model = self.params_model.model_validate(dict(params))
        except pydantic.ValidationError as exc:
            raise ValueError(_one_line(exc, label)) from None
        return {k: getattr(model, k) for k in params if getattr(model, k) is not None}

    def env_defaults(self) -> dict[str, Any]:
        """The value each parameter of :attr:`params_model` takes when a trial leaves it out (the env's own default,
        in evaluation and the demos), for the tracking layer to record what a trial used. A parameter missing here
        has a default this task does not state (a plugin's env): it is recorded as ``default``."""
        return {}

    # -- envs -------------------------------------------------------------------------------------------------
    def make_vec(self, num_envs: int, goal: Goal | None = None, **kwargs: Any) -> Any:
        """A vector env of ``num_envs`` sub-envs on ``goal`` (conventions in the module docstring); ``kwargs``
        the env's own options (``max_episode_steps``, ...)."""
        raise NotImplementedError

    def make_env(self, goal: Goal | None = None, **kwargs: Any) -> Any:
        """One Gymnasium env (no autoreset: the caller resets), for libraries that build their own vector envs
        (default: :meth:`make_vec` with one sub-env, seen as a single env)."""
        return VectorAsEnv(self.make_vec(1, goal=goal, **kwargs))

    def make_demo_env(self, goal: Goal, **kwargs: Any) -> Any:
        """The one-env vector env expert demos are collected in (default: :meth:`make_vec` with one env)."""
        return self.make_vec(1, goal=goal, **kwargs)

    def frame_skip(self, env: Any) -> int:
        """Simulation steps per decision in ``env`` (what a demo file records; default 1)."""
        return int(getattr(env, "frame_skip", 1))

    def make_render_env(self, goal: Goal, **kwargs: Any) -> Any | None:
        """A single env with ``render_mode="rgb_array"`` for an episode's frames (None: the task does not
        render)."""
        return None

    def expert(self, obs: np.ndarray, goals: np.ndarray, **env_params: Any) -> np.ndarray:
        """The scripted expert's actions ``(n, act_dim)`` for observations ``(n, obs_dim)`` and the true goals
        ``(n, goal_dim)`` (or one goal); ``env_params``: the env's parameters (``env_kwargs``), which an expert
        that should act well under changed dynamics may read."""
        raise NotImplementedError

    def expert_id(self, env_params: dict[str, Any]) -> str:
        """The expert's identity for the demo cache under ``env_params`` (default: :attr:`expert_version`)."""
        return self.expert_version

    def trajectory_frame(self, trajectory: Sequence[Sequence[float]] | None,
                         goal: Goal) -> tuple[np.ndarray, tuple[float, float, float, float]] | None:
        """An RGB image of an adapted trajectory on the task's scene and its (x0, x1, y0, y1) extent in metres, for
        the report's figure (None: the report draws the path from above)."""
        return None

    def position(self, obs: np.ndarray) -> np.ndarray:
        """The robot's position in observations ``(..., obs_dim)`` (the first position group)."""
        return np.asarray(obs)[..., list(self.geometry.positions[0])]

    def env_config(self, env: Any, num_envs: int) -> dict[str, Any]:
        """What a base-policy manifest records about the env it was trained in."""
        return {"task": self.name, "num_envs": int(num_envs)}

    # -- the shipped store --------------------------------------------------------------------------------------
    def store_path(self) -> Path | None:
        return DATA_DIR / self.store if self.store else None

    def __repr__(self) -> str:
        return f"<task {self.name}>"


def _one_line(exc: pydantic.ValidationError, label: str) -> str:
    err = exc.errors()[0]
    msg = err["msg"].removeprefix("Value error, ").removeprefix("Input ")  # "should be greater than 0"
    if not err["loc"]:  # the model's own check across fields
        return f"{label}: {msg}"
    name = ".".join(str(p) for p in err["loc"])
    return f"{label}: parameter {name!r} {msg[:1].lower()}{msg[1:]}, got {err['input']!r}"


#: The registered tasks by name (:func:`register`).
TASKS: dict[str, type[Task]] = {}
_INSTANCES: dict[str, Task] = {}
#: What a task name that is not registered may also be, tried before a dotted path: functions ``name -> Task | None``
#: (None: not theirs). :mod:`geoadapt.tasks.gymnasium_task` adds ``gym:ENV_ID`` and Gymnasium's registered IDs.
RESOLVERS: list[Callable[[str], Task | None]] = []


def register(cls: type[Task]) -> type[Task]:
    """Register a task class under its ``name`` (a class decorator)."""
    if not (isinstance(cls, type) and issubclass(cls, Task)) or not getattr(cls, "name", None):
        raise TypeError(f"{cls!r} is not a Task subclass with a name")
    TASKS[cls.name] = cls
    return cls


def known_tasks() -> str:
    return ", ".join(TASKS)


def _resolve(name: str) -> Task | None:
    for resolver in RESOLVERS:
        found = resolver(name)
        if found is not None:
            return found
    return None


def _import_task(path: str) -> Task:
    module_name, _, attr = path.partition(":")
    if not module_name or not attr:
        raise TaskError(f"task {path!r}: a dotted path is module:Class (e.g. mypkg.tasks:MyTask)")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # any failure to import is the user's path, named in one line
        raise TaskError(f"task {path!r}: module {module_name} does not import ({type(exc).__name__}: {exc})") from None
    obj = getattr(module, attr, None)
    if obj is None:
        raise TaskError(f"task {path!r}: module {module_name} has no {attr}")
    if isinstance(obj, type) and issubclass(obj, Task):
        obj = obj()
    if not isinstance(obj, Task):
        raise TaskError(f"task {path!r}: {attr} is not a geoadapt.tasks.Task subclass")
    return obj


def get_task(task: str | Task, require: bool = True) -> Task:
    """The task named ``task`` (a registered name, a name of :data:`RESOLVERS` such as ``gym:ENV_ID``, or
    ``module:Class``; a :class:`Task` passes through), its extra checked (:meth:`Task.require`) unless ``require`` is
    false. Raises :class:`TaskError` in one line."""
    if isinstance(task, Task):
        obj = task
    elif not isinstance(task, str) or not task:
        raise TaskError(f"task must be a name or module:Class, got {task!r}")
    elif task in _INSTANCES:
        obj = _INSTANCES[task]
    else:
        if task in TASKS:
            obj = TASKS[task]()
        elif (found := _resolve(task)) is not None:
            obj = found
        elif ":" in task:
            obj = _import_task(task)
        else:
            raise TaskError(f"unknown task {task!r} (known: {known_tasks()}; or module:Class, or gym:ENV_ID)")
        _INSTANCES[task] = obj
    if require:
        obj.require()
    return obj

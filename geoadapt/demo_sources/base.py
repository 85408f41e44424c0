"""What a reader of recorded demonstrations is, and the checks every reader applies.

A reader turns one format (a geoadapt npz, a Minari dataset, ...) into a :class:`Recording`: its episodes, in
order, each an :class:`Episode` of float32 arrays already checked against the task by the helpers here
(:func:`float_rows`, :func:`flag_rows`), so that every format's mismatch reads the same: one line naming the file,
the episode and the field. The action box and the first-N take are generic (:mod:`geoadapt.demo_sources`).
Nothing here names a format.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from geoadapt.errors import UsageError
from geoadapt.tasks import Goal, Task


class DemoSourceError(UsageError):
    """A demo source that cannot be used: missing, corrupt, recorded on another env, or not the task's shapes,
    dtypes or values. The message is one line naming the source (its file), and the episode and field where
    they apply."""


@dataclass(frozen=True)
class Need:
    """How much of a recording the trial takes: its first ``episodes`` whole episodes, or its first ``timesteps``
    timesteps (None both: all of it). A reader may stop reading once it holds this much."""

    episodes: int | None = None
    timesteps: int | None = None

    def met_by(self, episodes: int, timesteps: int) -> bool:
        """Whether ``episodes`` episodes of ``timesteps`` timesteps in all hold what is needed."""
        if self.episodes is not None:
            return episodes >= self.episodes
        return self.timesteps is not None and timesteps >= self.timesteps


@dataclass(frozen=True)
class Episode:
    """One recorded episode of ``T`` timesteps, checked: ``obs``/``next_obs`` ``[T, obs_dim]``, ``actions`` ``[T,
    act_dim]``, ``rewards``, ``terminated``, ``truncated`` ``[T]``. ``where`` names its file and episode for a
    message; ``action_field`` is what its format calls the actions."""

    where: str
    obs: np.ndarray
    next_obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    action_field: str = "actions"

    def __len__(self) -> int:
        return len(self.obs)


@dataclass(frozen=True)
class Recording:
    """What a reader read: the episodes (in order), the goal the recording names (None: none), a short
    ``name`` (the MLflow dataset's) and ``origin``, its description (format, location, what it says of itself)."""

    episodes: list[Episode]
    goal: Goal | None
    name: str
    origin: dict[str, str] = field(default_factory=dict)
    seed: int = 0
    frame_skip: int = 0
    """simulation steps per decision of the recording's env (0: it does not say)"""
    noise: float = 0.0


class Reader(ABC):
    """One format of recorded demonstrations. ``scheme`` names it in a SOURCE (``scheme:LOCATION``); a reader
    that also reads plain paths says which (:meth:`claims`). A reader that can write its format implements
    :meth:`write` (``geoadapt demos --format SCHEME``)."""

    scheme: ClassVar[str]
    description: ClassVar[str]
    """what LOCATION is, for messages and help (e.g. ``a geoadapt npz file or a directory of them``)"""
    paths: ClassVar[bool] = True
    """LOCATION is a filesystem path (resolved against a spec file's directory); False: a name (a dataset id)"""

    def claims(self, path: Path) -> bool:
        """Whether this reader reads the plain path ``path`` (given with no scheme)."""
        return False

    @abstractmethod
    def read(self, location: str, task: Task, need: Need) -> Recording:
        """The recording at ``location`` for ``task``, at least what ``need`` asks for when it holds that much
        (all of it otherwise); :class:`DemoSourceError` on anything that does not fit the task."""

    def write(self, demos: Any, location: str, task: Task, env: dict[str, Any]) -> str:
        """Write ``demos`` (a :class:`geoadapt.demos.Demos` of ``task`` under env parameters ``env``) at
        ``location``; returns where it went. Atomic: complete or not at all."""
        raise DemoSourceError(f"demos cannot be written as {self.scheme}")

    def check_writable(self, location: str) -> None:
        """Raise :class:`DemoSourceError` before any work when :meth:`write` could not write at ``location``."""
        if not self.writes:
            raise DemoSourceError(f"demos cannot be written as {self.scheme}")

    @property
    def writes(self) -> bool:
        return type(self).write is not Reader.write


# -- the checks every reader applies --------------------------------------------------------------------------
def float_rows(value: Any, where: str, name: str, width: int, rows: int | None = None) -> np.ndarray:
    """``value`` as float32 ``[rows, width]`` (``width`` 0: ``[rows]``): a floating-point array of that shape with
    finite values, or a :class:`DemoSourceError` naming ``where`` and the field ``name``."""
    arr = np.asarray(value)
    floating = np.issubdtype(arr.dtype, np.floating)
    if not floating and not (width == 0 and np.issubdtype(arr.dtype, np.integer)):
        raise DemoSourceError(f"{where}: field {name!r} has dtype {arr.dtype}, expected floating point numbers")
    n = rows if rows is not None else (arr.shape[0] if arr.ndim else -1)
    shape = (n, width) if width else (n,)
    if arr.shape != shape:
        dims = [str(rows) if rows is not None else "T"] + ([str(width)] if width else [])
        expected = f"({dims[0]},)" if len(dims) == 1 else f"({', '.join(dims)})"
        raise DemoSourceError(f"{where}: field {name!r} has shape {tuple(arr.shape)}, expected {expected}")
    out = arr.astype(np.float32)
    bad = ~np.isfinite(out)
    if bad.any():
        step = int(np.argwhere(bad)[0][0])
        raise DemoSourceError(f"{where}: field {name!r} holds a non-finite value at step {step} "
                              f"({arr.reshape(len(arr), -1)[step].tolist()})")
    return out


def flag_rows(value: Any, where: str, name: str, rows: int) -> np.ndarray:
    """``value`` as bool ``[rows]``: booleans (or integers 0 and 1), or a :class:`DemoSourceError`."""
    arr = np.asarray(value)
    if arr.shape != (rows,):
        raise DemoSourceError(f"{where}: field {name!r} has shape {tuple(arr.shape)}, expected ({rows},)")
    if arr.dtype != np.bool_:
        if not np.issubdtype(arr.dtype, np.integer) or not np.isin(arr, (0, 1)).all():
            raise DemoSourceError(f"{where}: field {name!r} has dtype {arr.dtype}, expected booleans")
    return arr.astype(bool)


def episode_of(where: str, obs: Any, next_obs: Any, actions: Any, rewards: Any, terminated: Any, truncated: Any,
               task: Task, names: dict[str, str] | None = None) -> Episode:
    """An :class:`Episode` from its raw arrays, each checked (:func:`float_rows`, :func:`flag_rows`) against
    ``task``'s sizes; ``names``: what the format calls a field, for the message (default: the field's own name).
    ``rewards`` None: not recorded (zeros)."""
    names = {"obs": "obs", "next_obs": "next_obs", "actions": "actions", "rewards": "rewards",
             "terminated": "terminated", "truncated": "truncated", **(names or {})}
    obs = float_rows(obs, where, names["obs"], task.obs_dim)
    n = len(obs)
    if n == 0:
        raise DemoSourceError(f"{where}: holds no timesteps")
    ends = {k: flag_rows(v, where, names[k], n) for k, v in (("terminated", terminated), ("truncated", truncated))}
    for key, flags in ends.items():
        if flags[:-1].any():
            raise DemoSourceError(f"{where}: field {names[key]!r} ends the episode at step "
                                  f"{int(np.flatnonzero(flags)[0])}, before its last step ({n - 1})")
    return Episode(
        where=where, obs=obs,
        next_obs=float_rows(next_obs, where, names["next_obs"], task.obs_dim, n),
        actions=float_rows(actions, where, names["actions"], task.act_dim, n),
        rewards=np.zeros(n, np.float32) if rewards is None else float_rows(rewards, where, names["rewards"], 0, n),
        action_field=names["actions"], **ends)


def check_goal(value: Any, task: Task, where: str) -> Goal | None:
    """The goal a recording names (None: none), checked by the task, or a :class:`DemoSourceError`."""
    if value is None:
        return None
    try:
        return task.check_goal(tuple(np.asarray(value, dtype=np.float64).reshape(-1)))
    except (ValueError, TypeError) as exc:
        raise DemoSourceError(f"{where}: its goal {value!r} is not one of task {task.name}'s ({exc})") from None

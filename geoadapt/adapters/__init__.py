"""Target policy classes of the paper (section 3) and the baselines, by name: :data:`ADAPTERS` is the only list.

``build_adapter(name, bases, base_index, epsilon, seed)``: each class builds itself (``Adapter.build``):
single-base classes use ``bases[base_index]``, switching classes all bases, a class with no base none.
Deterministic evaluation mode: see :mod:`geoadapt.adapters.base`. A new class is one file and one
:func:`register` call (or a line in :data:`ADAPTERS`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from geoadapt.adapters.action_align import ActionAlign
from geoadapt.adapters.action_realign import ActionRealign
from geoadapt.adapters.base import Adapter, ClassFields, SingleBaseAdapter
from geoadapt.adapters.hard_switch import HardSwitch, hysteresis
from geoadapt.adapters.obs_action_align import ObsActionAlign
from geoadapt.adapters.obs_align import ObsAlign
from geoadapt.adapters.residual import Residual
from geoadapt.adapters.scratch import Scratch
from geoadapt.adapters.soft_switch import SoftSwitch
from geoadapt.errors import UsageError
from geoadapt.policies.mlp import GaussianMLPPolicy
from geoadapt.tasks import DEFAULT_TASK, Task, get_task

ADAPTERS: dict[str, type[Adapter]] = {
    "obs_align": ObsAlign,
    "action_align": ActionAlign,
    "action_realign": ActionRealign,
    "soft_switch": SoftSwitch,
    "hard_switch": HardSwitch,
    "residual": Residual,
    "scratch": Scratch,
    "obs_action_align": ObsActionAlign,
}


def register(cls: type[Adapter]) -> type[Adapter]:
    """Add a target class to :data:`ADAPTERS` under its ``name`` (usable as a class decorator); trials, sweep
    specs and the report then know it. A name taken by another class is refused."""
    if not (isinstance(cls, type) and issubclass(cls, Adapter)) or not cls.name:
        raise ValueError(f"{cls!r} is not a named Adapter subclass")
    if ADAPTERS.get(cls.name, cls) is not cls:
        raise ValueError(f"target class {cls.name!r} is already registered ({ADAPTERS[cls.name].__name__})")
    ADAPTERS[cls.name] = cls
    return cls


class BaseMismatchError(UsageError, ValueError):
    """A target class cannot be built over these bases (one line: the class, the base and why)."""


def check_bases(name: str, bases: Sequence[GaussianMLPPolicy]) -> None:
    """Refuse target class ``name`` over ``bases`` that lack what it is built on: a class that needs the bases'
    penultimate features (``needs_features``) over a base whose ``features_missing`` says why it has none."""
    cls = ADAPTERS.get(name)
    if cls is None or not cls.needs_features:
        return
    for base in bases:
        reason = getattr(base, "features_missing", None)
        if reason:
            raise BaseMismatchError(f"target class {name} needs the bases' penultimate features h = pi_-1(s): "
                                    f"{reason}")


def build_adapter(name: str, bases: Sequence[GaussianMLPPolicy], base_index: int | None = None,
                  epsilon: float | None = None, seed: int = 0, fields: ClassFields | None = None,
                  task: str | Task = DEFAULT_TASK) -> Adapter:
    """A fresh (identity-initialised where the class has an identity) adapter of class ``name`` for ``task`` (a
    registered name, ``module:Class`` or a :class:`~geoadapt.tasks.Task`): its action box is the task's, and a
    class without bases, given none, is sized by the task. ``fields``: the class's own fields (None: its
    defaults, with ``epsilon`` where the class has one)."""
    if name not in ADAPTERS:
        raise ValueError(f"unknown target class {name!r}; known: {', '.join(ADAPTERS)}")
    cls = ADAPTERS[name]
    if cls.uses_bases and not bases:
        raise ValueError(f"{name} needs base policies")
    check_bases(name, bases)
    if fields is None:
        given = {"epsilon": epsilon} if epsilon is not None else {}
        fields = cls.fields_model(**{k: v for k, v in given.items() if k in cls.fields_model.model_fields})
    spec = get_task(task, require=False)
    generator = torch.Generator().manual_seed(int(seed))
    adapter = cls.build(bases, base_index, fields, generator) if bases else cls.build_for_task(spec, fields, generator)
    return adapter.set_action_box(*spec.action_bounds)


__all__ = ["ADAPTERS", "Adapter", "BaseMismatchError", "ClassFields", "SingleBaseAdapter", "build_adapter",
           "check_bases", "hysteresis", "register"]

"""Goals as plain tuples of coordinates: parsing, validation and stable names. A task says how many coordinates
its goals have (:attr:`geoadapt.tasks.Task.goal_dim`); CarGoal's are ``(x, y)`` in metres."""

from __future__ import annotations

import math
from collections.abc import Sequence

Goal = tuple[float, ...]


def goal_name(goal: Sequence[float]) -> str:
    """A stable, filesystem-safe name for a goal, e.g. ``goal_30_0``, ``goal_m30_0`` or ``goal_0p1_0p8_0p2``."""

    def fmt(v: float) -> str:
        return f"{v:g}".replace("-", "m").replace(".", "p")

    return "goal_" + "_".join(fmt(float(v)) for v in goal)


def _coords(dim: int) -> str:
    return {2: "X,Y", 3: "X,Y,Z"}.get(dim, ",".join(f"G{i}" for i in range(dim)))


def _words(dim: int) -> str:
    return {2: "two", 3: "three"}.get(dim, str(dim))


def parse_coords(text: str) -> Goal:
    """Parse ``"X,Y[,...]"``, any number of finite numbers, into a goal whose size its task checks
    (:meth:`geoadapt.tasks.Task.check_goal`); raises ``ValueError`` with a readable message."""
    try:
        values = tuple(float(p) for p in str(text).split(","))
    except ValueError:
        raise ValueError(f"expected numbers separated by commas (X,Y or X,Y,Z: the task's goal_dim), got "
                         f"{text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"goal coordinates must be finite, got {text!r}")
    return values


def parse_goal(text: str, dim: int = 2) -> Goal:
    """Parse ``"X,Y"`` (``dim`` numbers) into a goal; raises ``ValueError`` with a readable message."""
    parts = [p.strip() for p in str(text).split(",")]
    words = _words(dim)
    if len(parts) != dim:
        raise ValueError(f"expected {words} numbers {_coords(dim)}, got {text!r}")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise ValueError(f"expected {words} numbers {_coords(dim)}, got {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"goal coordinates must be finite, got {text!r}")
    return values


def as_goal(value: Sequence[float], dim: int = 2) -> Goal:
    """``value`` as a goal of ``dim`` finite coordinates; raises ``ValueError`` naming the problem."""
    if isinstance(value, str) or len(value) != dim:
        names = {2: " (x, y)", 3: " (x, y, z)"}.get(dim, "")
        raise ValueError(f"a goal is {_words(dim)} numbers{names}, got {value!r}")
    values = tuple(float(v) for v in value)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"goal coordinates must be finite, got {value!r}")
    return values

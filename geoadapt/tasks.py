"""The CarGoal task family in one place: base goals, the default target goal, and goal parsing.

The three base goals lie 30 m from the start region at 0, 90 and 180 degrees. The default target goal lies
at 45 degrees, also 30 m away: outside the convex hull of the base goals (the paper's switching setting),
and an exact rotation of a base goal (so an observation alignment can express it exactly).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Goal = tuple[float, float]

GOAL_DISTANCE = 30.0
BASE_GOALS: tuple[Goal, ...] = ((30.0, 0.0), (0.0, 30.0), (-30.0, 0.0))
TARGET_GOAL: Goal = (GOAL_DISTANCE * math.cos(math.pi / 4), GOAL_DISTANCE * math.sin(math.pi / 4))


def goal_name(goal: Sequence[float]) -> str:
    """A stable, filesystem-safe name for a goal, e.g. ``goal_30_0`` or ``goal_m30_0``."""

    def fmt(v: float) -> str:
        text = f"{v:g}".replace("-", "m").replace(".", "p")
        return text

    return f"goal_{fmt(float(goal[0]))}_{fmt(float(goal[1]))}"


def parse_goal(text: str) -> Goal:
    """Parse ``"X,Y"`` into a goal; raises ``ValueError`` with a readable message."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 2:
        raise ValueError(f"expected two numbers X,Y, got {text!r}")
    try:
        x, y = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"expected two numbers X,Y, got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"goal coordinates must be finite, got {text!r}")
    return (x, y)


def as_goal(value: Sequence[float]) -> Goal:
    if len(value) != 2:
        raise ValueError(f"a goal is two numbers (x, y), got {value!r}")
    x, y = float(value[0]), float(value[1])
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"goal coordinates must be finite, got {value!r}")
    return (x, y)

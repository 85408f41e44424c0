"""The Sawyer reach task's goals and the arm's workspace: the base goals and the target (exact rotations of one
another about the robot base's vertical axis), the workspace check of a goal, and the hand's start distribution.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from geoadapt.envs.sawyer_sim import (
    BASE_AXIS_XY,
    GOAL_DIM,
    HAND_INIT_POS,
    MOCAP_HIGH,
    MOCAP_LOW,
    REACH_CENTER,
    REACH_RADIUS,
)

# -- goals --------------------------------------------------------------------------------------------------
GOAL_RADIUS = 0.75  # horizontal distance of every goal from the base axis (m)
GOAL_HEIGHT = 0.25  # height of every goal (m)
BASE_AZIMUTHS_DEG = (75.0, 90.0, 105.0)
TARGET_AZIMUTH_DEG = 120.0


def goal_at(azimuth_deg: float, radius: float = GOAL_RADIUS, height: float = GOAL_HEIGHT) -> tuple[float, float, float]:
    """The point at ``azimuth_deg`` (degrees from +x, counter-clockwise seen from above) about the base axis, at
    ``radius`` from it and ``height`` (coordinates within 1e-12 of zero are zero: 90 degrees gives x = 0.0)."""
    a = math.radians(azimuth_deg)
    x, y = BASE_AXIS_XY[0] + radius * math.cos(a), BASE_AXIS_XY[1] + radius * math.sin(a)
    return (0.0 if abs(x) < 1e-12 else x, 0.0 if abs(y) < 1e-12 else y, float(height))


#: Base goals: 0.75 m from the base axis, 0.25 m high, at azimuths 75, 90 and 105 degrees (90 is straight ahead
#: of the base, through Meta-World's hand start). Equal radius and height make each an exact rotation of the
#: others about the base axis; 15 degrees apart they are 0.196 m apart (four success radii), distinct tasks.
BASE_GOALS: tuple[tuple[float, float, float], ...] = tuple(goal_at(a) for a in BASE_AZIMUTHS_DEG)
#: The default target: the same radius and height at 120 degrees, outside the base goals' azimuth range and so
#: outside their convex hull (0.196 m from the nearest base goal), and an exact rotation of each base goal
#: (by 15, 30, 45 degrees). It lies inside the mocap box (x = -0.375 > -0.5) and the arm's reach.
TARGET_GOAL: tuple[float, float, float] = goal_at(TARGET_AZIMUTH_DEG)



def check_goal(goal: Sequence[float]) -> tuple[float, float, float]:
    """Parse and check a goal ``(x, y, z)`` in metres; raises ``ValueError`` naming the bound it breaks.

    A goal is in the arm's workspace when it lies in Meta-World's mocap box (``MOCAP_LOW``..``MOCAP_HIGH``: the
    hand can be put on it, and the tcp then lies 4.5 cm below it, inside the success radius) and within
    ``REACH_RADIUS`` of ``REACH_CENTER`` (where the hand actually follows its mocap target).
    """
    values = list(goal) if not isinstance(goal, str) else []
    if len(values) != GOAL_DIM:
        raise ValueError(f"a Sawyer goal is three numbers (x, y, z), got {goal!r}")
    try:
        x, y, z = (float(v) for v in values)
    except (TypeError, ValueError):
        raise ValueError(f"a Sawyer goal is three numbers (x, y, z), got {goal!r}") from None
    if not all(math.isfinite(v) for v in (x, y, z)):
        raise ValueError(f"goal coordinates must be finite, got {goal!r}")
    for axis, v, lo, hi in zip("xyz", (x, y, z), MOCAP_LOW, MOCAP_HIGH, strict=True):
        if v < lo:
            raise ValueError(f"goal {axis}={v:g} is below the workspace's lower bound {axis} >= {lo:g} "
                             f"(Meta-World's mocap box)")
        if v > hi:
            raise ValueError(f"goal {axis}={v:g} is above the workspace's upper bound {axis} <= {hi:g} "
                             f"(Meta-World's mocap box)")
    reach = math.dist((x, y, z), REACH_CENTER)
    if reach > REACH_RADIUS:
        raise ValueError(f"goal {(x, y, z)} is {reach:.3f} m from {REACH_CENTER}, beyond the arm's reach bound "
                         f"{REACH_RADIUS} m")
    return (x, y, z)


def sample_hand_start(rng: np.random.Generator, radius: float, dz: float,
                      center: Sequence[float] = HAND_INIT_POS) -> np.ndarray:
    """A hand start: uniform on the horizontal disc of ``radius`` around ``center``, height ``center_z ± dz``."""
    r = radius * math.sqrt(rng.random())
    phi = 2.0 * math.pi * rng.random()
    h = dz * (2.0 * rng.random() - 1.0)
    return np.array([center[0] + r * math.cos(phi), center[1] + r * math.sin(phi), center[2] + h])



def parse_goals(goals: Sequence[Sequence[float]], n: int) -> np.ndarray:
    parsed = np.array([check_goal(g) for g in goals], dtype=np.float64).reshape(-1, GOAL_DIM)
    if len(parsed) == 1:
        parsed = np.repeat(parsed, n, axis=0)
    if parsed.shape != (n, GOAL_DIM):
        raise ValueError(f"goals must hold 1 or num_envs={n} goals, got {len(parsed)}")
    return parsed

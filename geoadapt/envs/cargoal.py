"""CarGoal: drive a top-down car to a goal point it cannot see."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import pymunk
from gymnasium import spaces

from geoadapt.envs.dynamics import SCALAR_OPS, CarParams, chassis_forces, steer_towards
from geoadapt.envs.render import render_frame
from geoadapt.goals import as_goal

PHYSICS_HZ = 50.0
PHYSICS_DT = 1.0 / PHYSICS_HZ
DEFAULT_FRAME_SKIP = 4  # 12.5 Hz control: one policy decision holds its action for 4 physics steps
MAX_EPISODE_STEPS = 1000
DEFAULT_GOAL = (30.0, 0.0)  # the first of the task's base goals (geoadapt.tasks.cargoal)
ARENA_HALF_SIZE = 50.0  # m: the car leaves the square arena |x|, |y| <= this (an episode's failure)
TWO_PI = 2.0 * math.pi

# Observation layout (float32, world frame). Under a rigid motion of the plane x -> R x + t the position
# maps to R p + t, the heading (cos, sin) and the velocity to R(.), yaw rate and steering are unchanged:
# the whole observation transforms affinely, so an affine T(s) can express "drive to this other goal".
OBS_X, OBS_Y, OBS_COS, OBS_SIN, OBS_VX, OBS_VY, OBS_OMEGA, OBS_STEER = range(8)
OBS_NAMES = ("x", "y", "cos_heading", "sin_heading", "vx", "vy", "yaw_rate", "steer_angle")
OBS_DIM = len(OBS_NAMES)
ACT_DIM = 3
#: What a rigid motion of the plane moves: the position, and the planar vectors (heading, velocity) it rotates.
OBS_POSITION = (OBS_X, OBS_Y)
OBS_PLANAR_VECTORS = ((OBS_COS, OBS_SIN), (OBS_VX, OBS_VY))


@dataclass(frozen=True)
class RewardWeights:
    """The paper's three reward terms, per timestep, before ``scale``.

    * getting near the goal: ``progress * (d_prev - d)`` (metres gained this step) and
      ``- distance * d / d0`` (a small pull towards the goal, ``d0`` the start distance),
    * pointing towards it: ``- heading * |heading error|`` (radians between heading and goal bearing),
    * reaching it: ``+ success`` once, on entering the goal region; ``- out_of_arena`` on leaving the arena.

    Everything is multiplied by ``scale`` (0.1) so returns stay O(1) for PPO's value loss.
    """

    progress: float = 1.0
    heading: float = 0.05
    distance: float = 0.01
    success: float = 10.0
    out_of_arena: float = 10.0
    scale: float = 0.1


def sample_start(
    rng: np.random.Generator, start_radius: float, start_heading: float = 0.0, start_heading_range: float = TWO_PI
) -> tuple[float, float, float]:
    """Start pose ``(x, y, heading)``: position uniform on a disc of ``start_radius`` around the origin, heading
    uniform on the interval of width ``start_heading_range`` centred on ``start_heading`` (by default the whole
    circle, ``[-pi, pi)``), with straight wheels.

    Always three draws of ``rng.random()`` (radius, bearing, heading) whatever the parameters, so the same seed
    gives the same start positions under any heading interval; at the defaults the arithmetic is exactly that of
    ``2 pi u - pi``. With the whole circle the distribution is invariant under rotations about the origin, so the
    states a rigid re-alignment of a goal (a rotation) produces are exactly the states a base policy was trained
    from; a narrower interval breaks that symmetry.
    """
    r = start_radius * math.sqrt(rng.random())
    phi = 2.0 * math.pi * rng.random()
    # (w u - w / 2) + h: with w = 2 pi (w / 2 == pi exactly) and h = 0 this is bit for bit 2 pi u - pi.
    heading = start_heading_range * rng.random() - start_heading_range / 2.0 + start_heading
    return r * math.cos(phi), r * math.sin(phi), heading


def start_velocity(heading: float, start_speed: float) -> tuple[float, float]:
    """World-frame start velocity: ``start_speed`` (m/s) forward along ``heading``; exactly ``(0.0, 0.0)`` at
    rest (no signed zeros)."""
    if start_speed == 0.0:
        return 0.0, 0.0
    return start_speed * math.cos(heading), start_speed * math.sin(heading)


def check_start(
    start_radius: float, start_heading: float, start_heading_range: float, start_speed: float
) -> tuple[float, float, float, float]:
    """The start-distribution arguments as floats; ``ValueError`` naming the first one out of range."""
    values = {"start_radius": start_radius, "start_heading": start_heading,
              "start_heading_range": start_heading_range, "start_speed": start_speed}
    out = {k: float(v) for k, v in values.items()}
    for name, value in out.items():
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value}")
    if out["start_radius"] < 0 or out["start_speed"] < 0:
        bad = "start_radius" if out["start_radius"] < 0 else "start_speed"
        raise ValueError(f"{bad} must be non-negative, got {out[bad]}")
    if not 0.0 <= out["start_heading_range"] <= TWO_PI:
        raise ValueError(f"start_heading_range must be in [0, 2 pi], got {out['start_heading_range']}")
    return out["start_radius"], out["start_heading"], out["start_heading_range"], out["start_speed"]


def heading_error(x: Any, y: Any, angle: Any, gx: Any, gy: Any) -> Any:
    """Absolute angle (radians, in [0, pi]) between the car's heading and the bearing to the goal."""
    bearing = np.arctan2(gy - y, gx - x)
    return np.abs(np.mod(bearing - angle + np.pi, 2.0 * np.pi) - np.pi)


def step_reward(
    w: RewardWeights,
    dist_prev: Any,
    dist: Any,
    d0: Any,
    head_err: Any,
    success: Any,
    out: Any,
) -> Any:
    """Reward of one timestep (see :class:`RewardWeights`); works on floats and arrays alike."""
    shaped = w.progress * (dist_prev - dist) - w.heading * head_err - w.distance * dist / d0
    return w.scale * (shaped + w.success * success - w.out_of_arena * out)


class CarGoalEnv(gym.Env):
    """A top-down car driving to a hidden goal point (the paper's CarGoal), simulated in pymunk.

    Physics runs at 50 Hz; one ``env.step`` (a *timestep*) holds the action for ``frame_skip`` physics
    steps (default 4, i.e. 12.5 Hz control). Timesteps are the unit of demo timesteps, env steps and the
    1000-step episode limit.

    ## Action
    ``Box([-1, 0, 0], [1, 1, 1])``: steering command (full left lock at +1; the front wheels turn towards
    it at a limited rate), throttle, brake. As in CarRacing; there is no reverse gear. The clipped action is
    executed through the car's actuator (``steer_gain``, ``steer_offset``, ``throttle_gain`` of
    :class:`~geoadapt.envs.dynamics.CarParams`; identity by default), so a mirrored, biased or weaker actuator
    leaves the action space unchanged.

    ## Observation
    ``Box(8,)`` float32, world frame, **without the goal**: ``x, y`` (m), ``cos, sin`` of the heading,
    ``vx, vy`` (m/s), yaw rate (rad/s), front-wheel angle (rad). It transforms affinely under a rigid
    motion of the plane.

    ## Reward
    The paper's three terms, see :class:`RewardWeights`: progress towards the goal and a small distance
    penalty (being near), a heading-error penalty (pointing towards), +10 on reaching the goal region, -10
    on leaving the arena; all scaled by 0.1.

    ## Starting state
    See :func:`sample_start`: uniform on a disc of radius ``start_radius`` (3 m) around the origin, heading
    uniform on the interval of width ``start_heading_range`` (rad, default 2 pi: the whole circle) centred on
    ``start_heading`` (rad, default 0), moving forward at ``start_speed`` (m/s, default 0: at rest), straight
    wheels.

    ## Episode end
    Terminated with ``info["is_success"] = True`` when the car enters the goal region (``goal_radius``,
    2.5 m, checked at every physics step); terminated as a failure when it leaves the square arena
    ``|x|, |y| <= arena_half_size`` (50 m); truncated after 1000 timesteps (registered
    ``max_episode_steps``).

    ## Arguments
    ``goal=(x, y)``, ``frame_skip``, ``goal_radius``, ``arena_half_size``, ``start_radius``,
    ``start_heading``, ``start_heading_range``, ``start_speed``, ``render_mode`` (``"rgb_array"``), and any
    field of :class:`~geoadapt.envs.dynamics.CarParams` as a keyword (e.g. ``friction=0.7``, ``steer_gain=-1``)
    for a dynamics or actuator variant. The time limit is ``gymnasium.make``'s ``max_episode_steps`` (a
    ``TimeLimit`` wrapper), not an argument of this class.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": PHYSICS_HZ / DEFAULT_FRAME_SKIP}

    def __init__(
        self,
        goal: tuple[float, float] = DEFAULT_GOAL,
        frame_skip: int = DEFAULT_FRAME_SKIP,
        goal_radius: float = 2.5,
        arena_half_size: float = ARENA_HALF_SIZE,
        start_radius: float = 3.0,
        start_heading: float = 0.0,
        start_heading_range: float = TWO_PI,
        start_speed: float = 0.0,
        render_mode: str | None = None,
        reward_weights: RewardWeights | None = None,
        **car_params: float,
    ) -> None:
        self.goal = as_goal(goal)
        self.frame_skip = check_frame_skip(frame_skip)
        self.goal_radius = float(goal_radius)
        self.arena_half_size = float(arena_half_size)
        self.start_radius, self.start_heading, self.start_heading_range, self.start_speed = check_start(
            start_radius, start_heading, start_heading_range, start_speed
        )
        self.params = CarParams.from_overrides(car_params)
        self.reward_weights = reward_weights or RewardWeights()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": PHYSICS_HZ / self.frame_skip}

        self.action_space = spaces.Box(
            np.array([-1.0, 0.0, 0.0], np.float32), np.array([1.0, 1.0, 1.0], np.float32), dtype=np.float32
        )
        self.observation_space = observation_box(self.arena_half_size, self.params)

        self._space = pymunk.Space()
        self._body = pymunk.Body(self.params.mass, self.params.moment)
        self._space.add(self._body)
        self._steer = 0.0
        self._dist = 0.0
        self._d0 = 1.0
        self._trail: list[tuple[float, float]] = []

    # -- Gymnasium API ----------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        x, y, heading = sample_start(self.np_random, self.start_radius, self.start_heading, self.start_heading_range)
        body = self._body
        body.position = (x, y)
        body.angle = heading
        body.velocity = start_velocity(heading, self.start_speed)
        body.angular_velocity = 0.0
        self._steer = 0.0
        self._dist = math.hypot(self.goal[0] - x, self.goal[1] - y)
        self._d0 = max(self._dist, 1.0)
        self._trail = [(x, y)]
        return self._obs(), {"is_success": False, "distance": self._dist}

    def step(self, action):
        steer_cmd, gas, brake = (float(v) for v in clip_action(np.reshape(action, ACT_DIM)))
        body, p, gx, gy = self._body, self.params, self.goal[0], self.goal[1]
        r2, half = self.goal_radius**2, self.arena_half_size
        success = out = False
        steer = self._steer
        for _ in range(self.frame_skip):
            steer = steer_towards(SCALAR_OPS, steer, steer_cmd, p, PHYSICS_DT)
            vx, vy = body.velocity
            fx, fy, torque = chassis_forces(
                SCALAR_OPS, body.angle, vx, vy, body.angular_velocity, steer, gas, brake, p
            )
            body.force = (fx, fy)
            body.torque = torque
            self._space.step(PHYSICS_DT)
            x, y = body.position
            success = success or (x - gx) ** 2 + (y - gy) ** 2 <= r2
            out = out or abs(x) > half or abs(y) > half
        self._steer = steer
        success = success and not out
        x, y = body.position
        dist = math.hypot(gx - x, gy - y)
        err = float(heading_error(x, y, body.angle, gx, gy))
        reward = float(step_reward(self.reward_weights, self._dist, dist, self._d0, err, success, out))
        self._dist = dist
        if self.render_mode is not None:
            self._trail.append((x, y))
        info = {"is_success": bool(success), "distance": dist}
        return self._obs(), reward, bool(success or out), False, info

    def set_state(
        self, x: float, y: float, angle: float, vx: float = 0.0, vy: float = 0.0, omega: float = 0.0,
        steer: float = 0.0,
    ) -> np.ndarray:
        """Place the car in a given state (for tests and analysis); returns its observation."""
        body = self._body
        body.position = (float(x), float(y))
        body.angle = float(angle)
        body.velocity = (float(vx), float(vy))
        body.angular_velocity = float(omega)
        self._steer = float(steer)
        self._dist = math.hypot(self.goal[0] - x, self.goal[1] - y)
        return self._obs()

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        body = self._body
        return render_frame(
            goal=self.goal,
            goal_radius=self.goal_radius,
            arena_half_size=self.arena_half_size,
            pose=(body.position.x, body.position.y, body.angle),
            steer=self._steer,
            params=self.params,
            trail=self._trail,
        )

    # -- helpers ------------------------------------------------------------------------------------------
    def _obs(self) -> np.ndarray:
        b = self._body
        x, y = b.position
        vx, vy = b.velocity
        a = b.angle
        return np.array(
            [x, y, math.cos(a), math.sin(a), vx, vy, b.angular_velocity, self._steer], dtype=np.float32
        )


def clip_action(action: np.ndarray) -> np.ndarray:
    """Clip an action (or a batch, last axis 3) into the action box; NaN becomes 0."""
    a = np.nan_to_num(np.asarray(action, dtype=np.float64), nan=0.0)
    return np.clip(a, _ACTION_LOW, 1.0)


_ACTION_LOW = np.array([-1.0, 0.0, 0.0])


def observation_box(arena_half_size: float, params: CarParams) -> spaces.Box:
    """Bounds of the observation: the car can leave the arena by at most one timestep's travel."""
    pos = 2.0 * arena_half_size + 100.0
    high = np.array([pos, pos, 1.0, 1.0, 1e3, 1e3, 1e3, params.max_steer], np.float32)
    return spaces.Box(-high, high, dtype=np.float32)


def check_frame_skip(frame_skip: int) -> int:
    if int(frame_skip) != frame_skip or frame_skip < 1:
        raise ValueError(f"frame_skip must be a positive integer, got {frame_skip!r}")
    return int(frame_skip)

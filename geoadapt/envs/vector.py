"""The vectorised CarGoal: many cars in one pymunk space, stepped as arrays with ``pymunk.batch``."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pymunk
import pymunk.batch as pb
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from geoadapt.envs.cargoal import (
    ACT_DIM,
    ARENA_HALF_SIZE,
    DEFAULT_FRAME_SKIP,
    DEFAULT_GOAL,
    MAX_EPISODE_STEPS,
    OBS_DIM,
    PHYSICS_DT,
    PHYSICS_HZ,
    TWO_PI,
    RewardWeights,
    check_frame_skip,
    check_start,
    clip_action,
    heading_error,
    observation_box,
    sample_start,
    start_velocity,
    step_reward,
)
from geoadapt.envs.dynamics import ARRAY_OPS, CarParams, chassis_forces, steer_towards
from geoadapt.goals import as_goal

_STATE = pb.BodyFields.POSITION | pb.BodyFields.ANGLE | pb.BodyFields.VELOCITY | pb.BodyFields.ANGULAR_VELOCITY
_FORCES = pb.BodyFields.FORCE | pb.BodyFields.TORQUE


def _columns(fields: pb.BodyFields, *names: pb.BodyFields) -> tuple[int, list[int]]:
    layout = pb.get_body_layout(fields)
    cols = []
    for name in names:
        offset, width = layout[name]
        cols.extend(range(offset, offset + width))
    return layout.float_stride, cols


class CarGoalVectorEnv(VectorEnv):
    """``num_envs`` independent CarGoal cars in one pymunk space (bodies without shapes: no car-car
    collisions), with the same dynamics, reward and episode rules as :class:`CarGoalEnv`.

    Each physics step reads every body's state in one ``pymunk.batch.get_space_bodies`` call, computes all
    tyre forces with NumPy, and writes forces and torques back with one ``set_space_bodies`` call.

    Sub-env ``i`` reset with ``seed=s`` uses the generator a single env reset with ``seed=s + i`` uses, so
    the same seeds and actions give the same trajectories as ``num_envs`` single envs.

    Autoreset is ``SAME_STEP``: when a car's episode ends, ``step`` returns the first observation of its
    next episode, and ``info["final_obs"]`` (rows where ``info["_final_obs"]`` is true) holds the last
    observation of the episode that ended. ``info["is_success"]`` and ``info["distance"]`` are arrays.

    ``goal=(x, y)`` sets every car's goal; ``goals=[(x, y), ...]`` one per car. The other arguments are those
    of :class:`CarGoalEnv` (the start distribution, any field of :class:`~geoadapt.envs.dynamics.CarParams`,
    the actuator's included), plus ``num_envs`` and ``max_episode_steps`` (the time limit, applied here rather
    than by a wrapper; None: none).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 16,
        goal: Sequence[float] | None = None,
        goals: Sequence[Sequence[float]] | None = None,
        frame_skip: int = DEFAULT_FRAME_SKIP,
        goal_radius: float = 2.5,
        arena_half_size: float = ARENA_HALF_SIZE,
        start_radius: float = 3.0,
        start_heading: float = 0.0,
        start_heading_range: float = TWO_PI,
        start_speed: float = 0.0,
        max_episode_steps: int | None = MAX_EPISODE_STEPS,
        render_mode: str | None = None,
        reward_weights: RewardWeights | None = None,
        **car_params: float,
    ) -> None:
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if render_mode is not None:
            raise ValueError("the vectorised CarGoal does not render; use gymnasium.make for frames")
        self.num_envs = int(num_envs)
        self.frame_skip = check_frame_skip(frame_skip)
        self.goal_radius = float(goal_radius)
        self.arena_half_size = float(arena_half_size)
        self.start_radius, self.start_heading, self.start_heading_range, self.start_speed = check_start(
            start_radius, start_heading, start_heading_range, start_speed
        )
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.params = CarParams.from_overrides(car_params)
        self.reward_weights = reward_weights or RewardWeights()
        self.render_mode = None
        self.metadata = {**self.metadata, "render_fps": PHYSICS_HZ / self.frame_skip}
        if goal is not None and goals is not None:
            raise ValueError("give either goal=(x, y) or goals=[...], not both")
        self.goals = np.zeros((self.num_envs, 2))
        self.set_goals(goals if goals is not None else [goal if goal is not None else DEFAULT_GOAL])

        self.single_action_space = spaces.Box(
            np.array([-1.0, 0.0, 0.0], np.float32), np.array([1.0, 1.0, 1.0], np.float32), dtype=np.float32
        )
        self.single_observation_space = observation_box(self.arena_half_size, self.params)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

        self._space = pymunk.Space()
        bodies = [pymunk.Body(self.params.mass, self.params.moment) for _ in range(self.num_envs)]
        self._space.add(*bodies)
        # Records come back in the space's native order; map them to car indices once.
        buf = pb.Buffer()
        pb.get_space_bodies(self._space, pb.BodyFields.BODY_ID, buf)
        native_ids = np.frombuffer(buf.int_buf(), dtype=np.uintp)
        index_of = {b.id: i for i, b in enumerate(bodies)}
        self._order = np.array([index_of[int(i)] for i in native_ids])
        self._inverse = np.argsort(self._order)
        self._state_buf = pb.Buffer()
        self._state_stride, self._state_cols = _columns(
            _STATE, pb.BodyFields.POSITION, pb.BodyFields.ANGLE, pb.BodyFields.VELOCITY,
            pb.BodyFields.ANGULAR_VELOCITY,
        )
        force_stride, force_cols = _columns(_FORCES, pb.BodyFields.FORCE, pb.BodyFields.TORQUE)
        self._force_records = np.zeros((self.num_envs, force_stride))
        self._force_cols = force_cols
        self._force_buf = pb.Buffer()
        self._force_buf.set_float_buf(self._force_records.reshape(-1))

        self._rngs = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
        self._steer = np.zeros(self.num_envs)
        self._dist = np.zeros(self.num_envs)
        self._d0 = np.ones(self.num_envs)
        self._elapsed = np.zeros(self.num_envs, dtype=np.int64)

    def set_goals(self, goals: Sequence[Sequence[float]]) -> None:
        """Set the goals: one goal for every car, or one per car. Takes effect at the next reset."""
        parsed = np.array([as_goal(g) for g in goals], dtype=np.float64)
        if len(parsed) == 1:
            parsed = np.repeat(parsed, self.num_envs, axis=0)
        if parsed.shape != (self.num_envs, 2):
            raise ValueError(f"goals must hold 1 or num_envs={self.num_envs} goals, got {len(parsed)}")
        self.goals = parsed

    # -- state access through pymunk.batch ------------------------------------------------------------
    def _read_state(self) -> np.ndarray:
        """``(num_envs, 6)`` array of ``x, y, angle, vx, vy, omega`` in car order."""
        buf = self._state_buf
        buf.clear()
        pb.get_space_bodies(self._space, _STATE, buf)
        records = np.frombuffer(buf.float_buf(), dtype=np.float64).reshape(self.num_envs, self._state_stride)
        return records[self._inverse][:, self._state_cols]

    def _write_state(self, state: np.ndarray) -> None:
        records = np.zeros((self.num_envs, self._state_stride))
        records[:, self._state_cols] = state[self._order]
        buf = pb.Buffer()
        buf.set_float_buf(records.reshape(-1))
        pb.set_space_bodies(self._space, _STATE, buf)

    def _write_forces(self, fx: np.ndarray, fy: np.ndarray, torque: np.ndarray) -> None:
        self._force_records[:, self._force_cols] = np.stack([fx, fy, torque], axis=1)[self._order]
        pb.set_space_bodies(self._space, _FORCES, self._force_buf)

    # -- Gymnasium VectorEnv API ----------------------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"expected {self.num_envs} seeds, got {len(seeds)}")
            self._rngs = [seeding.np_random(s)[0] for s in seeds]
        state = self._read_state()
        self._reset_cars(state, np.ones(self.num_envs, dtype=bool))
        self._write_state(state)
        return self._obs(state), {"is_success": np.zeros(self.num_envs, bool), "distance": self._dist.copy()}

    def _reset_cars(self, state: np.ndarray, mask: np.ndarray) -> None:
        for i in np.flatnonzero(mask):
            x, y, heading = sample_start(self._rngs[i], self.start_radius, self.start_heading, self.start_heading_range)
            state[i] = (x, y, heading, *start_velocity(heading, self.start_speed), 0.0)
            self._dist[i] = math.hypot(self.goals[i, 0] - x, self.goals[i, 1] - y)
            self._d0[i] = max(self._dist[i], 1.0)
        self._steer[mask] = 0.0
        self._elapsed[mask] = 0

    def step(self, actions):
        a = clip_action(np.asarray(actions, dtype=np.float64).reshape(self.num_envs, ACT_DIM))
        steer_cmd, gas, brake = a[:, 0], a[:, 1], a[:, 2]
        p, gx, gy = self.params, self.goals[:, 0], self.goals[:, 1]
        r2, half = self.goal_radius**2, self.arena_half_size
        success = np.zeros(self.num_envs, dtype=bool)
        out = np.zeros(self.num_envs, dtype=bool)
        state = self._read_state()
        for _ in range(self.frame_skip):
            self._steer = steer_towards(ARRAY_OPS, self._steer, steer_cmd, p, PHYSICS_DT)
            fx, fy, torque = chassis_forces(
                ARRAY_OPS, state[:, 2], state[:, 3], state[:, 4], state[:, 5], self._steer, gas, brake, p
            )
            self._write_forces(fx, fy, torque)
            self._space.step(PHYSICS_DT)
            state = self._read_state()
            x, y = state[:, 0], state[:, 1]
            success |= (x - gx) ** 2 + (y - gy) ** 2 <= r2
            out |= (np.abs(x) > half) | (np.abs(y) > half)
        success &= ~out
        x, y, angle = state[:, 0], state[:, 1], state[:, 2]
        dist = np.hypot(gx - x, gy - y)
        reward = step_reward(
            self.reward_weights, self._dist, dist, self._d0, heading_error(x, y, angle, gx, gy), success, out
        )
        self._dist = dist
        self._elapsed += 1
        terminated = success | out
        truncated = ~terminated
        if self.max_episode_steps is not None:
            truncated &= self._elapsed >= self.max_episode_steps
        else:
            truncated &= False
        obs = self._obs(state)
        info: dict[str, Any] = {"is_success": success, "distance": dist.copy()}
        done = terminated | truncated
        if done.any():
            info["final_obs"] = obs.copy()
            info["_final_obs"] = done
            self._reset_cars(state, done)
            self._write_state(state)
            obs[done] = self._obs(state)[done]
        return obs, reward.astype(np.float64), terminated, truncated, info

    def _obs(self, state: np.ndarray) -> np.ndarray:
        obs = np.empty((self.num_envs, OBS_DIM), dtype=np.float32)
        obs[:, 0:2] = state[:, 0:2]
        obs[:, 2] = np.cos(state[:, 2])
        obs[:, 3] = np.sin(state[:, 2])
        obs[:, 4:6] = state[:, 3:5]
        obs[:, 6] = state[:, 5]
        obs[:, 7] = self._steer
        return obs

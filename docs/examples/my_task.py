"""A task of your own: a point robot on a plane that must reach a goal it cannot see.

The whole plugin is this file: a Gymnasium vector env with geoadapt's conventions, and a
:class:`geoadapt.tasks.Task` subclass that says what geoadapt needs to know of the robot (docs/extending.md).
Name it by dotted path, ``--task my_task:PointReach`` with this directory on ``PYTHONPATH``, or register it:
``geoadapt.tasks.register(PointReach)``, then ``--task point_reach``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pydantic
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from geoadapt.tasks import Geometry, Task
from geoadapt.tasks.base import EnvParams, RealParam

WORKSPACE = 10.0  # |x|, |y| <= 10 m
GOAL_RADIUS = 0.5


class PointReachEnv(VectorEnv):
    """``num_envs`` points; an action (dx, dy) in [-1, 1]^2 moves a point by ``speed`` x the action.

    Observation: the position (x, y), float32; the goal is not in it. Reward: minus the distance to the goal, +10
    on reaching it. An episode terminates on success (``info["is_success"]``) and is truncated after
    ``max_episode_steps``. Autoreset is ``SAME_STEP``: a sub-env that ends returns its next episode's first
    observation, and its last one in ``info["final_obs"]`` (``info["_final_obs"]`` marks which). ``reset(seed=s)``
    seeds sub-env ``i`` with ``s + i``, so any sub-env can be replayed alone.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int, goal=None, max_episode_steps: int = 40, speed: float = 0.5) -> None:
        self.num_envs, self.max_episode_steps, self.speed = int(num_envs), int(max_episode_steps), float(speed)
        self.goal = np.asarray(goal if goal is not None else PointReach.target_goal, dtype=np.float64)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.rngs = [np.random.default_rng(i) for i in range(self.num_envs)]
        self.pos = np.zeros((self.num_envs, 2))
        self.t = np.zeros(self.num_envs, dtype=np.int64)

    def _start(self, i: int) -> None:
        self.pos[i] = self.rngs[i].uniform(-0.5, 0.5, 2)  # a start disc about the origin
        self.t[i] = 0

    def reset(self, *, seed: int | None = None, options: Any = None):
        if seed is not None:
            self.rngs = [np.random.default_rng(seed + i) for i in range(self.num_envs)]
        for i in range(self.num_envs):
            self._start(i)
        return self.pos.astype(np.float32), {}

    def step(self, actions):
        self.pos += self.speed * np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
        self.t += 1
        dist = np.linalg.norm(self.pos - self.goal, axis=1)
        terminated = dist < GOAL_RADIUS
        truncated = (self.t >= self.max_episode_steps) & ~terminated
        rewards = -dist + 10.0 * terminated
        done = terminated | truncated
        info: dict[str, Any] = {"is_success": terminated.copy()}
        if done.any():
            info["final_obs"], info["_final_obs"] = self.pos.astype(np.float32).copy(), done.copy()
            for i in np.flatnonzero(done):
                self._start(i)
        return self.pos.astype(np.float32), rewards, terminated, truncated, info


class PointReachParams(EnvParams):
    """What a trial's ``env:`` may set (``--env speed=0.3``): every field optional, None meaning the default."""

    speed: RealParam | None = pydantic.Field(None, gt=0, le=2, description="m per step at full action [0.5]")


class PointReach(Task):
    """Base goals at 0 and 90 degrees, 4 m away; the default target at 180 degrees, outside their hull."""

    name = "point_reach"
    obs_dim, act_dim, goal_dim = 2, 2, 2
    base_goals = ((4.0, 0.0), (0.0, 4.0))
    target_goal = (-4.0, 0.0)
    max_episode_steps = 40
    # The position moves with the goal; the actions are world-frame displacements, so a rotation of the plane
    # would have to rotate them too: observation alignment's rigid prior then searches translations only.
    geometry = Geometry(positions=((0, 1),), action_vectors=((0, 1),), length_scale=1.0)
    params_model = PointReachParams
    goal_reaching = True  # success is reaching the goal, which ends the episode: what the state evidence needs
    expert_version = "straight-line-v1"  # bump when the expert or the env changes: cached demos are rebuilt

    def make_vec(self, num_envs: int, goal=None, **kwargs: Any) -> PointReachEnv:
        return PointReachEnv(num_envs, goal=goal, **kwargs)

    def expert(self, obs: np.ndarray, goals: np.ndarray, **env_params: Any) -> np.ndarray:
        """Head straight for the goal, at full speed until it is within one step."""
        speed = env_params.get("speed", 0.5)
        return np.clip((np.asarray(goals) - obs) / speed, -1.0, 1.0).astype(np.float32)

    def check_goal(self, goal):
        goal = super().check_goal(goal)  # the right size, finite
        if max(abs(v) for v in goal) > WORKSPACE:
            raise ValueError(f"goal {goal} is outside the point's workspace |x|, |y| <= {WORKSPACE:g}")
        return goal

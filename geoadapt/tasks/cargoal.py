"""CarGoal, the paper's 2D car task: base goals, the default target, its expert, envs and geometry.

The three base goals lie 30 m from the start region at 0, 90 and 180 degrees. The default target goal lies at 45
degrees, also 30 m away: outside the convex hull of the base goals (the paper's switching setting), and an exact
rotation of a base goal (so an observation alignment can express it exactly).
"""

from __future__ import annotations

import math
from dataclasses import asdict
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from geoadapt.envs import ENV_ID, MAX_EPISODE_STEPS
from geoadapt.envs.cargoal import ACT_DIM, OBS_DIM, OBS_PLANAR_VECTORS, OBS_POSITION
from geoadapt.expert import expert_action
from geoadapt.goals import Goal
from geoadapt.tasks.base import Geometry, Task, register

GOAL_DISTANCE = 30.0
BASE_GOALS: tuple[Goal, ...] = ((30.0, 0.0), (0.0, 30.0), (-30.0, 0.0))
TARGET_GOAL: Goal = (GOAL_DISTANCE * math.cos(math.pi / 4), GOAL_DISTANCE * math.sin(math.pi / 4))


@register
class CarGoal(Task):
    """A car on a plane drives to a goal it cannot see (:mod:`geoadapt.envs.cargoal`): 8 observations, 3 actions
    (steer, gas, brake); success within 2.5 m of the goal, 1,000 decisions at most.

    Geometry: a rigid motion of the plane moves the position and rotates the heading and the velocity; yaw rate and
    steering are unchanged."""

    name = "cargoal"
    obs_dim, act_dim, goal_dim = OBS_DIM, ACT_DIM, 2
    base_goals = BASE_GOALS
    target_goal = TARGET_GOAL
    max_episode_steps = MAX_EPISODE_STEPS
    train_episode_steps = 200  # geoadapt.rl.base_policies: a good policy needs ~55
    geometry = Geometry(positions=(OBS_POSITION,), planar_vectors=OBS_PLANAR_VECTORS, length_scale=3.0)
    action_box = ((-1.0, 0.0, 0.0), (1.0, 1.0, 1.0))  # steer, gas, brake
    store = "base_policies"
    expert_version = "pursuit-speed-v1"
    base_ppo = {"gamma": 0.99, "num_envs": 64, "num_steps": 16}

    def make_vec(self, num_envs: int, goal: Goal | None = None, **kwargs: Any) -> Any:
        return gym.make_vec(ENV_ID, num_envs=int(num_envs), goal=goal, **kwargs)

    def make_env(self, goal: Goal | None = None, **kwargs: Any) -> Any:
        return gym.make(ENV_ID, **({"goal": goal} if goal is not None else {}), **kwargs)

    def make_demo_env(self, goal: Goal, **kwargs: Any) -> Any:
        """One car in the single-car env (its scalar physics, not the batched env's) as a one-car vector env."""
        return SyncVectorEnv([lambda: gym.make(ENV_ID, goal=goal, **kwargs)], autoreset_mode=AutoresetMode.SAME_STEP)

    def frame_skip(self, env: Any) -> int:
        return int(env.envs[0].unwrapped.frame_skip)

    def make_render_env(self, goal: Goal, **kwargs: Any) -> Any:
        return gym.make(ENV_ID, goal=goal, render_mode="rgb_array", **kwargs)

    def expert(self, obs: np.ndarray, goals: np.ndarray) -> np.ndarray:
        return expert_action(obs, goals)

    def env_config(self, env: Any, num_envs: int) -> dict[str, Any]:
        return {
            "id": ENV_ID,
            "num_envs": int(num_envs),
            "max_episode_steps": env.max_episode_steps,
            "eval_max_episode_steps": MAX_EPISODE_STEPS,
            "frame_skip": env.frame_skip,
            "goal_radius": env.goal_radius,
            "arena_half_size": env.arena_half_size,
            "start_radius": env.start_radius,
            "reward_weights": asdict(env.reward_weights),
            "car_params": asdict(env.params),
        }

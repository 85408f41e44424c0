"""Your robot's env as you already have it: a plain Gymnasium env, registered under an ID, that takes its goal as a
keyword argument. Nothing in this file knows geoadapt; ``my_gym_task.py`` is the whole task over it.

A puck slides on ice: the action (ax, ay) in [-1, 1]^2 pushes it, its velocity decays by a fifth each step. The
observation is its position and velocity (float64, as MuJoCo's are); the goal is not in it. Reaching within 0.3 of
the goal succeeds (``info["is_success"]``) and ends the episode; 100 steps at most (the registered time limit).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

ENV_ID = "my_robot/Slide-v0"


class SlideEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, goal=(3.0, 0.0), radius: float = 0.3) -> None:
        self.goal, self.radius = np.asarray(goal, dtype=np.float64), float(radius)
        self.observation_space = spaces.Box(-np.inf, np.inf, (4,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos, self.vel = self.np_random.uniform(-0.3, 0.3, 2), np.zeros(2)
        return np.concatenate([self.pos, self.vel]), {}

    def step(self, action):
        self.vel = 0.8 * self.vel + 0.1 * np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self.pos = self.pos + self.vel
        distance = float(np.linalg.norm(self.goal - self.pos))
        success = distance < self.radius
        obs = np.concatenate([self.pos, self.vel])
        return obs, -distance, success, False, {"is_success": success, "distance": distance}


if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point=SlideEnv, max_episode_steps=100)

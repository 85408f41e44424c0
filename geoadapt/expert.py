"""A scripted expert that knows the goal: pursuit steering plus speed control.

It steers the front wheels towards the bearing of the goal (with yaw-rate damping), and picks a target
speed that is high when the car points at the goal and low when it must turn (so the tyres keep their grip
instead of understeering wide), then throttles or brakes towards it. It acts on batches of observations.
"""

from __future__ import annotations

import numpy as np

from geoadapt.envs.cargoal import OBS_COS, OBS_OMEGA, OBS_SIN, OBS_VX, OBS_VY, OBS_X, OBS_Y


def expert_action(obs: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Actions ``(n, 3)`` for observations ``(n, 8)`` and goals ``(n, 2)`` (or one goal ``(2,)``)."""
    obs = np.atleast_2d(np.asarray(obs, dtype=np.float64))
    goals = np.broadcast_to(np.asarray(goals, dtype=np.float64), (len(obs), 2))
    dx = goals[:, 0] - obs[:, OBS_X]
    dy = goals[:, 1] - obs[:, OBS_Y]
    heading = np.arctan2(obs[:, OBS_SIN], obs[:, OBS_COS])
    err = np.mod(np.arctan2(dy, dx) - heading + np.pi, 2.0 * np.pi) - np.pi
    steer = np.clip(2.5 * err - 0.3 * obs[:, OBS_OMEGA], -1.0, 1.0)
    forward = obs[:, OBS_COS] * obs[:, OBS_VX] + obs[:, OBS_SIN] * obs[:, OBS_VY]
    target_speed = 3.0 + 13.0 * np.clip(np.cos(err), 0.0, 1.0) ** 6
    gas = np.clip(0.5 * (target_speed - forward), 0.0, 1.0)
    brake = np.clip(0.4 * (forward - target_speed - 1.0), 0.0, 1.0)
    return np.stack([steer, gas, brake], axis=1).astype(np.float32)

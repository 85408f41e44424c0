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


def actuated_expert_action(obs: np.ndarray, goals: np.ndarray, steer_gain: float = 1.0, steer_offset: float = 0.0,
                           throttle_gain: float = 1.0, max_steer: float = 0.6) -> np.ndarray:
    """:func:`expert_action` for a car whose actuators are changed (``geoadapt.envs.dynamics.CarParams``): the
    expert knows them, and commands what makes the wheels turn to the angle and the engine pull the force it
    means (clipped to the action box; a gain of 0 leaves that actuator unusable). At the default actuators, exactly
    :func:`expert_action`."""
    action = expert_action(obs, goals)
    if steer_gain != 1.0 or steer_offset != 0.0:
        wheel = action[:, 0].astype(np.float64) * max_steer
        command = (wheel - steer_offset) / (steer_gain * max_steer) if steer_gain else np.zeros_like(wheel)
        action[:, 0] = np.clip(command, -1.0, 1.0)
    if throttle_gain != 1.0:
        action[:, 1] = np.clip(action[:, 1] / throttle_gain, 0.0, 1.0) if throttle_gain else 0.0
    return action

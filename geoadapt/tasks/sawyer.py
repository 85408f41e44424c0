"""``sawyer_reach``: a Sawyer arm from Meta-World (``reach-v3-goal-hidden``) reaching a goal it cannot see.

The env (:mod:`geoadapt.envs.sawyer`) steps Meta-World's arm model lean and batched; Meta-World and MuJoCo are
the ``metaworld`` extra, imported only when an env is built.

Goals are in metres, ``(x, y, z)``. The three base goals lie 0.75 m from the robot base's vertical axis (the
world z axis), 0.25 m high, at azimuths 75, 90 and 105 degrees; the default target at 120 degrees, the same radius
and height: outside the azimuth range of the base goals and so outside their convex hull (0.196 m from the nearest
base goal, four success radii), and an exact rotation about the base axis of each base goal (by 15, 30 and 45
degrees), so an observation alignment can express it exactly, as CarGoal's 45-degree target. Every goal must lie
in the arm's workspace (:func:`geoadapt.envs.sawyer.check_goal`: Meta-World's mocap box and the arm's reach).

Geometry: the hand position (observation 0:3) and its previous-frame copy (18:21) translate with the goal, and the
task is symmetric under rotations about the base's vertical axis; the puck (which the reach task never moves) and
the gripper stay as they are.
"""

from __future__ import annotations

import math
from dataclasses import asdict
from typing import Any

import numpy as np
import pydantic

from geoadapt.envs import sawyer
from geoadapt.goals import Goal
from geoadapt.tasks.base import EnvParams, Geometry, RealParam, Task, register

#: The actuator's parameters (SawyerReachParams), in the order of the action's dimensions.
GAINS = ("x_gain", "y_gain", "z_gain", "gripper_gain")


def _gain(axis: str) -> Any:
    return pydantic.Field(None, ge=-10, le=10, description=f"{axis} motion = gain * command, clipped to [-1, 1]; "
                          "-1 drives it inverted [1]")


class SawyerReachParams(EnvParams):
    """The arm's actuator (:class:`~geoadapt.envs.sawyer.SawyerReachVectorEnv`'s gains): every field None by
    default, meaning 1."""

    x_gain: RealParam | None = _gain("hand x")
    y_gain: RealParam | None = _gain("hand y")
    z_gain: RealParam | None = _gain("hand z")
    gripper_gain: RealParam | None = _gain("gripper effort")


@register
class SawyerReach(Task):
    """Meta-World's Sawyer reach with a fixed hidden goal per task: 39 observations, 4 actions (hand xyz deltas, the
    gripper), success when the tool centre point is within 5 cm of the goal, 150 decisions at most."""

    name = "sawyer_reach"
    env_id = sawyer.SAWYER_ENV_ID
    obs_dim, act_dim, goal_dim = sawyer.OBS_DIM, sawyer.ACT_DIM, sawyer.GOAL_DIM
    base_goals = sawyer.BASE_GOALS
    target_goal = sawyer.TARGET_GOAL
    max_episode_steps = sawyer.MAX_EPISODE_STEPS
    # the actuator's symmetries: any axis, and the gripper, may be driven inverted (SawyerReachParams' gains)
    geometry = Geometry(positions=sawyer.OBS_POSITIONS, action_vectors=((0, 1),), length_scale=0.1,
                        action_flips=(0, 1, 2, 3))
    store = "sawyer_reach"
    goal_reaching = True  # success: the tool centre point within 5 cm of the goal, which ends the episode
    extra, requires = "metaworld", ("metaworld", "mujoco")
    expert_version = "metaworld-SawyerReachV3Policy-v1"
    #: CarGoal's base settings on the env's own 150-step episodes, 200k env steps. Measured (success over 200
    #: deterministic episodes from seed 10000): 200/200 on each base goal (seed 0, about 55 s of one core each);
    #: 30,720 steps already gave 98-100% over 100 episodes on the 90-degree goal and on the target (seeds 0-2).
    base_ppo = {"total_env_steps": 200_000, "gamma": 0.99, "num_envs": 64, "num_steps": 16}

    def check_goal(self, goal) -> Goal:
        return sawyer.check_goal(goal)

    def make_vec(self, num_envs: int, goal: Goal | None = None, **kwargs: Any) -> sawyer.SawyerReachVectorEnv:
        return sawyer.SawyerReachVectorEnv(int(num_envs), goal=goal, **kwargs)

    params_model = SawyerReachParams

    def env_defaults(self) -> dict[str, Any]:
        return dict.fromkeys(GAINS, 1.0)

    def expert_id(self, env_params: dict[str, Any]) -> str:
        """Under changed gains the expert compensates them: another expert, for the demo cache."""
        return self.expert_version + ("+actuated-v1" if any(env_params.get(k) is not None for k in GAINS) else "")

    def expert(self, obs: np.ndarray, goals: np.ndarray, **env_params: Any) -> np.ndarray:
        """Meta-World's scripted policy; under changed gains it compensates them
        (:func:`geoadapt.envs.sawyer.sawyer_expert_action`)."""
        if not any(env_params.get(k) is not None for k in GAINS):
            return sawyer.sawyer_expert_action(obs, goals)
        gains = [1.0 if env_params.get(k) is None else float(env_params[k]) for k in GAINS]
        return sawyer.sawyer_expert_action(obs, goals, gains)

    def goal_name(self, goal) -> str:
        """``az90`` for a goal on the goal circle at a whole azimuth in degrees, else its coordinates in millimetres,
        e.g. ``goal_m375_650_250``."""
        g = self.check_goal(goal)
        az = math.degrees(math.atan2(g[1], g[0]))
        if abs(az - round(az)) < 1e-9 and math.dist(g, sawyer.goal_at(round(az))) < 1e-9:
            return f"az{round(az)}"
        return "goal_" + "_".join(f"{round(v * 1000):d}".replace("-", "m") for v in g)

    def env_config(self, env: Any, num_envs: int) -> dict[str, Any]:
        return {
            "id": sawyer.SAWYER_ENV_ID,
            "num_envs": int(num_envs),
            "max_episode_steps": env.max_episode_steps,
            "eval_max_episode_steps": env.max_episode_steps,
            "frame_skip": env.frame_skip,
            "hand_init_radius": env.hand_init_radius,
            "hand_init_dz": env.hand_init_dz,
            "settle_frames": env.settle_frames,
            "reward_weights": asdict(env.reward_weights),
        }

"""CarGoal, the paper's 2D car task: base goals, the default target, its expert, envs and geometry.

The three base goals lie 30 m from the start region at 0, 90 and 180 degrees. The default target goal lies at 45
degrees, also 30 m away: outside the convex hull of the base goals (the paper's switching setting), and an exact
rotation of a base goal (so an observation alignment can express it exactly).

Its env parameters (:class:`CarGoalParams`, a trial's ``env:``) are the car's physics and actuator
(:class:`~geoadapt.envs.dynamics.CarParams`), the goal region's radius, the start distribution and the time limit.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import asdict, fields
from typing import Any

import gymnasium as gym
import numpy as np
import pydantic
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from geoadapt.envs import ENV_ID, MAX_EPISODE_STEPS
from geoadapt.envs.cargoal import ACT_DIM, ARENA_HALF_SIZE, OBS_DIM, OBS_PLANAR_VECTORS, OBS_POSITION, TWO_PI
from geoadapt.envs.dynamics import CarParams
from geoadapt.expert import actuated_expert_action, expert_action
from geoadapt.goals import Goal
from geoadapt.tasks.base import EnvParams, Geometry, IntParam, RealParam, Task, register

GOAL_DISTANCE = 30.0
BASE_GOALS: tuple[Goal, ...] = ((30.0, 0.0), (0.0, 30.0), (-30.0, 0.0))
TARGET_GOAL: Goal = (GOAL_DISTANCE * math.cos(math.pi / 4), GOAL_DISTANCE * math.sin(math.pi / 4))


def _param(description: str, **bounds: float) -> Any:
    return pydantic.Field(None, description=description, **bounds)


class CarGoalParams(EnvParams):
    """CarGoal's env parameters: every field None by default, meaning the env's own default (in brackets). Bounds
    are those of a sensible car; the env checks the rest (a positive wheelbase, ``|steer_offset| <= max_steer``),
    and so does this model, through :meth:`CarParams.from_overrides`."""

    # the car's physics (geoadapt.envs.dynamics.CarParams)
    mass: RealParam | None = _param("kg [1000]", gt=0, le=1e6)
    length: RealParam | None = _param("m, body length: moment of inertia and drawing [4.2]", gt=0, le=100)
    width: RealParam | None = _param("m [1.8]", gt=0, le=100)
    front_axle: RealParam | None = _param("m, centre of mass to front axle [1.3]", ge=0, le=50)
    rear_axle: RealParam | None = _param("m, centre of mass to rear axle [1.3]", ge=0, le=50)
    engine_force: RealParam | None = _param("N at full throttle, rear axle [5000]", ge=0, le=1e7)
    brake_force: RealParam | None = _param("N at full brake [9000]", ge=0, le=1e7)
    brake_bias: RealParam | None = _param("fraction of braking on the front axle [0.6]", ge=0, le=1)
    max_steer: RealParam | None = _param("rad, front-wheel angle at full lock [0.6]", gt=0, le=math.pi / 2)
    steer_rate: RealParam | None = _param("rad/s, how fast the front wheels turn [2.5]", gt=0, le=100)
    cornering_stiffness: RealParam | None = _param("N per m/s of lateral slip, per axle [12000]", gt=0, le=1e8)
    friction: RealParam | None = _param("tyre-road friction coefficient mu [1.0]", gt=0, le=10)
    rolling_resistance: RealParam | None = _param("N per m/s of forward speed, per axle [80]", ge=0, le=1e6)
    air_drag: RealParam | None = _param("N per (m/s)^2 [4]", ge=0, le=1e4)
    gravity: RealParam | None = _param("m/s^2 [9.81]", gt=0, le=100)
    # the actuator, on the clipped command (the action space is unchanged)
    steer_gain: RealParam | None = _param("front-wheel target = gain * command * max_steer + offset; -1 mirrors "
                                          "the steering [1]", ge=-10, le=10)
    steer_offset: RealParam | None = _param("rad, added to the front-wheel target, within +-max_steer [0]",
                                            ge=-math.pi / 2, le=math.pi / 2)
    throttle_gain: RealParam | None = _param("drive force = gain * gas * engine_force [1]", ge=0, le=10)
    # the task
    goal_radius: RealParam | None = _param("m, success within this distance of the goal [2.5]", gt=0, le=50)
    start_radius: RealParam | None = _param("m, start position uniform on this disc about the origin [3]",
                                            ge=0, le=50)
    start_heading: RealParam | None = _param("rad, centre of the start heading interval [0]",
                                             ge=-TWO_PI, le=TWO_PI)
    start_heading_range: RealParam | None = _param("rad, width of the start heading interval [2 pi: any heading]",
                                                   ge=0, le=TWO_PI)
    start_speed: RealParam | None = _param("m/s, start speed forward along the heading [0: at rest]", ge=0, le=50)
    max_episode_steps: IntParam | None = _param("decisions per episode, the time limit [the task's: 1000 in "
                                                "evaluation and demos, 200 in training]", ge=1, le=1_000_000)

    @pydantic.model_validator(mode="after")
    def _a_car(self) -> CarGoalParams:
        CarParams.from_overrides({k: v for k in _CAR_FIELDS if (v := getattr(self, k)) is not None})
        return self


_CAR_FIELDS = tuple(f.name for f in fields(CarParams))


@register
class CarGoal(Task):
    """A car on a plane drives to a goal it cannot see (:mod:`geoadapt.envs.cargoal`): 8 observations, 3 actions
    (steer, gas, brake); success within 2.5 m of the goal, 1,000 decisions at most.

    Geometry: a rigid motion of the plane moves the position and rotates the heading and the velocity; yaw rate and
    steering are unchanged. Its actuator may mirror and offset the steering (the symmetries action alignment's
    prior searches)."""

    name = "cargoal"
    env_id = ENV_ID
    obs_dim, act_dim, goal_dim = OBS_DIM, ACT_DIM, 2
    base_goals = BASE_GOALS
    target_goal = TARGET_GOAL
    max_episode_steps = MAX_EPISODE_STEPS
    train_episode_steps = 200  # geoadapt.rl.base_policies: a good policy needs ~55
    # the actuator's symmetries: the steering may be mirrored and offset (CarGoalParams' steer_gain, steer_offset)
    geometry = Geometry(positions=(OBS_POSITION,), planar_vectors=OBS_PLANAR_VECTORS, length_scale=3.0,
                        action_flips=(0,), action_offsets=(0,))
    action_box = ((-1.0, 0.0, 0.0), (1.0, 1.0, 1.0))  # steer, gas, brake
    store = "base_policies"
    expert_version = "pursuit-speed-v1"
    base_ppo = {"gamma": 0.99, "num_envs": 64, "num_steps": 16}
    params_model = CarGoalParams
    goal_reaching = True  # success: within goal_radius of the goal, which ends the episode

    def env_defaults(self) -> dict[str, Any]:
        """The car's physics (:class:`CarParams`), the env's own keyword defaults, and the time limit of evaluation
        and the demos (training rollouts stop at :attr:`train_episode_steps` unless ``max_episode_steps`` is set)."""
        from geoadapt.envs.cargoal import CarGoalEnv

        own = {k: p.default for k, p in inspect.signature(CarGoalEnv.__init__).parameters.items()
               if p.default is not inspect.Parameter.empty}
        values = {**own, **asdict(CarParams()), "max_episode_steps": MAX_EPISODE_STEPS}
        return {k: values[k] for k in self.params_model.model_fields if k in values}

    def check_goal(self, goal: Any) -> Goal:
        """Two finite numbers inside the arena the car drives in (``|x|, |y| <= ARENA_HALF_SIZE``, 50 m: leaving it
        ends the episode as a failure, so a goal beyond it can never be reached)."""
        x, y = super().check_goal(goal)
        if max(abs(x), abs(y)) > ARENA_HALF_SIZE:
            raise ValueError(f"goal ({x:g}, {y:g}) is outside CarGoal's arena (|x|, |y| <= {ARENA_HALF_SIZE:g} m): "
                             "the car could never reach it")
        return (x, y)

    def make_vec(self, num_envs: int, goal: Goal | None = None, **kwargs: Any) -> Any:
        return gym.make_vec(ENV_ID, num_envs=int(num_envs), goal=goal, **kwargs)

    def make_env(self, goal: Goal | None = None, **kwargs: Any) -> Any:
        return gym.make(ENV_ID, **({"goal": goal} if goal is not None else {}), **kwargs)

    def make_demo_env(self, goal: Goal, **kwargs: Any) -> Any:
        """One car in the single-car env (its scalar physics, not the batched env's) as a one-car vector env."""
        return SyncVectorEnv([lambda: gym.make(ENV_ID, goal=goal, **kwargs)], autoreset_mode=AutoresetMode.SAME_STEP)

    def trajectory_frame(self, trajectory, goal):
        """The car at the trajectory's end, its trail, the base goals and the target on the arena."""
        from geoadapt.envs import CarParams
        from geoadapt.envs.render import render_frame

        traj = [tuple(p[:2]) for p in (trajectory or [(0.0, 0.0)])]
        x, y = traj[-1]
        angle = math.atan2(y - traj[-2][1], x - traj[-2][0]) if len(traj) > 1 else 0.0
        frame = render_frame(goal=(float(goal[0]), float(goal[1])), goal_radius=2.5, arena_half_size=50.0,
                             pose=(x, y, angle), steer=0.0, params=CarParams(), trail=traj,
                             extra_goals=self.base_goals, size=480)
        return frame, (-50.0, 50.0, -50.0, 50.0)

    def frame_skip(self, env: Any) -> int:
        return int(env.envs[0].unwrapped.frame_skip)

    def make_render_env(self, goal: Goal, **kwargs: Any) -> Any:
        return gym.make(ENV_ID, goal=goal, render_mode="rgb_array", **kwargs)

    def expert_id(self, env_params: dict[str, Any]) -> str:
        """Under changed actuators the expert compensates them: another expert, for the demo cache."""
        actuated = any(env_params.get(k) is not None for k in ("steer_gain", "steer_offset", "throttle_gain"))
        return self.expert_version + ("+actuated-v1" if actuated else "")

    def expert(self, obs: np.ndarray, goals: np.ndarray, **env_params: Any) -> np.ndarray:
        """The pursuit expert; under changed actuators (``steer_gain``, ``steer_offset``, ``throttle_gain``) it
        compensates them, as a driver who knows the car would (:func:`geoadapt.expert.actuated_expert_action`)."""
        actuator = {k: float(env_params[k]) for k in ("steer_gain", "steer_offset", "throttle_gain", "max_steer")
                    if env_params.get(k) is not None}
        return actuated_expert_action(obs, goals, **actuator) if actuator else expert_action(obs, goals)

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
            "start_heading": env.start_heading,
            "start_heading_range": env.start_heading_range,
            "start_speed": env.start_speed,
            "reward_weights": asdict(env.reward_weights),
            "car_params": asdict(env.params),
        }

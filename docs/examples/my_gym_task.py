"""Your own robot from its Gymnasium env ID: the whole task is the subclass below (docs/extending.md).

``GymnasiumTask`` reads the sizes, the action box and the time limit from the env, and builds the task's vector env
with ``gymnasium.make_vec(..., vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP})``; the subclass declares
what the env cannot say. Name it ``--task my_gym_task:Slide`` with this directory on ``PYTHONPATH``.
"""

import numpy as np

import my_gym_env  # noqa: F401 - registers my_robot/Slide-v0, as importing your own package does
from geoadapt.tasks import Geometry, GymnasiumTask


class Slide(GymnasiumTask):
    name = "slide"
    env_id = "my_robot/Slide-v0"  # gymnasium.make(env_id, goal=(x, y)): the goal is the env's keyword argument
    base_goals = ((3.0, 0.0), (0.0, 3.0))  # the goals your base policies were trained on
    target_goal = (-3.0, 0.0)  # the default target: outside their hull
    # x, y move with the goal; the velocity rotates with the plane; the actions are world-frame pushes
    geometry = Geometry(positions=((0, 1),), planar_vectors=((2, 3),), action_vectors=((0, 1),), length_scale=0.5)
    goal_reaching = True  # success is reaching the goal, which ends the episode

    def expert(self, obs, goals, **env_params):
        """Push towards the goal, braking on the velocity (a PD controller that knows the hidden goal)."""
        return np.clip(2.0 * (np.asarray(goals) - obs[:, :2]) - 6.0 * obs[:, 2:], -1.0, 1.0).astype(np.float32)

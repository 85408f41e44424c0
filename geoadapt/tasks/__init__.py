"""Tasks as plugins (:mod:`geoadapt.tasks.base`): the registry, name or dotted-path lookup, and the shipped tasks.

``cargoal`` is the paper's car; ``sawyer_reach`` a Sawyer arm from Meta-World (the ``metaworld`` extra, imported
only when that task is used)."""

from geoadapt.goals import Goal, as_goal, goal_name, parse_goal
from geoadapt.tasks.base import TASKS, Geometry, Task, TaskError, get_task, known_tasks, register
from geoadapt.tasks.cargoal import BASE_GOALS, TARGET_GOAL, CarGoal
from geoadapt.tasks.sawyer import SawyerReach

DEFAULT_TASK = "cargoal"

__all__ = ["BASE_GOALS", "DEFAULT_TASK", "TARGET_GOAL", "TASKS", "CarGoal", "Geometry", "Goal", "SawyerReach", "Task",
           "TaskError", "as_goal", "get_task", "goal_name", "known_tasks", "parse_goal", "register"]

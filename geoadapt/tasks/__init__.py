"""Tasks as plugins (:mod:`geoadapt.tasks.base`): the registry, lookup by name, Gymnasium env ID or dotted path, the
shipped tasks, :class:`GymnasiumTask` (a task over a Gymnasium env ID, :mod:`geoadapt.tasks.gymnasium_task`), and
:func:`check_task`, which verifies a task's conventions (:mod:`geoadapt.tasks.check`).

``cargoal`` is the paper's car; ``sawyer_reach`` a Sawyer arm from Meta-World (the ``metaworld`` extra, imported
only when that task is used)."""

from geoadapt.goals import Goal, as_goal, goal_name, parse_goal
from geoadapt.tasks.base import TASKS, Geometry, NotDeclared, Task, TaskError, get_task, known_tasks, register
from geoadapt.tasks.cargoal import BASE_GOALS, TARGET_GOAL, CarGoal
from geoadapt.tasks.check import CONVENTIONS, TaskCheckError, Verdict, check_conventions, check_task, check_users_task
from geoadapt.tasks.gymnasium_task import GymnasiumTask
from geoadapt.tasks.sawyer import SawyerReach

DEFAULT_TASK = "cargoal"

__all__ = ["BASE_GOALS", "CONVENTIONS", "DEFAULT_TASK", "TARGET_GOAL", "TASKS", "CarGoal", "Geometry", "Goal",
           "GymnasiumTask", "NotDeclared", "SawyerReach", "Task", "TaskCheckError", "TaskError", "Verdict", "as_goal",
           "check_conventions", "check_task", "check_users_task", "get_task", "goal_name", "known_tasks", "parse_goal",
           "register"]

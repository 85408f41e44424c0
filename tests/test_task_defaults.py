"""No robot's constants stand as a generic default: a policy's sizes, an adapter's action box, the goal drawn in the
report and the size of ``--goal`` all come from the task."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from geoadapt.adapters import build_adapter
from geoadapt.adapters.obs_align import ObsAlign
from geoadapt.cli import build_parser
from geoadapt.commands._args import task_goal
from geoadapt.errors import UsageError
from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig
from geoadapt.report.fig_task import fig_task
from geoadapt.report.write import _target_goal
from geoadapt.tasks import CarGoal, Geometry, SawyerReach, Task

pytestmark = pytest.mark.exact


class Quad(Task):
    """A task whose goals have four coordinates (a position and a height and a yaw, say): its goals alone."""

    name = "quad"
    obs_dim, act_dim, goal_dim = 5, 2, 4
    base_goals = ((1.0, 0.0, 0.0, 0.0),)
    target_goal = (0.0, 1.0, 0.0, 0.0)
    max_episode_steps = 10
    geometry = Geometry(positions=((0, 1),))


def test_a_policy_config_has_no_robots_sizes_by_default() -> None:
    with pytest.raises(TypeError):
        PolicyConfig()  # type: ignore[call-arg]
    assert dataclasses.astuple(PolicyConfig.of_task(SawyerReach))[:2] == (39, 4)
    assert PolicyConfig.of_task(CarGoal, hidden=(8,)) == PolicyConfig(obs_dim=8, act_dim=3, hidden=(8,))


def _bases(task: type[Task], n: int = 2) -> list[GaussianMLPPolicy]:
    return [GaussianMLPPolicy(PolicyConfig.of_task(task, hidden=(8,)), generator=torch.Generator().manual_seed(i))
            .freeze() for i in range(n)]


def test_an_adapter_takes_its_tasks_action_box() -> None:
    assert build_adapter("obs_align", _bases(CarGoal), 0).action_box == CarGoal.action_box  # the default task
    sawyer = build_adapter("soft_switch", _bases(SawyerReach), task="sawyer_reach")
    assert sawyer.action_box == ((-1.0,) * 4, (1.0,) * 4)
    clipped = sawyer.clip(torch.tensor([[2.0, -2.0, 0.5, 0.0]]))
    assert clipped.tolist() == [[1.0, -1.0, 0.5, 0.0]]


def test_scratch_without_bases_is_sized_by_its_task() -> None:
    scratch = build_adapter("scratch", [], seed=3, task=SawyerReach())
    assert scratch.act(torch.zeros(2, 39)).shape == (2, 4) and scratch.action_box == SawyerReach().action_bounds
    same = build_adapter("scratch", [], seed=3, task="sawyer_reach")
    assert torch.equal(scratch.get_flat(), same.get_flat())


def test_an_adapter_built_by_hand_has_no_box_until_given_one() -> None:
    adapter = ObsAlign(_bases(CarGoal, 1)[0])
    with pytest.raises(ValueError, match="ObsAlign has no action box: build it with build_adapter"):
        _ = adapter.action_box
    assert adapter.set_action_box(*SawyerReach().action_bounds).action_box[0] == (-1.0,) * 4


def test_goal_flags_take_the_tasks_goal_dim_numbers() -> None:
    parser = build_parser()
    argv = ["demos", "--goal", "1,-2,3.5,0", "--timesteps", "10", "--out", "x.npz"]
    assert parser.parse_args(argv).goal == (1.0, -2.0, 3.5, 0.0)
    assert task_goal(Quad(), (1.0, -2.0, 3.5, 0.0)) == (1.0, -2.0, 3.5, 0.0)
    assert parser.parse_args(["pretrain", "--goals", "1,2,3,4", "-1,0,0,0"]).goals == [(1, 2, 3, 4), (-1, 0, 0, 0)]
    with pytest.raises(UsageError, match=r"--goal: a goal is 4 numbers, got \(1.0, 2.0\)"):
        task_goal(Quad(), (1.0, 2.0))
    with pytest.raises(UsageError, match=r"--goal: a goal is two numbers \(x, y\)"):
        task_goal(CarGoal(), (1.0, -2.0, 3.5, 0.0))


def test_goal_flags_refuse_what_is_not_numbers_in_one_line(cli_in_process) -> None:
    proc = cli_in_process(["demos", "--goal", "1,x", "--timesteps", "10", "--out", "x.npz"])
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "--goal" in proc.stderr and "expected numbers separated by commas" in proc.stderr


def test_the_report_draws_the_tasks_own_target_when_no_goal_was_logged(tmp_path) -> None:
    assert _target_goal("sawyer_reach") == SawyerReach.target_goal
    assert _target_goal("cargoal") == CarGoal.target_goal
    assert _target_goal("no_such_module:Task") == ()
    path = fig_task("no_such_module:Task", [(0.0, 0.0), (1.0, 1.0)], (), tmp_path / "fig.png")
    assert path.is_file()

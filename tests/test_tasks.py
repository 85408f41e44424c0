"""Tasks as plugins: a task defined in this file alone (a point robot on a plane), named by dotted path, runs a
trial and a sweep dry run; bad task input is one line and exit 2 with nothing written."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from geoadapt.cli import main
from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig
from geoadapt.policies.store import StoreEntry, load_store, save_store
from geoadapt.tasks import Geometry, Task, TaskError, get_task
from geoadapt.trial import TrialConfig, run_trial

pytestmark = pytest.mark.smoke

DOT = "test_tasks:Dot"


class DotVectorEnv(VectorEnv):
    """Points that move by 0.5 x the action on the plane; success within 0.5 of the goal, 40 steps at most."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int, goal=None, max_episode_steps: int = 40) -> None:
        self.num_envs, self.max_episode_steps = int(num_envs), int(max_episode_steps)
        self.goal = np.asarray(goal if goal is not None else Dot.base_goals[0], dtype=np.float64)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.rngs = [np.random.default_rng(i) for i in range(self.num_envs)]
        self.pos = np.zeros((self.num_envs, 2))
        self.t = np.zeros(self.num_envs, dtype=np.int64)

    def _start(self, i: int) -> None:
        self.pos[i] = self.rngs[i].uniform(-0.5, 0.5, 2)
        self.t[i] = 0

    def reset(self, *, seed: int | None = None, options: Any = None):
        if seed is not None:
            self.rngs = [np.random.default_rng(seed + i) for i in range(self.num_envs)]
        for i in range(self.num_envs):
            self._start(i)
        return self.pos.astype(np.float32), {}

    def step(self, actions):
        self.pos += 0.5 * np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
        self.t += 1
        dist = np.linalg.norm(self.pos - self.goal, axis=1)
        terminated, truncated = dist < 0.5, (self.t >= self.max_episode_steps) & (dist >= 0.5)
        rewards = -dist + 10.0 * terminated
        done = terminated | truncated
        info = {"is_success": terminated.copy(), "distance": dist}
        if done.any():
            info["final_obs"], info["_final_obs"] = self.pos.astype(np.float32).copy(), done.copy()
            for i in np.flatnonzero(done):
                self._start(i)
        return self.pos.astype(np.float32), rewards, terminated, truncated, info


class Dot(Task):
    """A user's own robot, from the task section of docs/extending.md alone."""

    name = "dot"
    obs_dim, act_dim, goal_dim = 2, 2, 2
    base_goals = ((4.0, 0.0), (0.0, 4.0))
    target_goal = (-4.0, 0.0)
    max_episode_steps = 40
    geometry = Geometry(positions=((0, 1),), length_scale=1.0)
    goal_reaching = True  # success within 0.5 of the goal ends the episode

    def make_vec(self, num_envs: int, goal=None, **kwargs: Any) -> DotVectorEnv:
        return DotVectorEnv(num_envs, goal=goal, **kwargs)

    def expert(self, obs: np.ndarray, goals: np.ndarray) -> np.ndarray:
        return np.clip(2.0 * (np.asarray(goals) - obs), -1.0, 1.0).astype(np.float32)

    def check_goal(self, goal):
        goal = super().check_goal(goal)
        if max(abs(v) for v in goal) > 10.0:
            raise ValueError(f"goal {goal} is outside the dot's workspace |x|, |y| <= 10")
        return goal


class NeedsExtra(Dot):
    name = "needs_extra"
    extra, requires = "nosuchextra", ("geoadapt_no_such_module",)


NOT_A_TASK = 42


@pytest.fixture(scope="module")
def dot_store(tmp_path_factory):
    """Random base policies of the dot's sizes, in a store (weights only: they need not succeed)."""
    path = tmp_path_factory.mktemp("dot") / "bases"
    entries = []
    for i, goal in enumerate(Dot.base_goals):
        policy = GaussianMLPPolicy(PolicyConfig(obs_dim=2, act_dim=2, hidden=(8,)),
                                   generator=torch.Generator().manual_seed(i)).freeze()
        entries.append(StoreEntry(name=f"dot{i}", goal=goal, seed=i, policy=policy, env={"task": DOT}, ppo={},
                                  env_steps=0, success_rate=0.0, eval_episodes=0, mean_return=0.0))
    save_store(path, entries)
    return path


def test_a_task_named_by_dotted_path_runs_a_trial(dot_store, tmp_path):
    assert get_task(DOT).name == "dot"
    config = TrialConfig(task=DOT, target_class="obs_align", optimiser="cem", demo_timesteps=120, iterations=3,
                         eval_episodes=8, base_policies=str(dot_store))
    assert config.goal == Dot.target_goal  # the task's default target
    result = run_trial(config, cache_dir=tmp_path / "cache")
    assert 0.0 <= result.metrics["eval/success_rate"] <= 1.0 and result.metrics["data/demo_timesteps"] == 120
    assert set(result.info["member_priors"]) == {"dot0", "dot1"}  # the rigid prior, from the dot's geometry
    assert {"shift_x", "shift_y"} <= set(result.info["member_priors"]["dot0"])
    # the expert demos were collected in the dot's env (its own obs size), and the same config gives the same numbers
    again = run_trial(config, cache_dir=tmp_path / "cache")
    assert again.metrics["eval/success_rate"] == result.metrics["eval/success_rate"]
    assert again.metrics["train/loss"] == result.metrics["train/loss"]
    assert [b.policy.config.obs_dim for b in load_store(dot_store)] == [2, 2]


def test_a_task_named_by_dotted_path_plans_a_sweep(dot_store, tmp_path, capsys):
    spec = tmp_path / "dot.yaml"
    spec.write_text(f"name: dot\ntask: '{DOT}'\nbase_policies: {dot_store}\ntargets: [[-4, 0], [0, -4]]\n"
                    "fixed: {optimiser: sgd, demo_timesteps: 100, iterations: 2}\n"
                    "space: {target_class: {grid: [obs_align, action_realign]}}\n")
    assert main(["sweep", "run", str(spec), "--dry-run"]) == 0
    plan = json.loads(capsys.readouterr().out)
    assert plan["trials"] == 4
    assert {c["config"]["task"] for c in plan["first"]} == {DOT}


@pytest.mark.parametrize("task, message", [
    ("no_such_task", "unknown task 'no_such_task' (known: cargoal"),
    ("geoadapt_no_such_pkg.tasks:Robot", "module geoadapt_no_such_pkg.tasks does not import"),
    ("test_tasks:NOT_A_TASK", "NOT_A_TASK is not a geoadapt.tasks.Task subclass"),
    ("test_tasks:Missing", "has no Missing"),
    ("test_tasks:NeedsExtra", "needs the 'nosuchextra' extra: pip install 'geoadapt[nosuchextra]'"),
])
def test_bad_tasks_are_one_line_and_exit_2(task, message, tmp_path, capsys):
    with pytest.raises(TaskError, match=message.replace("(", r"\(").replace("[", r"\[")):
        get_task(task)
    out = tmp_path / "demos.npz"
    assert main(["demos", "--task", task, "--goal", "1,1", "--timesteps", "10", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()
    spec = tmp_path / "bad.yaml"
    spec.write_text(f"name: bad\ntask: '{task}'\nfixed: {{optimiser: sgd, target_class: obs_align}}\n")
    assert main(["sweep", "run", str(spec), "--dry-run"]) == 2
    err = capsys.readouterr().err.strip()
    assert "task" in err and message in err and len(err.splitlines()) == 1


def test_a_goal_outside_the_workspace_is_refused(dot_store, tmp_path, capsys):
    out = tmp_path / "demos.npz"
    assert main(["demos", "--task", DOT, "--goal", "20,0", "--timesteps", "10", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("geoadapt") or "--goal" in err
    assert "outside the dot's workspace" in err and not out.exists()
    assert main(["adapt", "--task", DOT, "--goal", "0,20", "--target-class", "obs_align", "--optimiser", "cem",
                 "--base-policies", str(dot_store)]) == 2
    assert "goal" in capsys.readouterr().err
    assert main(["demos", "--task", DOT, "--goal", "1,2,3", "--timesteps", "10", "--out", str(out)]) == 2
    assert "two numbers" in capsys.readouterr().err


def test_demos_of_a_task_record_it_and_load_with_its_sizes(tmp_path):
    from geoadapt.demos import generate_demos, load_demos, save_demos

    demos = generate_demos((1.0, 1.0), 30, seed=3, task=DOT)
    assert demos.obs.shape == (30, 2) and demos.task == DOT and demos.terminated.any()
    path = save_demos(demos, tmp_path / "d.npz")
    back = load_demos(path)
    assert back.task == DOT and np.array_equal(back.obs, demos.obs) and back.goal == (1.0, 1.0)

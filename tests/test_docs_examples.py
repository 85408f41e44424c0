"""The extension guide's example files (docs/examples/), imported by path and run for real at a tiny budget: the
task's env keeps geoadapt's conventions and its expert reaches the goal; the class and the optimiser, registered
through the public API, run through ``run_trial``, alone and together on the example task; ``check-task`` prints what
the guide shows; the Gymnasium-ID recipe (a subclass over a plain Gymnasium env) is the guide's code, keeps every
convention and runs a trial, and its bare ``gym:`` ID refuses what it does not declare as the guide quotes."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pydantic
import pytest
import torch
from adapt_fixtures import one_thread, random_entries  # noqa: F401 (one_thread: autouse fixture)

from geoadapt import adapters, optim, tasks
from geoadapt.adapters import ADAPTERS
from geoadapt.evaluation import evaluate
from geoadapt.optim import OPTIMISERS
from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig
from geoadapt.tasks.base import _INSTANCES
from geoadapt.trial import TrialConfig, pair_reason, run_trial

pytestmark = pytest.mark.smoke

EXAMPLES = Path(__file__).resolve().parent.parent / "docs" / "examples"


def load_example(name: str):
    """``docs/examples/NAME.py`` as a module, imported by path (and importable by name: ``NAME:Class``)."""
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def examples():
    """The three example modules, their plugins registered; the registries left as they were afterwards."""
    task, cls, opt = load_example("my_task"), load_example("my_class"), load_example("my_optimiser")
    tasks.register(task.PointReach)
    adapters.register(cls.ObsShift)
    optim.register(opt.OnePlusOne)
    yield SimpleNamespace(task=task, cls=cls, opt=opt)
    tasks.TASKS.pop("point_reach")
    _INSTANCES.pop("point_reach", None)
    _INSTANCES.pop("my_task:PointReach", None)
    ADAPTERS.pop("obs_shift")
    OPTIMISERS.pop("one_plus_one")
    for name in ("my_task", "my_class", "my_optimiser"):
        sys.modules.pop(name, None)


@pytest.fixture(scope="module")
def gym_example():
    """The Gymnasium-ID recipe: the plain env (registered with Gymnasium on import) and the task over it."""
    load_example("my_gym_env")
    task = load_example("my_gym_task")
    yield task
    for key in ("my_gym_task:Slide", "gym:my_robot/Slide-v0"):
        _INSTANCES.pop(key, None)
    for name in ("my_gym_task", "my_gym_env"):
        sys.modules.pop(name, None)


GUIDE = EXAMPLES.parent / "extending.md"


def guide_block(after: str, fence: str) -> str:
    """The first ``fence`` code block of docs/extending.md after the line ``after``, without its fences."""
    text = GUIDE.read_text(encoding="utf-8")
    start = text.index(f"```{fence}\n", text.index(after)) + len(fence) + 4
    return text[start:text.index("```", start)]


def fast_eval(actor, goal, episodes, task="cargoal", **env):
    return evaluate(actor, goal, episodes=episodes, max_episode_steps=40, task=task, **env)


def point_bases(n: int = 2) -> list[SimpleNamespace]:
    """Seeded random base policies of the point's sizes, shaped like store entries (they need not succeed)."""
    return [SimpleNamespace(name=f"point{i}", goal=goal, manifest={},
                            policy=GaussianMLPPolicy(PolicyConfig(obs_dim=2, act_dim=2, hidden=(8,)),
                                                     generator=torch.Generator().manual_seed(i)).freeze())
            for i, goal in enumerate(((4.0, 0.0), (0.0, 4.0))[:n])]


def test_the_task_keeps_the_env_conventions_and_its_expert_reaches_the_goal(examples):
    task = tasks.get_task("point_reach")
    assert tasks.get_task("my_task:PointReach").name == "point_reach"  # by dotted path too
    venv = task.make_vec(4, goal=task.target_goal)
    assert venv.single_observation_space.shape == (task.obs_dim,) and venv.single_action_space.shape == (task.act_dim,)
    obs, _ = venv.reset(seed=3)
    again, _ = task.make_vec(4, goal=task.target_goal).reset(seed=3)
    alone, _ = task.make_vec(1, goal=task.target_goal).reset(seed=5)
    assert np.array_equal(obs, again) and np.array_equal(obs[2], alone[0])  # sub-env i is reset with seed + i
    successes, ended = np.zeros(4, dtype=bool), np.zeros(4, dtype=bool)
    for _ in range(task.max_episode_steps):
        obs, reward, terminated, truncated, info = venv.step(task.expert(obs, np.asarray(task.target_goal)))
        done = terminated | truncated
        if done.any():  # SAME_STEP autoreset: the last observation is in final_obs, the next episode's first in obs
            assert np.array_equal(info["_final_obs"], done)
            last = info["final_obs"][done]
            assert np.all(np.linalg.norm(last - task.target_goal, axis=1)[terminated[done]] < 0.5)
        successes |= info["is_success"]
        ended |= done
    assert successes.all() and ended.all()
    assert task.env_kwargs({"speed": 0.3}) == {"speed": 0.3}
    with pytest.raises(ValueError, match="unknown parameter 'mass'"):
        task.env_kwargs({"mass": 2.0})
    with pytest.raises(ValueError, match="outside the point's workspace"):
        task.check_goal((20.0, 0.0))


def test_the_class_is_the_base_at_first_and_runs_a_trial_with_sgd(examples, tmp_path):
    assert "obs_shift" in ADAPTERS and pair_reason("obs_shift", "sgd") is None
    base = random_entries(1)[0].policy
    shift = examples.cls.ObsShift(base)
    obs = torch.randn(5, 8, generator=torch.Generator().manual_seed(0))
    assert torch.equal(shift.act(obs), base(obs)) and shift.num_params == 8  # identity at b = 0; only b trains
    assert all(not p.requires_grad for p in base.parameters())
    config = TrialConfig(target_class="obs_shift", optimiser="sgd", demo_timesteps=128, iterations=5,
                         eval_episodes=2)
    assert config.resolved()["demo_noise"] == 0.1  # the class's own default
    result = run_trial(config, bases=random_entries(3), evaluator=fast_eval, cache_dir=tmp_path)
    assert result.info["chosen_base"] in {"base0", "base1", "base2"} and set(result.adapter_state) == {"b"}
    assert math.isfinite(result.metrics["train/loss"]) and 0.0 <= result.metrics["eval/success_rate"] <= 1.0


def test_the_optimiser_never_raises_the_loss_in_a_trial(examples, tmp_path):
    assert pair_reason("obs_align", "one_plus_one") is None and "whole MLP" in pair_reason("scratch", "one_plus_one")
    with pytest.raises(pydantic.ValidationError, match="optim.sigma"):
        TrialConfig(target_class="obs_align", optimiser="one_plus_one", optim={"sigma": -1.0})
    seen: list[tuple[int, float]] = []
    result = run_trial({"target_class": "action_align", "optimiser": "one_plus_one", "demo_timesteps": 128,
                        "iterations": 20, "eval_episodes": 2, "optim": {"sigma": 0.05}},
                       bases=random_entries(3), evaluator=fast_eval, cache_dir=tmp_path,
                       report=lambda m, step: seen.append((step, m["train/loss"])))
    steps = [step for step, _ in seen]
    assert len(steps) == 3 * 20 and steps == sorted(steps)  # every iteration of each ensemble member, in order
    members = [[loss for _, loss in seen[k:k + 20]] for k in (0, 20, 40)]
    assert all(a >= b for m in members for a, b in zip(m, m[1:], strict=False))  # keeps the best so far
    assert any(m[-1] < m[0] for m in members)  # and finds a better one
    assert result.metrics["data/demo_timesteps"] == 128 and 0.0 <= result.metrics["eval/success_rate"] <= 1.0


def test_all_three_together_a_trial_on_the_example_task(examples, tmp_path):
    config = TrialConfig(task="point_reach", target_class="obs_shift", optimiser="one_plus_one", demo_timesteps=80,
                         iterations=10, eval_episodes=2, env={"speed": 0.4})
    assert config.goal == (-4.0, 0.0)  # the task's default target
    result = run_trial(config, bases=point_bases(), evaluator=fast_eval, cache_dir=tmp_path)
    assert result.info["chosen_base"] in {"point0", "point1"} and result.adapter_state["b"].shape == (2,)
    assert result.metrics["data/demo_timesteps"] == 80 and math.isfinite(result.metrics["train/loss"])
    again = run_trial(config, bases=point_bases(), evaluator=fast_eval, cache_dir=tmp_path)
    assert again.metrics["train/loss"] == result.metrics["train/loss"]  # the same config and seed, the same numbers


def test_check_task_prints_what_the_guide_shows(examples, cli_in_process):
    shown = guide_block("### Checking a task", "console").splitlines()
    assert shown[0] == "$ PYTHONPATH=docs/examples geoadapt check-task my_task:PointReach"
    proc = cli_in_process(["check-task", "my_task:PointReach"])
    assert proc.returncode == 0 and proc.stdout.splitlines() == shown[1:]


def test_the_gymnasium_recipe_is_the_guides_code_and_keeps_every_convention(gym_example):
    source = (EXAMPLES / "my_gym_task.py").read_text(encoding="utf-8")
    block = guide_block("## A robot that already has a Gymnasium env ID", "python")
    assert block in source and len(block.strip().splitlines()) <= 15  # the whole task, as the guide shows it
    task = tasks.check_task("my_gym_task:Slide")
    assert isinstance(task, tasks.GymnasiumTask) and (task.obs_dim, task.act_dim, task.max_episode_steps) == (4, 2, 100)
    for goal in (*task.base_goals, task.target_goal):  # its expert reaches every goal, in its own vector env
        venv = task.make_vec(8, goal=goal)
        obs, _ = venv.reset(seed=0)
        reached = np.zeros(8, dtype=bool)
        for _ in range(task.max_episode_steps):
            obs, _, terminated, truncated, info = venv.step(task.expert(obs, np.asarray(goal)))
            reached |= info["is_success"]
        assert reached.all(), goal


def test_the_gymnasium_recipe_runs_a_trial(gym_example, tmp_path):
    bases = [SimpleNamespace(name=f"slide{i}", goal=goal, manifest={},
                             policy=GaussianMLPPolicy(PolicyConfig(obs_dim=4, act_dim=2, hidden=(8,)),
                                                      generator=torch.Generator().manual_seed(i)).freeze())
             for i, goal in enumerate(gym_example.Slide.base_goals)]
    config = TrialConfig(task="my_gym_task:Slide", target_class="obs_align", optimiser="sgd", demo_timesteps=60,
                         iterations=3, eval_episodes=4)
    assert config.goal == (-3.0, 0.0)
    result = run_trial(config, bases=bases, cache_dir=tmp_path)
    assert result.info["chosen_base"] in {"slide0", "slide1"} and 0.0 <= result.metrics["eval/success_rate"] <= 1.0
    assert result.metrics["data/demo_timesteps"] == 60 and math.isfinite(result.metrics["train/loss"])


def test_the_bare_id_refuses_as_the_guide_quotes(gym_example, cli_in_process):
    quoted = ("task gym:my_robot/Slide-v0 declares no expert, which demos from the expert need: declare "
              "expert(obs, goals) in a GymnasiumTask subclass")
    assert " ".join(quoted.split()) in " ".join(GUIDE.read_text(encoding="utf-8").split())
    with pytest.raises(tasks.NotDeclared, match=quoted.replace("(", r"\(").replace(")", r"\)")):
        tasks.get_task("gym:my_robot/Slide-v0").expert(np.zeros((1, 4)), np.zeros((1, 2)))
    proc = cli_in_process(["check-task", "gym:my_robot/Slide-v0"])
    assert proc.returncode == 0 and "expert       not declared: declares no expert" in proc.stdout

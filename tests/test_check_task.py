"""``check_task``: every registered task keeps its conventions, and its single env passes Gymnasium's own
``check_env``; a task that breaks one is refused in one line naming it (one broken task per convention, each a small
CarGoal subclass in this file), at ``geoadapt pretrain``, ``adapt`` and ``sweep run`` too (exit 2, before any
work), and ``geoadapt check-task`` prints each convention's verdict. The model is Gymnasium's
``tests/envs/test_envs.py`` over every spec."""

from __future__ import annotations

import json
import threading
import warnings
from typing import Any

import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env, data_equivalence
from gymnasium.vector import AutoresetMode, VectorWrapper

from geoadapt.tasks import (
    CONVENTIONS,
    TASKS,
    CarGoal,
    Geometry,
    TaskCheckError,
    TaskError,
    check_conventions,
    check_task,
    get_task,
)

pytestmark = pytest.mark.exact


@pytest.mark.parametrize("name", sorted(TASKS))
def test_every_registered_task_keeps_its_conventions(name: str) -> None:
    assert check_task(name) is get_task(name)


def test_a_task_from_the_tests_keeps_them_too() -> None:
    assert check_task("test_tasks:Dot").name == "dot"


def _episode(env: Any, seed: int, steps: int = 5) -> list[Any]:
    """What ``env`` returns over a few steps of seeded random actions from a reset with ``seed``."""
    env.action_space.seed(seed)
    out = [env.reset(seed=seed)]
    for _ in range(steps):
        out.append(env.step(env.action_space.sample()))
    return out


@pytest.mark.parametrize("name", sorted(TASKS))
def test_every_registered_tasks_single_env_passes_gymnasiums_check_env(name: str) -> None:
    """``Task.make_env()`` (what SB3 and other libraries build their own vector envs on): Gymnasium's ``check_env``,
    as Gymnasium's own tests run it over every registered spec (its warnings are advice, not failures), then two envs
    reset with one seed and stepped with the same actions return equal data."""
    task = get_task(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # infinite Box bounds and the like: advice that check_env prints as warnings
        env = task.make_env(goal=task.target_goal)
        check_env(env)
        check_env(env.unwrapped)
        env.close()
        first, second = (_episode(task.make_env(goal=task.target_goal), seed=7) for _ in range(2))
    assert data_equivalence(first, second, exact=True)


# -- broken tasks: each a CarGoal that breaks one convention --------------------------------------------------------
class _Wrapped(VectorWrapper):
    """CarGoal's vector env with ``edit(obs, info, terminated, truncated)`` applied to every step, and the attributes
    ``space_overrides`` gives (a space)."""

    def __init__(self, env: Any, edit=None, **space_overrides: Any) -> None:
        super().__init__(env)
        self.edit = edit
        for key, value in space_overrides.items():
            setattr(self, key, value)

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.env.step(actions)
        if self.edit is not None:
            obs, info = self.edit(obs, dict(info), terminated, truncated)
        return obs, reward, terminated, truncated, info


class _Broken(CarGoal):
    def wrap(self, env: Any) -> Any:
        return env

    def make_vec(self, num_envs: int, goal=None, **kwargs: Any) -> Any:
        return self.wrap(super().make_vec(num_envs, goal=goal, **kwargs))


class Unpicklable(_Broken):
    name = "unpicklable"

    def __init__(self) -> None:
        self.lock = threading.Lock()


class WrongGoalDim(_Broken):
    name = "wrong_goal_dim"
    goal_dim = 3


class TargetOutsideWorkspace(_Broken):
    name = "target_outside"

    def check_goal(self, goal):
        goal = super().check_goal(goal)
        if goal == self.target_goal:
            raise ValueError("outside the workspace")
        return goal


class AcceptsAnyGoal(_Broken):
    name = "accepts_any_goal"

    def check_goal(self, goal):
        return tuple(float(v) for v in goal)


class GeometryOutsideObs(_Broken):
    name = "geometry_outside"
    geometry = Geometry(positions=((0, 1),), planar_vectors=((2, 8),))


class WrongObsDim(_Broken):
    name = "wrong_obs_dim"
    obs_dim = 9


class Float64Obs(_Broken):
    name = "float64_obs"

    def wrap(self, env):
        space = env.single_observation_space
        low, high = space.low.astype(np.float64), space.high.astype(np.float64)
        return _Wrapped(env, single_observation_space=spaces.Box(low, high, dtype=np.float64))


class WrongActionBox(_Broken):
    name = "wrong_action_box"
    action_box = ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))


def _next_step(obs, info, terminated, truncated):
    """NEXT_STEP-like: no final observation in the info of the step that ends an episode."""
    return obs, {k: v for k, v in info.items() if k not in ("final_obs", "_final_obs")}


class NoFinalObs(_Broken):
    name = "no_final_obs"

    def wrap(self, env):
        return _Wrapped(env, _next_step)


def _last_obs_returned(obs, info, terminated, truncated):
    if "final_obs" in info:
        obs = np.where(info["_final_obs"][:, None], info["final_obs"], obs)
    return obs, info


class LastObsReturned(_Broken):
    name = "last_obs_returned"

    def wrap(self, env):
        return _Wrapped(env, _last_obs_returned)


class NextStepDeclared(_Broken):
    name = "next_step_declared"

    def wrap(self, env):
        wrapped = _Wrapped(env)
        wrapped.metadata = {**env.metadata, "autoreset_mode": AutoresetMode.NEXT_STEP}
        return wrapped


class ScalarSuccess(_Broken):
    name = "scalar_success"

    def wrap(self, env):
        return _Wrapped(env, lambda obs, info, te, tr: (obs, {**info, "is_success": bool(np.any(info["is_success"]))}))


class SameSeedForAll(_Broken):
    """Every sub-env reset with the one seed (not ``seed + i``)."""

    name = "same_seed_for_all"

    def make_vec(self, num_envs: int, goal=None, **kwargs: Any) -> Any:
        env = super().make_vec(num_envs, goal=goal, **kwargs)
        reset = env.reset
        env.reset = lambda seed=None, options=None: reset(seed=None if seed is None else [seed] * num_envs)
        return env


_DRAWS = iter(range(10**9))


class Unseeded(_Broken):
    """Ignores the seed: each env draws its own."""

    name = "unseeded"

    def make_vec(self, num_envs: int, goal=None, **kwargs: Any) -> Any:
        env = super().make_vec(num_envs, goal=goal, **kwargs)
        reset = env.reset
        env.reset = lambda seed=None, options=None: reset(seed=None if seed is None else seed + 1000 * next(_DRAWS))
        return env


class SeedOffByOne(_Broken):
    """Honours ``seed + i`` and same-seed determinism in a 2-sub-env env, but a 1-sub-env env starts elsewhere."""

    name = "seed_off_by_one"

    def make_vec(self, num_envs: int, goal=None, **kwargs: Any) -> Any:
        env = super().make_vec(num_envs, goal=goal, **kwargs)
        if num_envs == 1:
            reset = env.reset
            env.reset = lambda seed=None, options=None: reset(seed=None if seed is None else seed + 7)
        return env


class UnseededSteps(_Broken):
    """Same first observations, but the steps add noise from an unseeded generator."""

    name = "unseeded_steps"

    def wrap(self, env):
        rng = np.random.default_rng()
        return _Wrapped(env, lambda obs, info, te, tr: (obs + rng.normal(0.0, 1e-3, obs.shape).astype(obs.dtype),
                                                        info))


class ExpertTooFewActions(_Broken):
    name = "expert_shape"

    def expert(self, obs, goals, **env_params):
        return super().expert(obs, goals)[:, :2]


class ExpertOutsideBox(_Broken):
    name = "expert_outside_box"

    def expert(self, obs, goals, **env_params):
        return super().expert(obs, goals) + np.array([0.0, 2.0, 0.0], np.float32)


class ExpertRaises(_Broken):
    name = "expert_raises"

    def expert(self, obs, goals, **env_params):
        raise RuntimeError("the expert's model file is missing\nsecond line")


BROKEN = [
    (Unpicklable, "pickle", "does not pickle"),
    (WrongGoalDim, "goals", "coordinates"),
    (TargetOutsideWorkspace, "goals", "check_goal refuses target"),
    (AcceptsAnyGoal, "goals", "check_goal accepts (21.213203435596427, 21.213203435596423, 0.0), a goal of 3"),
    (GeometryOutsideObs, "geometry", "outside obs_dim 8"),
    (WrongObsDim, "spaces", "obs_dim gives (9,)"),
    (Float64Obs, "spaces", "float64, not float32"),
    (WrongActionBox, "action box", "is not the action space's box"),
    (NoFinalObs, "autoreset", "no info['final_obs']"),
    (LastObsReturned, "autoreset", "not the next episode's first"),
    (NextStepDeclared, "autoreset", "not SAME_STEP"),
    (ScalarSuccess, "is_success", "not one bool per sub-env"),
    (SameSeedForAll, "seeding", "sub-env 1 of an env reset with seed 123 does not start as a 1-sub-env env reset "
                                "with seed 124"),
    (SeedOffByOne, "seeding", "sub-env 0 of an env reset with seed 123"),
    (Unseeded, "determinism", "one env reset twice with seed 123 starts from different observations"),
    (UnseededSteps, "determinism", "differ after 1 step(s)"),
    (ExpertTooFewActions, "expert", "shape (2, 2)"),
    (ExpertOutsideBox, "expert", "outside the action box"),
    (ExpertRaises, "expert", "RuntimeError: the expert's model file is missing"),
]


@pytest.mark.parametrize(("cls", "convention", "detail"), BROKEN, ids=[c.name for c, _, _ in BROKEN])
def test_a_task_that_breaks_a_convention_is_refused_in_one_line_naming_it(cls, convention: str, detail: str) -> None:
    with pytest.raises(TaskCheckError) as caught:
        check_task(cls())
    message = str(caught.value)
    assert "\n" not in message
    assert message.startswith(f"task {cls.name}: {convention}: "), message
    assert detail in message, message
    assert caught.value.convention == convention and isinstance(caught.value, TaskError)


def test_every_convention_has_a_broken_task() -> None:
    assert {name for name, _ in CONVENTIONS} == {convention for _, convention, _ in BROKEN}


def test_pretrain_refuses_a_broken_task_in_one_line_before_training(cli_in_process, tmp_path) -> None:
    out = tmp_path / "store"
    proc = cli_in_process(["pretrain", "--task", "test_check_task:NoFinalObs", "--steps", "1024", "--episodes", "1",
                           "--out", str(out)])
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert proc.stderr.startswith("geoadapt pretrain: error: task no_final_obs: autoreset: "), proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == "" and not out.exists()


def test_check_task_prints_every_conventions_verdict(cli_in_process) -> None:
    proc = cli_in_process(["check-task", "cargoal"])
    assert proc.returncode == 0 and proc.stderr == ""
    lines = proc.stdout.splitlines()
    assert [line.split()[0] for line in lines[:-1]] == [name.split()[0] for name, _ in CONVENTIONS]
    assert all(line.endswith("  ok") for line in lines[:-1]) and lines[-1] == "task cargoal keeps every convention"
    proc = cli_in_process(["check-task", "test_check_task:NoFinalObs", "--json"])
    assert proc.returncode == 1 and proc.stderr == ""
    doc = json.loads(proc.stdout)
    statuses = {c["convention"]: c["status"] for c in doc["conventions"]}
    assert doc["task"] == "no_final_obs" and doc["ok"] is False and list(statuses) == [n for n, _ in CONVENTIONS]
    broken = [c for c in doc["conventions"] if c["status"] == "broken"]
    assert [c["convention"] for c in broken] == ["autoreset"] and "no info['final_obs']" in broken[0]["detail"]
    after = list(statuses)[list(statuses).index("autoreset") + 1:]
    assert {statuses[c] for c in after} == {"not checked"} and all(statuses[c] == "ok" for c in list(statuses)[:6])
    proc = cli_in_process(["check-task", "test_check_task:NoFinalObs"])
    assert proc.returncode == 1 and proc.stdout.splitlines()[-1] == "task no_final_obs breaks its autoreset convention"
    assert any(line.startswith("autoreset    broken: the step that ends an episode has no info['final_obs']")
               for line in proc.stdout.splitlines())


def test_check_conventions_stops_at_the_first_broken() -> None:
    verdicts = check_conventions(ExpertRaises())
    assert [v.status for v in verdicts] == ["ok"] * 5 + ["broken"] + ["not checked"] * (len(CONVENTIONS) - 6)
    assert verdicts[5].detail == "RuntimeError: the expert's model file is missing"


def test_adapt_and_sweep_run_refuse_a_broken_task_in_one_line_before_any_work(cli_in_process, tmp_path) -> None:
    artifacts = tmp_path / "artifacts"
    proc = cli_in_process(["adapt", "--task", "test_check_task:NoFinalObs", "--target-class", "obs_align",
                           "--optimiser", "cem", "--artifacts", str(artifacts), "--json"])
    assert proc.returncode == 2 and proc.stdout == "" and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert proc.stderr.startswith("geoadapt adapt: error: task no_final_obs: autoreset: ") and not artifacts.exists()
    spec = tmp_path / "broken.yaml"
    spec.write_text("name: broken\ntask: 'test_check_task:NoFinalObs'\nfixed: {optimiser: sgd, target_class: "
                    "obs_align, demo_timesteps: 100, iterations: 2}\n")
    storage = tmp_path / "sweeps"
    for extra in (["--dry-run"], ["--storage", str(storage)]):
        proc = cli_in_process(["sweep", "run", str(spec), *extra])
        assert proc.returncode == 2 and proc.stdout == "" and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
        assert "task no_final_obs: autoreset: " in proc.stderr and "Traceback" not in proc.stderr
    assert not storage.exists()

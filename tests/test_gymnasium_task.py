"""A robot that already has a Gymnasium env ID, written in this file alone: a glider registered with Gymnasium here
(``geoadapt_test/Glide-v0``, its goal the keyword argument ``goal``), made a task by a 15-line
:class:`GymnasiumTask` subclass and by its ID alone (``gym:geoadapt_test/Glide-v0``).

The task's vector env (``gymnasium.make_vec`` with ``SAME_STEP`` autoreset) is compared step by step with single envs
made by Gymnasium itself; the subclass runs a trial; the bare ID is pretrained and evaluated from the command line and
refused in one line, naming what to declare, where it lacks what a command needs; ``geoadapt/CarGoal-v0`` is the
shipped car."""

from __future__ import annotations

import json
import pickle
import re

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig
from geoadapt.policies.store import StoreEntry, save_store
from geoadapt.tasks import Geometry, GymnasiumTask, NotDeclared, TaskError, check_conventions, check_task, get_task
from geoadapt.trial import TrialConfig, run_trial

GLIDE = "geoadapt_test/Glide-v0"
BARE = f"gym:{GLIDE}"
RADIUS = 0.25


class GlideEnv(gym.Env):
    """A glider on a plane, in no way geoadapt's: observation (x, y, vx, vy) as float64; the action (ax, ay) in
    [-1, 1]^2 accelerates it, its velocity decays by 30% a step. Success within 0.25 of ``goal`` ends the episode,
    reported in the info under ``success_info``; the info's ``distance`` is the step's (a reset's too)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, goal=(1.5, 0.0), success_info: str = "is_success", render_mode: str | None = None) -> None:
        self.target, self.success_info, self.render_mode = np.asarray(goal, dtype=np.float64), success_info, render_mode
        self.observation_space = spaces.Box(-np.inf, np.inf, (4,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def _obs(self) -> np.ndarray:
        return np.concatenate([self.pos, self.vel])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos, self.vel = self.np_random.uniform(-0.2, 0.2, 2), np.zeros(2)
        return self._obs(), {"distance": float(np.linalg.norm(self.target - self.pos))}

    def step(self, action):
        self.vel = 0.7 * self.vel + 0.15 * np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self.pos = self.pos + self.vel
        distance = float(np.linalg.norm(self.target - self.pos))
        success = distance < RADIUS
        return self._obs(), -distance, success, False, {self.success_info: success, "distance": distance}

    def render(self):
        frame = np.zeros((8, 8, 3), np.uint8)
        frame[tuple(np.clip((self.pos + 2.0) * 2.0, 0, 7).astype(int))] = 255
        return frame


def glide_to_target(target=(1.5, 0.0), **kwargs) -> GlideEnv:
    """The glider under another name for its goal keyword, ``target``."""
    return GlideEnv(goal=target, **kwargs)


for env_id, extra in ((GLIDE, {}), ("geoadapt_test/GlideReached-v0", {"kwargs": {"success_info": "reached"}}),
                      ("geoadapt_test/GlideNoLimit-v0", {"max_episode_steps": None}),
                      ("geoadapt_test/GlideTarget-v0", {"entry_point": glide_to_target}),
                      ("geoadapt_test/VectorOnly-v0", {"entry_point": None, "vector_entry_point": GlideEnv})):
    if env_id not in gym.registry:
        gym.register(env_id, **{"entry_point": GlideEnv, "max_episode_steps": 30, **extra})


class Glide(GymnasiumTask):
    """The glider as a geoadapt task: what its env cannot say, declared."""

    name = "glide"
    env_id = GLIDE
    base_goals = ((1.5, 0.0), (0.0, 1.5))
    target_goal = (-1.5, 0.0)
    geometry = Geometry(positions=((0, 1),), planar_vectors=((2, 3),), action_vectors=((0, 1),), length_scale=0.5)
    goal_reaching = True  # success within 0.25 of the target ends the episode

    def expert(self, obs, goals, **env_params):
        return np.clip(3.0 * (np.asarray(goals) - obs[:, :2]) - 4.0 * obs[:, 2:], -1.0, 1.0).astype(np.float32)


class GlideReached(Glide):
    name = "glide_reached"
    env_id = "geoadapt_test/GlideReached-v0"
    success_key = "reached"


class GlideNoGeometry(GymnasiumTask):
    """Goals and an expert, no geometry: what needs no geometry runs, what needs it is refused."""

    name = "glide_no_geometry"
    env_id = GLIDE
    base_goals, target_goal = Glide.base_goals, Glide.target_goal
    expert = Glide.expert


class GlideTarget(Glide):
    name = "glide_target"
    env_id = "geoadapt_test/GlideTarget-v0"
    goal_kwarg = "target"  # gymnasium.make(env_id, target=(x, y))


class GlideTerminated(Glide):
    name = "glide_terminated"
    env_id = "geoadapt_test/GlideReached-v0"
    success_key = None  # an episode succeeds when it terminates


def random_store(path, goals, seed: int = 0):
    """Seeded random base policies of the glider's sizes in a store (they need not succeed)."""
    entries = [StoreEntry(name=f"glide{i}", goal=goal, seed=i, env={"task": BARE}, ppo={}, env_steps=0,
                          policy=GaussianMLPPolicy(PolicyConfig(obs_dim=4, act_dim=2, hidden=(8,)),
                                                   generator=torch.Generator().manual_seed(seed + i)).freeze(),
                          success_rate=0.0, eval_episodes=0, mean_return=0.0)
               for i, goal in enumerate(goals)]
    save_store(path, entries)
    return path


# -- the vector env ---------------------------------------------------------------------------------------------------
@pytest.mark.exact
def test_the_vector_env_is_gymnasiums_single_envs_with_geoadapts_conventions():
    """Sub-env 0 is driven to the target by the expert (its episode terminates on success), the others stand still
    (truncated at the 30-step limit): every step's observations, ``final_obs``, ``is_success`` and ``distance`` are
    those of three single envs made by ``gymnasium.make`` and reset with seeds 11, 12, 13."""
    task, n, seed = Glide(), 3, 11
    venv = task.make_vec(n, goal=task.target_goal)
    singles = [gym.make(GLIDE, goal=task.target_goal) for _ in range(n)]
    obs, _ = venv.reset(seed=seed)
    expected = np.stack([s.reset(seed=seed + i)[0] for i, s in enumerate(singles)])
    assert venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert obs.dtype == np.float32 and venv.single_observation_space.dtype == np.float32
    assert np.array_equal(obs, expected.astype(np.float32))
    ended = {"success": 0, "truncated": 0}
    for _ in range(31):
        actions = np.zeros((n, 2), np.float32)
        actions[0] = task.expert(obs[:1], np.asarray(task.target_goal))[0]
        obs, _, terminated, truncated, info = venv.step(actions)
        assert info["is_success"].dtype == bool and info["is_success"].shape == (n,)
        for i, single in enumerate(singles):
            s_obs, _, s_term, s_trunc, s_info = single.step(actions[i])
            assert (terminated[i], truncated[i]) == (s_term, s_trunc)
            assert info["is_success"][i] == s_info["is_success"] and info["distance"][i] == s_info["distance"]
            if s_term or s_trunc:  # SAME_STEP: the last observation in final_obs, the next episode's first returned
                assert info["_final_obs"][i] and np.array_equal(info["final_obs"][i], s_obs.astype(np.float32))
                s_obs, _ = single.reset()
                ended["success" if s_info["is_success"] else "truncated"] += 1
            else:
                assert "final_obs" not in info or not info["_final_obs"][i]
            assert np.array_equal(obs[i], s_obs.astype(np.float32))
        if "final_obs" in info:
            assert info["final_obs"].shape == (n, 4) and info["final_obs"].dtype == np.float32
    assert ended["success"] >= 1 and ended["truncated"] == 2


@pytest.mark.exact
def test_the_subclass_and_the_bare_id_keep_the_conventions_they_declare():
    assert check_task(Glide()).name == "glide"
    for task in (GlideReached(), GlideTerminated(), GlideTarget()):
        assert check_task(task) is task
    env = GlideTarget().make_env(goal=(0.5, 0.5))
    assert env.unwrapped.target.tolist() == [0.5, 0.5]  # the goal given as the env's own keyword
    verdicts = {v.convention: v for v in check_conventions(BARE)}
    assert {c: v.status for c, v in verdicts.items() if v.status != "ok"} == {
        "goals": "not declared", "geometry": "not declared", "expert": "not declared"}
    assert "declares no base_goals" in verdicts["goals"].detail and "declare expert(obs, goals)" in \
        verdicts["expert"].detail
    assert check_task(BARE) is get_task(BARE)  # not declared is not broken


@pytest.mark.exact
def test_what_the_task_reads_from_the_env():
    task = get_task(BARE)
    assert isinstance(task, GymnasiumTask) and task.name == BARE and task.env_id == GLIDE
    assert (task.obs_dim, task.act_dim, task.max_episode_steps) == (4, 2, 30)
    assert task.action_box == ((-1.0, -1.0), (1.0, 1.0)) and task.action_bounds == task.action_box
    assert task.goal_dim == 2 and task.check_goal([1, 2]) == (1.0, 2.0)  # the size of the env's default target
    assert task.env_kwargs({"max_episode_steps": 5}) == {"max_episode_steps": 5}
    with pytest.raises(ValueError, match="unknown parameter 'mass'"):
        task.env_kwargs({"mass": 1.0})
    assert pickle.loads(pickle.dumps(task)).env_id == GLIDE
    short = task.make_vec(1, goal=(9.0, 9.0), max_episode_steps=2)
    short.reset(seed=0)
    assert not short.step(np.zeros((1, 2)))[3][0] and short.step(np.zeros((1, 2)))[3][0]  # the limit given wins
    frame_env = task.make_render_env((1.0, 0.0))
    frame_env.reset(seed=0)
    assert frame_env.render().shape == (8, 8, 3)
    assert task.position(np.zeros((5, 4))).shape == (5, 0)  # no geometry declared: no position
    assert Glide().position(np.arange(8.0).reshape(2, 4)).tolist() == [[0.0, 1.0], [4.0, 5.0]]


@pytest.mark.exact
def test_what_the_bare_id_does_not_declare_is_refused_in_one_line_naming_it():
    task = get_task(BARE)
    for read, named in ((lambda: task.base_goals, "declares no base_goals"),
                        (lambda: task.target_goal, "declares no target_goal: give the goal (--goal"),
                        (lambda: task.geometry.positions, "declares no geometry"),
                        (lambda: task.expert(np.zeros((1, 4)), np.zeros((1, 2))), "declares no expert"),
                        (lambda: task.check_goal(()), "declares no target_goal"),
                        (lambda: get_task("gym:geoadapt_test/GlideNoLimit-v0").max_episode_steps,
                         "registers no time limit: declare max_episode_steps")):
        with pytest.raises(NotDeclared, match=re.escape(named)) as caught:
            read()
        assert "\n" not in str(caught.value) and str(caught.value).startswith("task gym:geoadapt_test/")
        assert "GymnasiumTask subclass" in str(caught.value)
    with pytest.raises(ValueError, match="declares no geometry"):  # a ValueError too: a field's error where validated
        task.geometry.shift_dim  # noqa: B018 - reading it raises


@pytest.mark.exact
def test_success_read_under_another_key_or_as_termination():
    bare = check_conventions("gym:geoadapt_test/GlideReached-v0")
    broken = [v for v in bare if v.status == "broken"]
    assert [v.convention for v in broken] == ["is_success"] and "has no 'is_success' for sub-env 0: set " \
        "success_key" in broken[0].detail
    for task in (GlideReached(), GlideTerminated()):
        venv = task.make_vec(2, goal=task.target_goal)
        obs, _ = venv.reset(seed=0)
        seen = np.zeros(2, bool)
        for _ in range(30):
            obs, _, terminated, _, info = venv.step(task.expert(obs, np.asarray(task.target_goal)))
            assert np.array_equal(info["is_success"], terminated)  # the glider terminates on success alone
            seen |= info["is_success"]
        assert seen.all()


@pytest.mark.exact
def test_make_env_is_sub_env_0_and_passes_gymnasiums_check_env():
    task = Glide()
    single = task.make_env(goal=task.target_goal)
    check_env(single.unwrapped)
    check_env(single)
    first, _ = single.reset(seed=4)
    vector_first = task.make_vec(1, goal=task.target_goal).reset(seed=4)[0][0]
    assert first.dtype == np.float32 and np.array_equal(first, vector_first)


@pytest.mark.exact
@pytest.mark.parametrize(("name", "message"), [
    ("gym:geoadapt_test/Nope-v0", "task gym:geoadapt_test/Nope-v0: Environment `Nope` doesn't exist in namespace "
                                  "geoadapt_test"),
    ("gym:", "gym:ENV_ID names a Gymnasium env ID"),
    ("gym:CartPole-v1", "env CartPole-v1 takes no keyword argument 'goal': set goal_kwarg"),
    ("gym:geoadapt_test/VectorOnly-v0", "registers no entry_point (a single env)"),
    ("gym:geoadapt_no_such_pkg:Robot-v0", "module geoadapt_no_such_pkg does not import"),
])
def test_a_bad_env_id_is_one_line(name: str, message: str, cli_in_process, tmp_path):
    with pytest.raises(TaskError, match=re.escape(message)):
        get_task(name)
    proc = cli_in_process(["check-task", name])
    assert proc.returncode == 2 and proc.stdout == "" and len(proc.stderr.strip().splitlines()) == 1
    assert message in proc.stderr and "Traceback" not in proc.stderr


# -- the commands -----------------------------------------------------------------------------------------------------
@pytest.mark.smoke
def test_the_subclass_runs_a_trial(tmp_path):
    store = random_store(tmp_path / "bases", Glide.base_goals)
    config = TrialConfig(task="test_gymnasium_task:Glide", target_class="obs_align", optimiser="cem",
                         demo_timesteps=60, iterations=2, eval_episodes=6, base_policies=str(store))
    assert config.goal == Glide.target_goal
    result = run_trial(config, cache_dir=tmp_path / "cache")
    again = run_trial(config, cache_dir=tmp_path / "cache")
    assert 0.0 <= result.metrics["eval/success_rate"] <= 1.0 and result.metrics["data/demo_timesteps"] == 60
    assert set(result.info["member_priors"]) == {"glide0", "glide1"}
    assert again.metrics["train/loss"] == result.metrics["train/loss"]  # the same config, the same numbers


@pytest.mark.smoke
def test_the_bare_id_pretrains_evaluates_and_checks_from_the_command_line(cli_in_process, tmp_path):
    out = tmp_path / "bases"
    proc = cli_in_process(["pretrain", "--task", BARE, "--goals", "1.5,0", "--steps", "1024", "--episodes", "4",
                           "--workers", "1", "--out", str(out)])
    assert proc.returncode == 0, proc.stderr
    proc = cli_in_process(["evaluate", "--task", BARE, "--base-policies", str(out), "--episodes", "4", "--json"])
    assert proc.returncode == 0, proc.stderr
    (row,) = json.loads(proc.stdout)["policies"]
    assert row["goal"] == [1.5, 0.0] and 0.0 <= row["eval/success_rate"] <= 1.0
    proc = cli_in_process(["check-task", BARE])
    assert proc.returncode == 0 and proc.stdout.splitlines()[1].startswith("goals        not declared: declares no "
                                                                             "base_goals")
    assert proc.stdout.splitlines()[-1] == (f"task {BARE} keeps the conventions it declares; not declared: goals, "
                                            "geometry, expert (what needs them refuses in one line)")


@pytest.mark.exact
@pytest.mark.parametrize(("args", "message"), [
    (["pretrain", "--steps", "1024"], "declares no base_goals (the goals its base policies were trained on): give "
                                      "pretrain --goals"),
    (["adapt", "--target-class", "action_align", "--optimiser", "bc", "--selection", "train"],
     "task gym:geoadapt_test/Glide-v0 declares no target_goal: give the goal (--goal"),
    (["adapt", "--target-class", "action_align", "--optimiser", "bc", "--goal", "1,0", "--selection", "train"],
     "declares no expert, which demos from the expert need"),
    (["adapt", "--target-class", "obs_align", "--optimiser", "cem", "--goal", "1,0"],
     "prior: states (obs_align's default) needs a goal-reaching task"),
])
def test_the_bare_id_is_refused_in_one_line_where_a_command_needs_more(args, message, cli_in_process, tmp_path):
    store = random_store(tmp_path / "bases", [(1.5, 0.0)])
    extra = ["--base-policies", str(store)] if args[0] == "adapt" else ["--out", str(tmp_path / "new")]
    proc = cli_in_process([*args, "--task", BARE, *extra])
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert message in proc.stderr and "Traceback" not in proc.stderr and not (tmp_path / "new").exists()


@pytest.mark.smoke
def test_a_task_without_geometry_adapts_with_a_prior_that_needs_none(cli_in_process, tmp_path):
    store = random_store(tmp_path / "bases", Glide.base_goals)
    args = ["adapt", "--task", "test_gymnasium_task:GlideNoGeometry", "--target-class", "obs_align", "--optimiser",
            "cem", "--demo-timesteps", "40", "--iterations", "1", "--eval-episodes", "4", "--selection", "train",
            "--base-policies", str(store), "--json"]
    proc = cli_in_process([*args, "--prior", "identity"])
    assert proc.returncode == 0, proc.stderr
    assert 0.0 <= json.loads(proc.stdout)["eval/success_rate"] <= 1.0
    proc = cli_in_process([*args, "--prior", "rigid"])
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "task glide_no_geometry declares no geometry" in proc.stderr and "set prior: identity" in proc.stderr


@pytest.mark.smoke
def test_the_cars_env_id_is_the_shipped_car(cli_in_process, tmp_path):
    car = get_task("cargoal")
    assert get_task("geoadapt/CarGoal-v0") is car and get_task("gym:geoadapt/CarGoal-v0") is car
    assert car.store_path() is not None  # its store and its expert come with it
    out = tmp_path / "demos.npz"
    proc = cli_in_process(["demos", "--task", "geoadapt/CarGoal-v0", "--goal", "21.2,21.2", "--timesteps", "20",
                           "--out", str(out)])
    assert proc.returncode == 0, proc.stderr
    assert out.is_file()
    proc = cli_in_process(["check-task", "geoadapt/CarGoal-v0"])
    assert proc.returncode == 0 and proc.stdout.splitlines()[-1] == "task cargoal keeps every convention"


@pytest.mark.smoke
def test_a_sweep_plans_on_the_subclass_after_checking_it(cli_in_process, tmp_path):
    store = random_store(tmp_path / "bases", Glide.base_goals)
    spec = tmp_path / "glide.yaml"
    spec.write_text(f"name: glide\ntask: 'test_gymnasium_task:Glide'\nbase_policies: {store}\n"
                    "targets: [[-1.5, 0], [0, -1.5]]\nfixed: {optimiser: sgd, demo_timesteps: 60, iterations: 2}\n"
                    "space: {target_class: {grid: [obs_align, action_realign]}}\n")
    proc = cli_in_process(["sweep", "run", str(spec), "--dry-run"])
    assert proc.returncode == 0, proc.stderr
    plan = json.loads(proc.stdout)
    assert plan["trials"] == 4 and {c["config"]["task"] for c in plan["first"]} == {"test_gymnasium_task:Glide"}

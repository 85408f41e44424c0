"""CarGoal's env parameters: the actuator (steer_gain, steer_offset, throttle_gain), the start distribution
(start_heading, start_heading_range, start_speed), their defaults bit-identical to the env before they existed,
single env == vector env under them, and the task's parameter model (``Task.env_kwargs``)."""

from __future__ import annotations

import hashlib
import math
from dataclasses import fields

import gymnasium as gym
import numpy as np
import pytest
from test_envs import rollout

from geoadapt.bench.env import expert_success
from geoadapt.envs import ENV_ID, CarGoalEnv, CarParams
from geoadapt.envs.cargoal import TWO_PI
from geoadapt.expert import expert_action
from geoadapt.tasks import BASE_GOALS, TARGET_GOAL, get_task
from geoadapt.tasks.base import Task
from geoadapt.tasks.cargoal import CarGoalParams

VEC_GOALS = [BASE_GOALS[0], BASE_GOALS[1], TARGET_GOAL, (5.0, -5.0)]
EXPERT_GOALS = np.array([BASE_GOALS[0], BASE_GOALS[1], TARGET_GOAL, BASE_GOALS[2]])
#: Every new parameter at its default, given explicitly.
EXPLICIT_DEFAULTS = {"steer_gain": 1.0, "steer_offset": 0.0, "throttle_gain": 1.0, "start_heading": 0.0,
                     "start_heading_range": TWO_PI, "start_speed": 0.0}
VARIANT = {"steer_gain": -1.0, "steer_offset": 0.1, "throttle_gain": 0.5, "start_heading_range": 0.5,
           "start_speed": 3.0}

# sha256 of seeded trajectories recorded on one machine from the code before the actuator and start parameters
# existed (commit 43abbd1). Float trajectories differ in their last bits with the CPU (NumPy's SIMD kernels, libm),
# so only the ``golden`` tier compares against these (``pytest -m golden``, on the machine that recorded them);
# ``make test`` never selects it. The default tests compare runs made in this process instead.
RECORDED = {
    "single": "d93e6f78bb30e926dd736298db0cb28486638ad643676ed79cacafdc6eb30510",
    "single_target": "a965d5b94e93962d29f3dcefbecf3e53ce4fc0a617bcd0bc826587262d2ce00f",
    "vector": "a6bbdaf109a02c7fd7452486791d3a2579e8b3e2169ae4bc74254918c2324122",
    "expert_vector": "35e830b1b23963519ef49e444d01c0a832d10c36d22443a1b7d22097536ede50",
    "expert_single": "36b5b7387d7b6d21fe5c1ac4b625c740030bdb0ae65ad7c7aed03a2779db3d2e",
}


def _single_hash(seed: int, goal, **kwargs) -> str:
    """300 random-action steps of one env (observations, rewards, terminations, success), resetting at an end."""
    env = CarGoalEnv(goal=goal, **kwargs)
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    obs, info = env.reset(seed=seed)
    h.update(obs.tobytes())
    h.update(np.float64(info["distance"]).tobytes())
    for _ in range(300):
        a = rng.uniform([-1, 0, 0], [1, 1, 1], size=3).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        h.update(obs.tobytes())
        h.update(np.float64(r).tobytes())
        h.update(bytes([term, trunc, info["is_success"]]))
        if term or trunc:
            obs, info = env.reset()
            h.update(obs.tobytes())
    return h.hexdigest()


def _vector_hash(seed: int, n: int = 4, **kwargs) -> str:
    """300 random-action steps of a 4-car vector env with a 120-step limit (so autoreset happens twice)."""
    vec = gym.make_vec(ENV_ID, num_envs=n, goals=VEC_GOALS, max_episode_steps=120, **kwargs)
    rng = np.random.default_rng(seed)
    h = hashlib.sha256()
    obs, info = vec.reset(seed=seed)
    h.update(obs.tobytes())
    for _ in range(300):
        a = rng.uniform([-1, 0, 0], [1, 1, 1], size=(n, 3)).astype(np.float32)
        obs, r, term, trunc, info = vec.step(a)
        for x in (obs, r, term, trunc, info["is_success"], info["distance"]):
            h.update(np.ascontiguousarray(x).tobytes())
        if "final_obs" in info:
            h.update(info["final_obs"].tobytes())
            h.update(info["_final_obs"].tobytes())
    return h.hexdigest()


def _expert_hashes(**kwargs) -> tuple[str, int, str, int]:
    """300 expert steps (friction 0.7) in a 4-car vector env and in one env: the hashes and the successes."""
    vec = gym.make_vec(ENV_ID, num_envs=4, goals=EXPERT_GOALS, friction=0.7, **kwargs)
    h, successes = hashlib.sha256(), 0
    obs, _ = vec.reset(seed=5)
    for _ in range(300):
        obs, r, term, trunc, info = vec.step(expert_action(obs, EXPERT_GOALS))
        successes += int(info["is_success"].sum())
        for x in (obs, r, term, trunc):
            h.update(np.ascontiguousarray(x).tobytes())
    env = CarGoalEnv(goal=TARGET_GOAL, friction=0.7, **kwargs)
    h1, successes1 = hashlib.sha256(), 0
    obs, _ = env.reset(seed=5)
    for _ in range(300):
        obs, r, term, trunc, info = env.step(expert_action(obs, TARGET_GOAL)[0])
        h1.update(obs.tobytes())
        h1.update(np.float64(r).tobytes())
        if term:
            successes1 += info["is_success"]
            obs, _ = env.reset()
    return h.hexdigest(), successes, h1.hexdigest(), successes1


_rollout = rollout  # one episode's observations and rewards (tests/test_envs.py)


ACTIONS = np.random.default_rng(321).uniform([-1, 0, 0], [1, 1, 1], size=(300, 3)).astype(np.float32)


# -- defaults: bit-identical, compared in-process ------------------------------------------------------------------
@pytest.mark.golden
def test_default_trajectories_are_bit_identical_to_the_recorded_ones():
    """On the machine that recorded them only: the default trajectories of today's env equal those of the env before
    its actuator and start parameters existed."""
    assert _single_hash(7, BASE_GOALS[0]) == RECORDED["single"]
    assert _single_hash(3, TARGET_GOAL) == RECORDED["single_target"]
    assert _vector_hash(11) == RECORDED["vector"]
    vec, vec_successes, single, single_successes = _expert_hashes()
    assert (vec, single) == (RECORDED["expert_vector"], RECORDED["expert_single"])
    assert vec_successes == 16 and single_successes == 4


@pytest.mark.exact
def test_same_seed_runs_are_bit_identical():
    """Two runs with one seed, in one process, give the same bytes (SB3's test_deterministic, on the env)."""
    assert _single_hash(7, BASE_GOALS[0]) == _single_hash(7, BASE_GOALS[0])
    assert _vector_hash(11) == _vector_hash(11)
    assert _expert_hashes() == _expert_hashes()
    assert _single_hash(7, BASE_GOALS[0]) != _single_hash(8, BASE_GOALS[0])  # the seed does reach the env


@pytest.mark.exact
def test_explicit_defaults_give_the_default_trajectories():
    """Every parameter given at its default changes no bit of a trajectory (Gymnasium's data_equivalence, in-process:
    no hash recorded on another machine is involved)."""
    assert _single_hash(7, BASE_GOALS[0], **EXPLICIT_DEFAULTS) == _single_hash(7, BASE_GOALS[0])
    assert _single_hash(3, TARGET_GOAL, **EXPLICIT_DEFAULTS) == _single_hash(3, TARGET_GOAL)
    assert _vector_hash(11, **EXPLICIT_DEFAULTS) == _vector_hash(11)
    explicit, default = _expert_hashes(**EXPLICIT_DEFAULTS), _expert_hashes()
    assert explicit == default
    vec_successes, single_successes = default[1], default[3]
    assert vec_successes >= 8 and single_successes >= 2  # the expert episodes do reach their goals (16 and 4 here)
    env = gym.make(ENV_ID, **EXPLICIT_DEFAULTS)
    assert env.unwrapped.params == CarParams()
    np.testing.assert_array_equal(_rollout(env, 4, ACTIONS), _rollout(gym.make(ENV_ID), 4, ACTIONS))


# -- single env == vector env under non-default parameters ---------------------------------------------------------
@pytest.mark.exact
def test_single_and_vector_env_agree_under_actuator_and_start_parameters():
    n, seed = 4, 11
    vec = gym.make_vec(ENV_ID, num_envs=n, goals=VEC_GOALS, **VARIANT)
    singles = [gym.make(ENV_ID, goal=g, **VARIANT) for g in VEC_GOALS]
    vobs, _ = vec.reset(seed=seed)
    sobs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(singles)])
    np.testing.assert_allclose(vobs, sobs, atol=1e-6)
    np.testing.assert_allclose(np.hypot(vobs[:, 4], vobs[:, 5]), 3.0, rtol=1e-6)  # start_speed applied
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(150):
        actions = rng.uniform([-1, 0, 0], [1, 1, 1], size=(n, 3)).astype(np.float32)
        vobs, vrew, vterm, vtrunc, vinfo = vec.step(actions)
        for i, env in enumerate(singles):
            obs, rew, term, trunc, info = env.step(actions[i])
            assert term == vterm[i] and trunc == vtrunc[i] and info["is_success"] == vinfo["is_success"][i]
            assert rew == pytest.approx(vrew[i], abs=1e-6)
            if term or trunc:
                ends += 1
                np.testing.assert_allclose(vinfo["final_obs"][i], obs, atol=1e-4)
                obs, _ = env.reset()
            np.testing.assert_allclose(vobs[i], obs, atol=1e-4)
    assert _vector_hash(11, **VARIANT) != _vector_hash(11)  # the parameters do change the trajectories


# -- the actuator ------------------------------------------------------------------------------------------------
@pytest.mark.exact
def test_steer_gain_minus_one_executes_the_negated_steering_command():
    """Steer s under gain -1 is steer -s under gain 1, exactly, from the same start, in both envs."""
    negated = ACTIONS * np.array([-1.0, 1.0, 1.0], np.float32)
    mirrored = _rollout(gym.make(ENV_ID, steer_gain=-1.0), 9, ACTIONS)
    np.testing.assert_array_equal(mirrored, _rollout(gym.make(ENV_ID), 9, negated))
    vec_mirrored = gym.make_vec(ENV_ID, num_envs=3, steer_gain=-1.0)
    vec = gym.make_vec(ENV_ID, num_envs=3)
    vec_mirrored.reset(seed=2)
    vec.reset(seed=2)
    for t in range(100):
        batch = ACTIONS[[t, t + 100, t + 200]]
        out_m, out = vec_mirrored.step(batch), vec.step(batch * np.array([-1.0, 1.0, 1.0], np.float32))
        for x, y in zip(out_m[:4], out[:4], strict=True):
            np.testing.assert_array_equal(x, y)


@pytest.mark.exact
def test_steer_gain_minus_one_mirrors_the_path_across_the_heading():
    """From the origin heading along +x towards a goal on the x axis, gain -1 drives the reflection (y -> -y) of
    the gain-1 path: observations reflected, rewards equal."""
    start = {"goal": (30.0, 0.0), "start_radius": 0.0, "start_heading_range": 0.0}
    a, b = CarGoalEnv(steer_gain=-1.0, **start), CarGoalEnv(**start)
    reflect = np.array([1, -1, 1, -1, 1, -1, -1, -1], np.float32)  # x, y, cos, sin, vx, vy, yaw rate, steer
    np.testing.assert_array_equal(a.reset(seed=0)[0], b.reset(seed=0)[0])
    off_axis = 0.0
    drive = np.stack([0.3 + 0.6 * ACTIONS[:150, 0], ACTIONS[:150, 1], np.zeros(150)], axis=1).astype(np.float32)
    for act in drive:  # mostly left, full of corrections, no brakes: skids as well
        (oa, ra, ta, *_), (ob, rb, tb, *_) = a.step(act), b.step(act)
        np.testing.assert_allclose(oa, reflect * ob, atol=1e-6)
        assert ra == pytest.approx(rb, abs=1e-9) and ta == tb
        off_axis = max(off_axis, abs(float(ob[1])))
        if ta:
            break
    assert off_axis > 5.0  # the paths did leave the axis


@pytest.mark.exact
def test_steer_offset_biases_the_wheels_within_the_lock():
    def wheels(command: float, **params) -> float:
        env = CarGoalEnv(**params)
        env.reset(seed=0)
        for _ in range(5):  # 0.05 rad per physics step: the target is reached within one timestep or two
            obs = env.step(np.array([command, 0.0, 0.0], np.float32))[0]
        return float(obs[7])

    assert wheels(0.0, steer_offset=0.1) == pytest.approx(0.1)  # a straight command sits at the offset
    assert wheels(-1.0, steer_offset=0.1) == pytest.approx(-0.5)
    assert wheels(1.0, steer_offset=0.1) == pytest.approx(0.6)  # the lock max_steer still bounds the wheels
    assert wheels(0.5, steer_gain=-1.0, steer_offset=0.1) == pytest.approx(-0.2)
    assert wheels(0.5, steer_gain=2.0) == pytest.approx(0.6)


@pytest.mark.exact
def test_throttle_gain_scales_the_engine_force():
    """(gas * 0.5) * 5000 is exactly gas * 2500: a half throttle gain is a half-strength engine, bit for bit."""
    np.testing.assert_array_equal(_rollout(gym.make(ENV_ID, throttle_gain=0.5), 5, ACTIONS),
                                  _rollout(gym.make(ENV_ID, engine_force=2500.0), 5, ACTIONS))
    env = CarGoalEnv(throttle_gain=0.0)
    obs0, _ = env.reset(seed=0)
    for _ in range(20):
        obs = env.step(np.array([0.3, 1.0, 0.0], np.float32))[0]
    np.testing.assert_array_equal(obs[:6], obs0[:6])  # no drive force: the car stays where it is


# -- the start distribution ----------------------------------------------------------------------------------------
@pytest.mark.exact
def test_start_heading_interval_and_speed():
    default, _ = gym.make_vec(ENV_ID, num_envs=300).reset(seed=1)
    obs, _ = gym.make_vec(ENV_ID, num_envs=300, start_heading=1.0, start_heading_range=0.5,
                          start_speed=4.0).reset(seed=1)
    np.testing.assert_array_equal(obs[:, :2], default[:, :2])  # always three draws: the same positions
    headings = np.arctan2(obs[:, 3], obs[:, 2])
    assert headings.min() >= 0.75 - 1e-6 and headings.max() <= 1.25 + 1e-6
    assert headings.min() < 0.8 and headings.max() > 1.2  # spread over the interval
    np.testing.assert_allclose(obs[:, 4:6], 4.0 * obs[:, 2:4], atol=1e-5)  # forward along the heading
    np.testing.assert_array_equal(obs[:, 6:], 0.0)
    fixed, _ = gym.make_vec(ENV_ID, num_envs=20, start_heading=-2.0, start_heading_range=0.0).reset(seed=1)
    np.testing.assert_allclose(np.arctan2(fixed[:, 3], fixed[:, 2]), -2.0, atol=1e-6)


@pytest.mark.parametrize("bad", [{"start_heading_range": 7.0}, {"start_speed": -1.0}, {"start_radius": -1.0},
                                 {"start_heading": math.inf}, {"steer_offset": 0.7}, {"throttle_gain": -1.0},
                                 {"steer_gain": math.nan}])
@pytest.mark.exact
def test_out_of_range_env_parameters_are_refused_by_both_envs(bad):
    name = next(iter(bad))
    with pytest.raises(ValueError, match=name):
        CarGoalEnv(**bad)
    with pytest.raises(ValueError, match=name):
        gym.make_vec(ENV_ID, num_envs=2, **bad)


# -- the expert under variants ---------------------------------------------------------------------------------------
def _expert_success(goal, episodes: int, **kwargs) -> float:
    """The expert, not told the parameters, over one episode each of ``episodes`` cars under them."""
    return expert_success(goal, episodes, 0, get_task("cargoal"), **kwargs)


@pytest.mark.smoke
def test_expert_reaches_the_goal_on_slippery_ground_and_heavy_car_but_not_with_mirrored_steering():
    # Measured (50 episodes each, base goal 0 and the target): 1.0 under every variant below but steer_gain -1, where
    # it is 0.0: the expert steers away from the goal, and the car drives out of the arena.
    for kwargs in ({"friction": 0.3}, {"mass": 2500.0}, {"friction": 0.3, "mass": 2500.0}):
        assert _expert_success(TARGET_GOAL, 40, **kwargs) >= 0.95, kwargs
    assert _expert_success(TARGET_GOAL, 40, steer_gain=-1.0) <= 0.1


# -- the parameter model ---------------------------------------------------------------------------------------------
class _Bare(Task):
    name = "bare"


@pytest.mark.exact
def test_env_kwargs_names_an_unknown_parameter_and_the_known_ones():
    task = get_task("cargoal")
    with pytest.raises(ValueError) as err:
        task.env_kwargs({"frction": 0.3})
    msg = str(err.value)
    assert msg.startswith("env: unknown parameter 'frction' (known: air_drag, brake_bias, ") and "\n" not in msg
    assert "friction, front_axle" in msg and "mass" in msg and "steer_gain" in msg
    with pytest.raises(ValueError, match=r"^eval_env: unknown parameter 'grip'"):
        task.env_kwargs({"grip": 1.0}, label="eval_env")
    with pytest.raises(ValueError, match=r"^env: unknown parameter 'friction' \(known: none\)$"):
        _Bare().env_kwargs({"friction": 0.3})
    assert _Bare().env_kwargs({}) == {} and _Bare().env_kwargs(None) == {}


@pytest.mark.parametrize("params,message", [
    ({"mass": -1.0}, "env: parameter 'mass' should be greater than 0, got -1.0"),
    ({"friction": 0}, "env: parameter 'friction' should be greater than 0, got 0"),
    ({"friction": "high"}, "env: parameter 'friction' must be a number, got 'high'"),
    ({"mass": True}, "env: parameter 'mass' must be a number, got True"),
    ({"start_speed": math.nan}, "env: parameter 'start_speed' should be a finite number, got nan"),
    ({"start_heading_range": 7.0}, "env: parameter 'start_heading_range' should be less than or equal to "
                                   "6.283185307179586, got 7.0"),
    ({"max_episode_steps": 0}, "env: parameter 'max_episode_steps' should be greater than or equal to 1, got 0"),
    ({"max_episode_steps": 2.5}, "env: parameter 'max_episode_steps' must be an integer, got 2.5"),
    ({"steer_offset": 0.5, "max_steer": 0.4}, "env: car parameter steer_offset must be within +-max_steer (0.4), "
                                              "got 0.5"),
    ({"front_axle": 0.0, "rear_axle": 0.0}, "env: car parameters mass and front_axle + rear_axle must be positive"),
    ([("mass", 1.0)], "env: expected a mapping of parameter names to values, got list"),
])
@pytest.mark.exact
def test_env_kwargs_names_a_bad_value_in_one_line(params, message):
    with pytest.raises(ValueError) as err:
        get_task("cargoal").env_kwargs(params)
    assert str(err.value) == message


@pytest.mark.exact
def test_env_kwargs_round_trip_keeps_only_the_given_keys():
    task = get_task("cargoal")
    kwargs = task.env_kwargs({"friction": 0.3, "mass": np.int64(2500), "max_episode_steps": 300, "goal_radius": None,
                              "steer_gain": np.float64(-1.0)})
    assert kwargs == {"friction": 0.3, "mass": 2500.0, "max_episode_steps": 300, "steer_gain": -1.0}
    assert [type(v) for v in kwargs.values()] == [float, float, int, float]
    assert task.env_kwargs(kwargs) == kwargs and task.env_kwargs({}) == {}
    assert set(CarGoalParams().model_dump().values()) == {None}  # None: the env's own default


@pytest.mark.exact
def test_the_model_covers_every_car_parameter_and_the_task_parameters():
    names, car = set(CarGoalParams.model_fields), {f.name for f in fields(CarParams)}
    assert car <= names
    assert names - car == {"goal_radius", "start_radius", "start_heading",
                                                          "start_heading_range", "start_speed", "max_episode_steps"}


@pytest.mark.exact
def test_env_kwargs_are_accepted_by_every_env_of_the_task():
    task = get_task("cargoal")
    given = {"mass": 1500.0, "length": 4.0, "width": 1.7, "front_axle": 1.2, "rear_axle": 1.4, "engine_force": 6000.0,
             "brake_force": 8000.0, "brake_bias": 0.5, "max_steer": 0.5, "steer_rate": 2.0,
             "cornering_stiffness": 10000.0, "friction": 0.7, "rolling_resistance": 60.0, "air_drag": 3.0,
             "gravity": 9.8, "steer_gain": -1.0, "steer_offset": 0.05, "throttle_gain": 0.8, "goal_radius": 3.0,
             "start_radius": 2.0, "start_heading": 0.5, "start_heading_range": 1.0, "start_speed": 2.0,
             "max_episode_steps": 50}
    assert set(given) == set(CarGoalParams.model_fields)
    kwargs = task.env_kwargs(given)
    car = CarParams(**{f.name: given[f.name] for f in fields(CarParams)})
    vec = task.make_vec(2, goal=TARGET_GOAL, **kwargs)
    single = task.make_env(TARGET_GOAL, **kwargs)
    demo = task.make_demo_env(TARGET_GOAL, **kwargs)
    for env in (vec, single.unwrapped, demo.envs[0].unwrapped):
        assert env.params == car and env.goal_radius == 3.0 and env.start_radius == 2.0
        assert (env.start_heading, env.start_heading_range, env.start_speed) == (0.5, 1.0, 2.0)
    assert vec.max_episode_steps == 50 and single.spec.max_episode_steps == 50
    assert demo.envs[0].spec.max_episode_steps == 50
    for env in (single, demo):  # the time limit applies
        env.reset(seed=0)
        brake = np.array([0.0, 0.0, 1.0], np.float32)
        steps = 0
        while True:
            out = env.step(brake if env is single else brake[None])
            steps += 1
            if np.any(out[2]) or np.any(out[3]):
                break
        assert steps == 50 and np.all(out[3])

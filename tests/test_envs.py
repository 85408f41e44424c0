"""CarGoal: API conformance, determinism, physics structure, reward and episode rules."""

from __future__ import annotations

import math
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from geoadapt.adapters.rigid import rigid_affine
from geoadapt.envs import ENV_ID, CarGoalEnv, CarGoalVectorEnv, CarParams, RewardWeights
from geoadapt.envs.cargoal import OBS_DIM, step_reward
from geoadapt.tasks import BASE_GOALS, TARGET_GOAL
from geoadapt.tasks.cargoal import CarGoal

RNG_ACTIONS = np.random.default_rng(123).uniform([-1, 0, 0], [1, 1, 1], size=(300, 3)).astype(np.float32)


def rollout(env: gym.Env, seed: int, actions: np.ndarray) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, reward, terminated, truncated, _ = env.step(a)
        out.append(np.append(obs, reward))
        if terminated or truncated:
            break
    return np.concatenate([np.ravel(o) for o in out])


@pytest.mark.exact
def test_check_env_passes():
    check_env(gym.make(ENV_ID).unwrapped, skip_render_check=False)


@pytest.mark.exact
def test_registered_with_time_limit_and_vector_entry_point():
    spec = gym.spec(ENV_ID)
    assert spec.max_episode_steps == 1000
    assert spec.vector_entry_point is not None
    assert isinstance(gym.make_vec(ENV_ID, num_envs=3, goal=(1.0, 2.0)), CarGoalVectorEnv)


@pytest.mark.exact
def test_spaces():
    env = gym.make(ENV_ID)
    assert env.action_space.shape == (3,)
    np.testing.assert_array_equal(env.action_space.low, [-1, 0, 0])
    np.testing.assert_array_equal(env.action_space.high, [1, 1, 1])
    assert env.observation_space.shape == (OBS_DIM,) and env.observation_space.dtype == np.float32
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert info["is_success"] is False


@pytest.mark.exact
def test_same_seed_same_trajectory_and_different_seed_differs():
    a = rollout(gym.make(ENV_ID), 7, RNG_ACTIONS)
    b = rollout(gym.make(ENV_ID), 7, RNG_ACTIONS)
    c = rollout(gym.make(ENV_ID), 8, RNG_ACTIONS)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


@pytest.mark.exact
def test_pickle_round_trip_continues_identically():
    env = gym.make(ENV_ID, goal=TARGET_GOAL)
    env.reset(seed=3)
    for a in RNG_ACTIONS[:20]:
        env.step(a)
    clone = pickle.loads(pickle.dumps(env))
    for a in RNG_ACTIONS[20:60]:
        r1, r2 = env.step(a), clone.step(a)
        np.testing.assert_array_equal(r1[0], r2[0])
        assert r1[1:4] == r2[1:4]


@pytest.mark.exact
def test_single_and_vector_env_give_the_same_trajectories():
    n, seed, goals = 4, 11, [BASE_GOALS[0], BASE_GOALS[1], TARGET_GOAL, (5.0, -5.0)]
    vec = gym.make_vec(ENV_ID, num_envs=n, goals=goals)
    singles = [gym.make(ENV_ID, goal=g) for g in goals]
    vobs, _ = vec.reset(seed=seed)
    sobs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(singles)])
    np.testing.assert_allclose(vobs, sobs, atol=1e-6)
    rng = np.random.default_rng(0)
    for _ in range(150):
        actions = rng.uniform([-1, 0, 0], [1, 1, 1], size=(n, 3)).astype(np.float32)
        vobs, vrew, vterm, vtrunc, vinfo = vec.step(actions)
        for i, env in enumerate(singles):
            obs, rew, term, trunc, info = env.step(actions[i])
            assert term == vterm[i] and trunc == vtrunc[i] and info["is_success"] == vinfo["is_success"][i]
            assert rew == pytest.approx(vrew[i], abs=1e-6)
            if term or trunc:
                np.testing.assert_allclose(vinfo["final_obs"][i], obs, atol=1e-4)
                obs, _ = env.reset()
            np.testing.assert_allclose(vobs[i], obs, atol=1e-4)


@pytest.mark.exact
def test_goal_is_not_observed():
    a, b = CarGoalEnv(goal=(30.0, 0.0)), CarGoalEnv(goal=(-10.0, 25.0))
    a.reset(seed=5)
    b.reset(seed=5)
    state = (1.0, -2.0, 0.3, 4.0, 1.0, 0.2, 0.1)
    np.testing.assert_array_equal(a.set_state(*state), b.set_state(*state))
    for act in RNG_ACTIONS[:30]:
        np.testing.assert_array_equal(a.step(act)[0], b.step(act)[0])


def _rigid(state, rot: float, shift=(0.0, 0.0)):
    x, y, angle, vx, vy, omega, steer = state
    c, s = math.cos(rot), math.sin(rot)
    return (c * x - s * y + shift[0], s * x + c * y + shift[1], angle + rot, c * vx - s * vy, s * vx + c * vy, omega,
            steer)


def _obs_transform(rot: float, shift=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    # the obs_align prior's own map
    a, b = rigid_affine(torch.tensor([[rot, *shift]], dtype=torch.float64), CarGoal.obs_dim, CarGoal.geometry)
    return a[0].numpy(), b[0].numpy()


@pytest.mark.parametrize("rot,shift", [(math.pi / 4, (0.0, 0.0)), (2.0, (0.0, 0.0)), (-1.0, (3.0, -4.0))])
@pytest.mark.exact
def test_rigid_motion_transforms_observation_affinely_and_dynamics_are_equivariant(rot, shift):
    env, moved = CarGoalEnv(), CarGoalEnv()
    env.reset(seed=0)
    moved.reset(seed=0)
    state = (2.0, 1.0, 0.4, 6.0, -1.5, 0.3, 0.2)
    a, b = _obs_transform(rot, shift)
    obs = env.set_state(*state)
    np.testing.assert_allclose(moved.set_state(*_rigid(state, rot, shift)), a @ obs + b, atol=1e-5)
    for act in RNG_ACTIONS[:40]:  # includes skidding: the tyre model is isotropic in the plane
        obs = env.step(act)[0].astype(np.float64)
        np.testing.assert_allclose(moved.step(act)[0], a @ obs + b, atol=2e-3)


@pytest.mark.exact
def test_reward_terms_have_the_documented_signs():
    w = RewardWeights()
    base = step_reward(w, 10.0, 10.0, 30.0, 0.0, False, False)
    assert step_reward(w, 10.0, 9.0, 30.0, 0.0, False, False) > base  # getting nearer pays
    assert step_reward(w, 10.0, 10.0, 30.0, 1.0, False, False) < base  # pointing away costs
    assert step_reward(w, 5.0, 5.0, 30.0, 0.0, False, False) > base  # being near costs less
    assert step_reward(w, 10.0, 10.0, 30.0, 0.0, True, False) == pytest.approx(base + 1.0)  # reaching: +10 * 0.1
    assert step_reward(w, 10.0, 10.0, 30.0, 0.0, False, True) == pytest.approx(base - 1.0)


@pytest.mark.exact
def test_truncation_at_1000_steps():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    brake = np.array([0.0, 0.0, 1.0], np.float32)
    for t in range(1000):
        _, _, terminated, truncated, info = env.step(brake)
        assert not terminated
        assert truncated == (t == 999)
    assert info["is_success"] is False


@pytest.mark.exact
def test_vector_truncation_and_autoreset():
    vec = gym.make_vec(ENV_ID, num_envs=2)
    vec.reset(seed=0)
    brake = np.tile([0.0, 0.0, 1.0], (2, 1)).astype(np.float32)
    for t in range(1000):
        obs, _, terminated, truncated, info = vec.step(brake)
        assert not terminated.any()
        assert truncated.all() == (t == 999)
    assert info["_final_obs"].all()
    assert np.linalg.norm(obs[:, :2], axis=1).max() <= 3.0 + 1e-6  # the new episodes start in the start disc


@pytest.mark.exact
def test_success_terminates_with_is_success():
    env = gym.make(ENV_ID, goal=(10.0, 0.0))
    env.reset(seed=0)
    env.unwrapped.set_state(8.0, 0.0, 0.0, vx=5.0)
    _, reward, terminated, truncated, info = env.step(np.array([0.0, 0.0, 0.0], np.float32))
    assert terminated and not truncated and info["is_success"] is True
    assert reward > 0.9


@pytest.mark.exact
def test_leaving_the_arena_terminates_as_failure():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    env.unwrapped.set_state(49.5, -40.0, 0.0, vx=20.0)
    _, reward, terminated, _, info = env.step(np.array([0.0, 1.0, 0.0], np.float32))
    assert terminated and info["is_success"] is False and reward < -0.9


@pytest.mark.exact
def test_start_distribution_is_documented_disc_with_spread_headings():
    vec = gym.make_vec(ENV_ID, num_envs=400)
    obs, _ = vec.reset(seed=1)
    r = np.linalg.norm(obs[:, :2], axis=1)
    assert r.max() <= 3.0 + 1e-6 and r.mean() > 1.5
    headings = np.arctan2(obs[:, 3], obs[:, 2])
    assert np.histogram(headings, bins=4, range=(-np.pi, np.pi))[0].min() > 60
    np.testing.assert_array_equal(obs[:, 4:], 0.0)


def _yaw_rate_at_full_lock(speed: float) -> tuple[float, float]:
    env = CarGoalEnv()
    env.reset(seed=0)
    env.set_state(0.0, 0.0, 0.0, vx=speed, steer=0.6)
    for _ in range(5):
        obs = env.step(np.array([1.0, 0.3, 0.0], np.float32))[0]
    return float(obs[6]), float(math.hypot(obs[4], obs[5]))


@pytest.mark.exact
def test_tyres_grip_at_low_speed_and_slide_past_the_friction_limit():
    """At walking pace the car turns as the kinematic bicycle says; at speed the tyres saturate, so the yaw
    rate is capped by the friction limit (lateral acceleration <= mu * g) and the car understeers wide."""
    p = CarParams()
    yaw, speed = _yaw_rate_at_full_lock(2.0)
    assert yaw >= 0.8 * speed * math.tan(p.max_steer) / p.wheelbase
    yaw, speed = _yaw_rate_at_full_lock(18.0)
    assert yaw <= 1.05 * p.friction * p.gravity / speed
    assert yaw < 0.2 * speed * math.tan(p.max_steer) / p.wheelbase


@pytest.mark.exact
def test_car_params_override_through_make_and_reject_unknown():
    env = gym.make(ENV_ID, friction=0.5, engine_force=3000.0)
    assert env.unwrapped.params.friction == 0.5 and env.unwrapped.params.engine_force == 3000.0
    assert gym.make_vec(ENV_ID, num_envs=2, friction=0.5).params == CarParams(friction=0.5)
    with pytest.raises(ValueError, match="unknown car parameter"):
        gym.make(ENV_ID, grip=3.0)
    with pytest.raises(ValueError, match="frame_skip"):
        gym.make(ENV_ID, frame_skip=0)


@pytest.mark.exact
def test_render_rgb_array_draws_goal_and_car():
    env = gym.make(ENV_ID, goal=(30.0, 0.0), render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.array([0.0, 1.0, 0.0], np.float32))
    frame = env.render()
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    gx, gy = int((30 + 50) * 4), int((50 - 0) * 4)
    assert frame[gy, gx, 1] > frame[gy, gx, 0]  # goal region is green
    assert (frame.reshape(-1, 3) == (40, 60, 160)).all(axis=1).any()  # the car body


@pytest.mark.parametrize("goal", [*BASE_GOALS, TARGET_GOAL])
@pytest.mark.smoke
def test_expert_succeeds_on_every_default_goal(goal):
    from geoadapt.bench.env import expert_success

    assert expert_success(goal, episodes=200, seed=0) >= 0.99

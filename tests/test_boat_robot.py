"""A second test robot that is not a car: a boat with drift, written in this file alone from the documented task
interface (README "Your own task", geoadapt/tasks/base.py), named by dotted path (``test_boat_robot:Boat``: the
tests directory is on sys.path under pytest, as for tests/test_tasks.py's ``test_tasks:Dot``).

The boat: a hull at position (x, y) with heading psi, a world-frame velocity (vx, vy) and a yaw rate r. Thrust in
[0, 1] pushes along the heading (surge, lightly damped). The engine idles ahead at thrust 0 (a fifth of full thrust),
so that a boat never stalls short of its goal: without the idle, a 40k-step PPO base learned to stop 2.1-2.8 m short
in 8% of its episodes. The lateral (sway) velocity decays more slowly than a car's tyres would let it, so after a
turn the boat keeps drifting sideways for a while; the rudder in [-1, 1] sets the yaw rate it relaxes to. Both
actions are the boat's own, so they do not rotate with the plane: a rigid motion of the plane moves the position
and rotates the heading and the velocity, and the dynamics are equivariant under it
(:func:`test_the_dynamics_are_equivariant_under_a_rigid_motion`), which is the symmetry its Geometry declares.

The goal is hidden from the policy; every episode starts uniform on a 2 m disc about the origin with any heading, at
rest, and succeeds (and terminates) within 2 m of the goal. Base goals lie 20 m away at 0, 90 and 180 degrees; the
default target at -60 degrees, 20 m, outside their hull and an exact rotation of each.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import time
from typing import Any

import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from geoadapt.tasks import Geometry, Task, get_task

BOAT = "test_boat_robot:Boat"

GOAL_DISTANCE = 20.0
BASE_GOALS = ((20.0, 0.0), (0.0, 20.0), (-20.0, 0.0))
TARGET_GOAL = (GOAL_DISTANCE * math.cos(math.radians(-60.0)), GOAL_DISTANCE * math.sin(math.radians(-60.0)))
OBS_DIM, ACT_DIM = 7, 2  # x, y, cos psi, sin psi, vx, vy, r | thrust, rudder

DT, SUBSTEPS = 0.25, 2  # s per decision, integration steps per decision
THRUST_ACCEL = 1.5  # m/s^2 at full thrust
IDLE = 0.2  # the engine idles ahead: thrust 0 still gives 0.2 of full thrust (0.5 m/s), so a boat never stalls
SURGE_DAMPING = 0.6  # 1/s: top speed THRUST_ACCEL / SURGE_DAMPING = 2.5 m/s
SWAY_DAMPING = 1.2  # 1/s: the sideways drift left after a turn decays over ~1 s
MAX_YAW_RATE = 1.2  # rad/s at full rudder
YAW_TAU = 0.4  # s: the yaw rate's lag behind the rudder
GOAL_RADIUS, START_RADIUS = 2.0, 2.0
SUCCESS_BONUS = 10.0


def wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def boat_step(state: np.ndarray, thrust: np.ndarray, rudder: np.ndarray, dt: float) -> np.ndarray:
    """One Euler step of ``state`` [n, 6] = (x, y, psi, vx, vy, r), vectorised over boats; returns the new state."""
    x, y, psi, vx, vy, r = state.T
    c, s = np.cos(psi), np.sin(psi)
    surge, sway = c * vx + s * vy, -s * vx + c * vy  # the velocity in the hull's frame
    surge = surge + (THRUST_ACCEL * (IDLE + (1 - IDLE) * thrust) - SURGE_DAMPING * surge) * dt
    sway = sway - SWAY_DAMPING * sway * dt
    vx, vy = c * surge - s * sway, s * surge + c * sway  # back to the world: the hull then turns under it (drift)
    r = r + (MAX_YAW_RATE * rudder - r) * (dt / YAW_TAU)
    return np.stack([x + vx * dt, y + vy * dt, wrap(psi + r * dt), vx, vy, r], axis=1)


def boat_obs(state: np.ndarray) -> np.ndarray:
    x, y, psi, vx, vy, r = state.T
    return np.stack([x, y, np.cos(psi), np.sin(psi), vx, vy, r], axis=1).astype(np.float32)


class BoatVectorEnv(VectorEnv):
    """``num_envs`` boats stepped as arrays. ``SAME_STEP`` autoreset: when a boat's episode ends, ``step`` returns
    the first observation of its next episode and ``info["final_obs"]`` (rows where ``info["_final_obs"]``) the last
    one of the episode that ended; ``info["is_success"]`` and ``info["distance"]`` per boat. Sub-env ``i`` reset with
    ``seed=s`` draws its starts from the generator of seed ``s + i``.

    Reward: the progress towards the goal (metres closer this step) and +10 at success."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 8, goal: Any = None, max_episode_steps: int | None = 250) -> None:
        self.num_envs = int(num_envs)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.render_mode = None
        self.goal = np.asarray(goal if goal is not None else TARGET_GOAL, dtype=np.float64)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
        self.single_action_space = spaces.Box(np.array([0.0, -1.0], np.float32), np.array([1.0, 1.0], np.float32),
                                              dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
        self.state = np.zeros((self.num_envs, 6))
        self.dist = np.zeros(self.num_envs)
        self.elapsed = np.zeros(self.num_envs, dtype=np.int64)

    def _start(self, mask: np.ndarray) -> None:
        for i in np.flatnonzero(mask):
            rng = self._rngs[i]
            radius, angle = START_RADIUS * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
            heading = rng.uniform(-math.pi, math.pi)
            self.state[i] = (radius * math.cos(angle), radius * math.sin(angle), heading, 0.0, 0.0, 0.0)
        self.dist[mask] = np.hypot(*(self.goal[:, None] - self.state[mask, :2].T))
        self.elapsed[mask] = 0

    def reset(self, *, seed: int | None = None, options: Any = None):
        if seed is not None:
            self._rngs = [seeding.np_random(int(seed) + i)[0] for i in range(self.num_envs)]
        self._start(np.ones(self.num_envs, dtype=bool))
        return boat_obs(self.state), {"is_success": np.zeros(self.num_envs, bool), "distance": self.dist.copy()}

    def step(self, actions):
        low, high = self.single_action_space.low, self.single_action_space.high
        a = np.clip(np.asarray(actions, dtype=np.float64).reshape(self.num_envs, ACT_DIM), low, high)
        success = np.zeros(self.num_envs, dtype=bool)
        for _ in range(SUBSTEPS):
            self.state = boat_step(self.state, a[:, 0], a[:, 1], DT / SUBSTEPS)
            success |= np.hypot(*(self.state[:, :2] - self.goal).T) <= GOAL_RADIUS
        dist = np.hypot(*(self.state[:, :2] - self.goal).T)
        reward = (self.dist - dist) + SUCCESS_BONUS * success
        self.dist = dist
        self.elapsed += 1
        terminated = success
        truncated = ~terminated & (self.elapsed >= self.max_episode_steps if self.max_episode_steps else False)
        obs = boat_obs(self.state)
        info: dict[str, Any] = {"is_success": success.copy(), "distance": dist.copy()}
        done = terminated | truncated
        if done.any():
            info["final_obs"], info["_final_obs"] = obs.copy(), done.copy()
            self._start(done)
            obs[done] = boat_obs(self.state)[done]
        return obs, reward.astype(np.float64), terminated, truncated, info


def expert_actions(obs: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """A proportional heading controller towards the goal, its aim corrected against the sideways drift (it steers
    the course over ground, not only the bow, onto the line of sight), with a yaw-rate damping term; thrust eases
    off while the bow is far from the aim."""
    obs = np.atleast_2d(np.asarray(obs, dtype=np.float64))
    goals = np.broadcast_to(np.asarray(goals, dtype=np.float64), (len(obs), 2))
    x, y, c, s, vx, vy, r = obs.T
    psi = np.arctan2(s, c)
    bearing = np.arctan2(goals[:, 1] - y, goals[:, 0] - x)
    speed = np.hypot(vx, vy)
    course = np.where(speed > 0.3, np.arctan2(vy, vx), psi)
    aim = bearing - np.clip(0.8 * wrap(course - bearing), -0.6, 0.6)  # drift correction
    err = wrap(aim - psi)
    rudder = np.clip(2.0 * err - 0.3 * r, -1.0, 1.0)
    thrust = np.clip(np.cos(err), 0.2, 1.0)
    return np.stack([thrust, rudder], axis=1).astype(np.float32)


class Boat(Task):
    """A boat with drift on a plane drives to a goal it cannot see: 7 observations, 2 actions (thrust, rudder);
    success within 2 m of the goal, 250 decisions at most (150 in PPO training)."""

    name = "boat"
    obs_dim, act_dim, goal_dim = OBS_DIM, ACT_DIM, 2
    base_goals = BASE_GOALS
    target_goal = TARGET_GOAL
    max_episode_steps = 250
    train_episode_steps = 150
    geometry = Geometry(positions=((0, 1),), planar_vectors=((2, 3), (4, 5)), length_scale=2.0)
    action_box = ((0.0, -1.0), (1.0, 1.0))  # thrust, rudder: the boat's own frame, no action_vectors
    expert_version = "boat-heading-drift-v2"
    base_ppo = {"gamma": 0.99, "num_envs": 32, "num_steps": 32}
    goal_reaching = True  # success: within 2 m of the goal, which ends the episode; one start disc for every goal

    def make_vec(self, num_envs: int, goal=None, **kwargs: Any) -> BoatVectorEnv:
        return BoatVectorEnv(num_envs, goal=goal, **{"max_episode_steps": self.max_episode_steps, **kwargs})

    def expert(self, obs: np.ndarray, goals: np.ndarray, **env_params: Any) -> np.ndarray:
        return expert_actions(obs, goals)

    def check_goal(self, goal):
        goal = super().check_goal(goal)
        if math.hypot(*goal) > 50.0:
            raise ValueError(f"goal {goal} is outside the boat's water, within 50 m of the origin")
        return goal


def rotate_state(state: np.ndarray, theta: float, shift=(0.0, 0.0)) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    x, y, psi, vx, vy, r = state.T
    return np.stack([c * x - s * y + shift[0], s * x + c * y + shift[1], wrap(psi + theta), c * vx - s * vy,
                     s * vx + c * vy, r], axis=1)


def run_expert(goal, episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """One expert episode per sub-env: (success [episodes], length [episodes])."""
    env = Boat().make_vec(episodes, goal=goal)
    obs, _ = env.reset(seed=seed)
    done, success, length = np.zeros(episodes, bool), np.zeros(episodes, bool), np.zeros(episodes, np.int64)
    for t in range(Boat.max_episode_steps):
        obs, _, term, trunc, info = env.step(expert_actions(obs, goal))
        ended = (term | trunc) & ~done
        success[ended], length[ended] = info["is_success"][ended], t + 1
        done |= ended
        if done.all():
            break
    return success, length


# -- exact: the conventions ---------------------------------------------------------------------------------------

@pytest.mark.exact
def test_the_boat_keeps_the_task_conventions():
    task = get_task(BOAT)
    assert isinstance(task, Boat) and task.goal_reaching and task.geometry.obs_rotation
    env = task.make_vec(4, goal=BASE_GOALS[0])
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert env.single_observation_space.shape == (task.obs_dim,) and env.single_action_space.shape == (task.act_dim,)
    assert env.observation_space.shape == (4, task.obs_dim) and env.action_space.shape == (4, task.act_dim)
    low, high = task.action_bounds
    assert np.array_equal(env.single_action_space.low, low) and np.array_equal(env.single_action_space.high, high)
    assert max(i for g in (*task.geometry.positions, *task.geometry.planar_vectors) for i in g) < task.obs_dim

    # sub-env i reset with seed + i: four boats seeded 7 start where single boats seeded 7, 8, 9, 10 start
    obs, info = env.reset(seed=7)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    singles = np.concatenate([task.make_vec(1, goal=BASE_GOALS[0]).reset(seed=7 + i)[0] for i in range(4)])
    assert np.array_equal(obs, singles)
    assert np.array_equal(env.reset(seed=7)[0], obs) and not np.array_equal(env.reset(seed=8)[0], obs)
    assert np.all(np.hypot(obs[:, 0], obs[:, 1]) <= START_RADIUS) and np.allclose(obs[:, 4:], 0.0)
    assert np.allclose(obs[:, 2] ** 2 + obs[:, 3] ** 2, 1.0, atol=1e-6) and not info["is_success"].any()

    # SAME_STEP autoreset: boat 0 follows the expert to success, the others idle until the time limit; a twin env
    # without a time limit shows where the idling boats are
    env = task.make_vec(3, goal=BASE_GOALS[1], max_episode_steps=60)
    twin = task.make_vec(3, goal=BASE_GOALS[1], max_episode_steps=None)
    obs, _ = env.reset(seed=0)
    twin_obs, _ = twin.reset(seed=0)
    for t in range(1, 61):
        actions = np.zeros((3, 2), np.float32)
        actions[0] = expert_actions(obs[:1], BASE_GOALS[1])[0]
        obs, reward, term, trunc, info = env.step(actions)
        twin_obs = twin.step(actions)[0]
        assert np.all(env.elapsed[1:] == t) and info["is_success"].dtype == bool and info["is_success"].shape == (3,)
        if term[0]:
            break
        assert "final_obs" not in info and np.array_equal(obs, twin_obs)
    else:
        raise AssertionError("the expert did not reach (0, 20) in 60 steps")
    assert info["is_success"][0] and reward[0] > SUCCESS_BONUS - 1 and not trunc[0]
    assert info["_final_obs"].tolist() == [True, False, False]
    assert math.hypot(*(info["final_obs"][0, :2] - BASE_GOALS[1])) <= GOAL_RADIUS + 0.7  # within the last substep
    assert math.hypot(*obs[0, :2]) <= START_RADIUS and np.allclose(obs[0, 4:], 0.0)  # the next episode's start
    for _ in range(t, 60):
        obs, reward, term, trunc, info = env.step(np.zeros((3, 2), np.float32))
        twin_obs = twin.step(np.zeros((3, 2), np.float32))[0]
    assert t < 60 and trunc[1:].all() and not term[1:].any() and info["_final_obs"][1:].all()
    assert not info["is_success"][1:].any() and np.array_equal(info["final_obs"][1:], twin_obs[1:])
    assert np.all(np.hypot(obs[1:, 0], obs[1:, 1]) <= START_RADIUS) and np.allclose(obs[1:, 4:], 0.0)

    # the task's single env sees the same episode
    single = task.make_env(goal=BASE_GOALS[1])
    first, _ = single.reset(seed=0)
    assert np.array_equal(first, task.make_vec(1, goal=BASE_GOALS[1]).reset(seed=0)[0][0])

    import geoadapt.tasks as tasks
    if hasattr(tasks, "check_task"):
        tasks.check_task(task)


@pytest.mark.exact
def test_the_dynamics_are_equivariant_under_a_rigid_motion():
    """What the Geometry declares: a rigid motion of the plane commutes with a step, actions unchanged."""
    rng = np.random.default_rng(0)
    state = np.column_stack([rng.uniform(-5, 5, (16, 2)), rng.uniform(-np.pi, np.pi, 16),
                             rng.normal(0, 1.5, (16, 2)), rng.normal(0, 0.5, 16)])
    thrust, rudder = rng.uniform(0, 1, 16), rng.uniform(-1, 1, 16)
    theta, shift = 1.1, (3.0, -2.0)
    moved_then_stepped = boat_step(rotate_state(state, theta, shift), thrust, rudder, DT)
    stepped_then_moved = rotate_state(boat_step(state, thrust, rudder, DT), theta, shift)
    assert np.allclose(wrap(moved_then_stepped[:, 2] - stepped_then_moved[:, 2]), 0.0, atol=1e-9)
    assert np.allclose(np.delete(moved_then_stepped, 2, 1), np.delete(stepped_then_moved, 2, 1), atol=1e-9)
    # and the observation: positions move, (cos, sin) and (vx, vy) rotate, the yaw rate stays
    obs, moved = boat_obs(state), boat_obs(rotate_state(state, theta, shift))
    c, s = math.cos(theta), math.sin(theta)
    rot = np.array([[c, -s], [s, c]])
    for i, j in Boat.geometry.planar_vectors:
        assert np.allclose(obs[:, [i, j]] @ rot.T, moved[:, [i, j]], atol=1e-5)
    assert np.allclose(obs[:, :2] @ rot.T + shift, moved[:, :2], atol=1e-5)
    assert np.allclose(obs[:, 6], moved[:, 6])


@pytest.mark.exact
@pytest.mark.parametrize("goal", [*BASE_GOALS, TARGET_GOAL], ids=["g0", "g90", "g180", "target"])
def test_the_expert_reaches_every_goal(goal):
    success, length = run_expert(goal, 100, seed=3)
    assert success.mean() >= 0.95, (goal, success.mean())
    assert length[success].max() < Boat.train_episode_steps  # reachable inside the training episodes too


@pytest.mark.exact
def test_the_target_is_outside_the_base_goals_hull_and_a_rotation_of_each():
    assert TARGET_GOAL[1] < 0 < TARGET_GOAL[0]  # below the x axis: every base goal has y >= 0
    assert all(math.isclose(math.hypot(*g), GOAL_DISTANCE) for g in (*BASE_GOALS, TARGET_GOAL))
    with pytest.raises(ValueError, match="outside the boat's water"):
        Boat().check_goal((60.0, 0.0))


# -- learning: bases by the project's PPO, then obs_align from one expert episode ---------------------------------

#: The exact rigid alignment of each base onto the target: theta = base angle - target angle, no shift.
EXACT_THETA_DEG = {"goal_20_0": 60.0, "goal_0_20": 150.0, "goal_m20_0": -120.0}
PRETRAIN_STEPS = 40_000


@pytest.fixture(scope="module")
def boat_store(tmp_path_factory):
    """Three bases trained with ``geoadapt pretrain`` (the project's PPO path) into a temporary store."""
    from geoadapt.cli import main

    out = tmp_path_factory.mktemp("boat") / "bases"
    stdout = io.StringIO()
    start = time.perf_counter()
    with contextlib.redirect_stdout(stdout):
        code = main(["pretrain", "--task", BOAT, "--out", str(out), "--steps", str(PRETRAIN_STEPS),
                     "--episodes", "100", "--workers", "2"])
    assert code == 0
    summary = json.loads(stdout.getvalue().strip().splitlines()[-1])
    print(f"\npretrain: {time.perf_counter() - start:.1f}s, " + ", ".join(
        f"{p['name']} {p['eval/success_rate']:.2f} ({p['env_steps']} steps, {p['train_wall_s']:.0f}s)"
        for p in summary["policies"]))
    return out, summary


@pytest.mark.learning
def test_obs_align_adapts_the_boat_from_one_expert_episode(boat_store, tmp_path):
    """obs_align + CEM from one expert episode (39-58 timesteps), the default ``prior: states`` and ``selection:
    states``, mean success >= 0.9 over seeds 0-4.

    Measured when written (bases of pretrain seed 0, 40k steps, 1.00 each): 1.00 on every seed, every member kept its
    prior, prior angles within 6.1 degrees of the exact ones. The exact rigid alignment alone drives 1.00 from every
    base; turned by 10 degrees, 0.00-0.06 (the base then drives to a point 3.5 m off the target). On this boat the
    imitation-loss prior (``prior: rigid``) also reaches 0.996 (selection train) and 1.00 (selection states), so
    this test checks that the default identifies the motion, not that it beats the older prior."""
    from geoadapt.trial import run_trial

    store, summary = boat_store
    for policy in summary["policies"]:
        assert policy["eval/success_rate"] >= 0.9, policy  # every base drives to its own goal
    rates = []
    for seed in range(5):
        start = time.perf_counter()
        result = run_trial({"target_class": "obs_align", "optimiser": "cem", "task": BOAT, "demo_episodes": 1,
                            "seed": seed, "base_policies": str(store), "eval_episodes": 50},
                           cache_dir=tmp_path / "cache")
        rate = result.metrics["eval/success_rate"]
        rates.append(rate)
        priors = {name: {k: p.get(k) for k in ("theta_deg", "shift_x", "shift_y", "loss")}
                  for name, p in result.info["member_priors"].items()}
        errors = {name: round(math.remainder(p["theta_deg"] - EXACT_THETA_DEG[name], 360.0), 1)
                  for name, p in priors.items()}
        print(f"seed {seed}: success {rate:.2f}, demo {result.metrics['data/demo_timesteps']:.0f} timesteps, "
              f"chosen {result.info['chosen_base']}, {time.perf_counter() - start:.1f}s\n"
              f"  member_priors {priors}\n  theta - exact (deg) {errors}\n"
              f"  member_kept {result.info.get('member_kept')}\n  member_evidence {result.info.get('member_evidence')}")
    print(f"mean success over seeds 0-4: {np.mean(rates):.3f} ({rates})")
    assert np.mean(rates) >= 0.9, rates

"""Sawyer reach: Meta-World's ``reach-v3-goal-hidden`` arm as a geoadapt task env, stepped lean and batched.

The arm, its MuJoCo model (Meta-World's ``sawyer_xyz/sawyer_reach_v3.xml``) and its observation are
Meta-World's; the episode rules are geoadapt's (terminate on success, a shorter time limit, a randomised hand
start, a shaped reward). Meta-World and MuJoCo are an optional extra: they are imported only when an env is
built (``pip install 'geoadapt[metaworld]'``), so importing this module never needs them. The physics, stepped
lean and batched, is :mod:`geoadapt.envs.sawyer_sim`; the goals and the workspace :mod:`geoadapt.envs.sawyer_workspace`.

## Observation
``Box(39,)`` float32, Meta-World's goal-hidden layout: hand position (0:3, the ``hand`` body), gripper
opening (3), puck position (4:7) and quaternion (7:11, x y z w), zeros (11:18), the same 18 numbers of the
previous step (18:36; at reset a copy of the first 18), and the goal slot (36:39), always zero. The puck sits
at Meta-World's default position ``(0, 0.6, 0.02)`` on the table in every episode, far below every goal and
start, so 4:11 and 22:29 are (nearly) constant.

## Action
``Box(-1, 1, (4,))``: hand displacement ``x, y, z`` (1 means 1 cm per step; the mocap target is clipped to
the box ``MOCAP_LOW..MOCAP_HIGH``) and the gripper effort. The actuator's gains ``x_gain, y_gain, z_gain,
gripper_gain`` (1 by default; -1 drives that axis inverted, a motor wired the other way) scale the clipped command,
clipped again to [-1, 1]: the action space is unchanged.

## Success, episode end
Success is Meta-World's reach success: the tool centre point (``tcp``, midway between the two finger sites,
4.5 cm below the ``hand`` body) within ``SUCCESS_RADIUS = 0.05`` m of the goal, checked after every step.
The episode *terminates* on success (``info["is_success"]`` true) and is *truncated* after
``max_episode_steps`` (default ``MAX_EPISODE_STEPS = 150``). Meta-World's limit is 500 steps; its scripted
expert needs 35-55 steps on Meta-World's goals and 38-66 on the goals here (200 seeded episodes per goal;
the hand moves at most 1 cm per step, the goals lie 0.1-0.45 m from the start region, and the last
centimetres are an exponential approach), so 150 leaves more than twice the expert's worst case for a
policy, while a stuck policy costs 150 rather than 500 steps in PPO rollouts and evaluations.

## Reward
See :class:`SawyerRewardWeights`: progress of the tcp towards the goal, a small distance penalty, and a
success bonus, all scaled by 0.1 (the same structure as CarGoal's). Meta-World's own reach reward is
positive at every step, which with termination on success would pay a policy for *not* finishing; this
reward is not.

## Starting state
Per episode the hand starts at a point drawn from the sub-env's seeded generator: uniform on a horizontal
disc of radius ``hand_init_radius`` (0.08 m) around Meta-World's ``hand_init_pos = (0, 0.6, 0.2)``, with a
height offset uniform in ``±hand_init_dz`` (0.02 m); see :func:`sample_hand_start`. The arm is first put in
the rest pose Meta-World's reset gives for the default ``hand_init_pos`` (computed once per env), the mocap
target is moved to the drawn point and the arm settles for ``settle_frames`` (10) steps with the gripper
open (the hand is then within a few mm of the point); the puck is put back in place. ``settle_frames=None``
instead repeats Meta-World's reset exactly (50 steps from the model's initial pose; slower).

## Geometry
The robot base's vertical axis (the axis of joint ``right_j0``) is the world z axis, ``x = y = 0``
(``BASE_AXIS_XY``). The observation's hand positions (0:3 and 18:21) translate with the goal, and the whole
task is (up to the arm's own joint configuration) symmetric under rotations about that axis: the mocap
target, the tcp offset (vertical) and gravity all commute with them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import register, registry
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from geoadapt.envs.sawyer_sim import (
    ACT_DIM,
    FRAME_SKIP,
    GOAL_DIM,
    HAND_INIT_POS,
    MAX_EPISODE_STEPS,
    MOCAP_HIGH,
    MOCAP_LOW,
    OBS_DIM,
    OBS_POSITIONS,
    SUCCESS_RADIUS,
    MetaWorldMissingError,
    SawyerSim,
    as_actions,
    observation_space,
)
from geoadapt.envs.sawyer_workspace import BASE_GOALS, TARGET_GOAL, check_goal, goal_at, parse_goals, sample_hand_start

SAWYER_ENV_ID = "geoadapt/SawyerReach-v0"

__all__ = [
    "ACT_DIM", "BASE_GOALS", "GOAL_DIM", "MAX_EPISODE_STEPS", "OBS_DIM", "OBS_POSITIONS", "SAWYER_ENV_ID",
    "SUCCESS_RADIUS", "TARGET_GOAL", "MetaWorldMissingError", "SawyerReachEnv", "SawyerReachVectorEnv",
    "SawyerRewardWeights", "check_goal", "goal_at", "sawyer_expert_action",
]


@dataclass(frozen=True)
class SawyerRewardWeights:
    """Reward per step, with ``d`` the tcp's distance to the goal (m) after the step, ``d_prev`` before it and
    ``d0`` at the start (at least 0.05 m)::

        scale * (progress * (d_prev - d) - distance * d / d0 + success * [d <= 0.05])

    ``progress`` is per metre: 100 gives 1 per centimetre, so a full-speed step towards the goal (1 cm) earns
    about as much as one of CarGoal's. The success bonus is paid once (the episode ends with it).
    """

    progress: float = 100.0
    distance: float = 0.1
    success: float = 10.0
    scale: float = 0.1

    def __call__(self, d_prev: np.ndarray, d: np.ndarray, d0: np.ndarray, success: np.ndarray) -> np.ndarray:
        shaped = self.progress * (d_prev - d) - self.distance * d / d0
        return self.scale * (shaped + self.success * success)


class SawyerReachVectorEnv(VectorEnv):
    """``num_envs`` independent Sawyer arms reaching hidden goals (module docstring: observation, action,
    reward, start and episode rules), stepped lean in one process.

    Same conventions as :class:`~geoadapt.envs.vector.CarGoalVectorEnv`: sub-env ``i`` reset with ``seed=s``
    uses the generator a single env reset with ``seed=s + i`` uses; autoreset is ``SAME_STEP`` (when an
    episode ends, ``step`` returns the first observation of the next one and ``info["final_obs"]``, rows where
    ``info["_final_obs"]``, the last one of the episode that ended); ``info["is_success"]`` and
    ``info["distance"]`` (tcp to goal, m) are arrays.

    ``goal=(x, y, z)`` sets every arm's goal; ``goals=[...]`` one per arm; every goal must pass
    :func:`check_goal`.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": [],
                "render_fps": 1.0 / (0.0025 * FRAME_SKIP)}

    def __init__(
        self,
        num_envs: int = 16,
        goal: Sequence[float] | None = None,
        goals: Sequence[Sequence[float]] | None = None,
        max_episode_steps: int | None = MAX_EPISODE_STEPS,
        hand_init_radius: float = 0.08,
        hand_init_dz: float = 0.02,
        settle_frames: int | None = 10,
        reward_weights: SawyerRewardWeights | None = None,
        render_mode: str | None = None,
        x_gain: float = 1.0,
        y_gain: float = 1.0,
        z_gain: float = 1.0,
        gripper_gain: float = 1.0,
    ) -> None:
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if render_mode is not None:
            raise ValueError("the lean Sawyer env does not render; use Meta-World's own env for frames")
        if goal is not None and goals is not None:
            raise ValueError("give either goal=(x, y, z) or goals=[...], not both")
        if settle_frames is not None and (int(settle_frames) != settle_frames or settle_frames < 1):
            raise ValueError(f"settle_frames must be a positive integer or None, got {settle_frames!r}")
        if not (hand_init_radius >= 0.0 and hand_init_dz >= 0.0):
            raise ValueError("hand_init_radius and hand_init_dz must be non-negative")
        self.num_envs = int(num_envs)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.hand_init_radius = float(hand_init_radius)
        self.hand_init_dz = float(hand_init_dz)
        self.settle_frames = None if settle_frames is None else int(settle_frames)
        self.frame_skip = FRAME_SKIP
        self.reward_weights = reward_weights or SawyerRewardWeights()
        #: the actuator's gain per action dimension (the module docstring's Action); None: all 1, nothing scaled
        gains = np.array([x_gain, y_gain, z_gain, gripper_gain], dtype=np.float64)
        self.action_gain = None if np.all(gains == 1.0) else gains
        self.render_mode = None
        self.set_goals(goals if goals is not None else [goal if goal is not None else BASE_GOALS[0]])
        self._check_starts()

        self.single_action_space = spaces.Box(-1.0, 1.0, (ACT_DIM,), dtype=np.float32)
        self.single_observation_space = observation_space()
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

        self._sim = SawyerSim(self.num_envs, self.settle_frames)
        self._rngs = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
        self._dist = np.zeros(self.num_envs)
        self._d0 = np.ones(self.num_envs)
        self._elapsed = np.zeros(self.num_envs, dtype=np.int64)
        self._holding = False
        self._held = np.zeros(self.num_envs, dtype=bool)
        self._last_obs = np.zeros((self.num_envs, OBS_DIM), dtype=np.float32)
        self._started = False

    def _check_starts(self) -> None:
        lo = np.array(HAND_INIT_POS) - (self.hand_init_radius, self.hand_init_radius, self.hand_init_dz)
        hi = np.array(HAND_INIT_POS) + (self.hand_init_radius, self.hand_init_radius, self.hand_init_dz)
        if (lo < MOCAP_LOW).any() or (hi > MOCAP_HIGH).any():
            raise ValueError("the hand start region leaves the mocap box; lower hand_init_radius or hand_init_dz")

    def set_goals(self, goals: Sequence[Sequence[float]]) -> None:
        """Set the goals: one for every arm, or one per arm. Takes effect at once (success and reward)."""
        self.goals = parse_goals(goals, self.num_envs)

    # -- the episode logic without autoreset (the single env uses it too) ----------------------------------
    def _reset_rows(self, mask: np.ndarray) -> None:
        sim = self._sim
        for i in np.flatnonzero(mask):
            start = sample_hand_start(self._rngs[i], self.hand_init_radius, self.hand_init_dz)
            sim.reset_row(int(i), start)
        rows = np.flatnonzero(mask)
        sim.prev[rows] = sim.current(rows)  # Meta-World's reset: the previous-step copy is the first frame
        dist = np.linalg.norm(sim.tcp()[rows] - self.goals[rows], axis=1)
        self._dist[rows] = dist
        self._d0[rows] = np.maximum(dist, SUCCESS_RADIUS)
        self._elapsed[rows] = 0

    def _reset_obs(self, rows: np.ndarray) -> np.ndarray:
        sim = self._sim
        cur = sim.current(rows)
        obs = np.zeros((len(cur), OBS_DIM))
        obs[:, :18] = cur
        obs[:, 18:36] = cur
        return obs.astype(np.float32)

    def _step_rows(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        sim = self._sim
        held = self._held
        sim.step(self._actuated(as_actions(actions, self.num_envs)), ~held if held.any() else None)
        obs = sim.observe(clip=True).astype(np.float32)
        if held.any():  # a held arm keeps its last observation (observe moved its previous-frame copy on)
            obs[held] = self._last_obs[held]
        dist = np.linalg.norm(sim.tcp() - self.goals, axis=1)
        success = (dist <= SUCCESS_RADIUS) & ~held
        reward = np.where(held, 0.0, self.reward_weights(self._dist, dist, self._d0, success))
        self._dist = dist
        self._elapsed += ~held
        truncated = ~success & ~held
        if self.max_episode_steps is not None:
            truncated &= self._elapsed >= self.max_episode_steps
        else:
            truncated &= False
        return obs, reward.astype(np.float64), success, truncated, dist

    def _actuated(self, a: np.ndarray) -> np.ndarray:
        """The clipped commands ``a`` as the actuator executes them: times its gains, clipped to [-1, 1] again."""
        if self.action_gain is None:
            return a
        return np.clip(a * self.action_gain.astype(a.dtype), -1, 1)

    # -- Gymnasium VectorEnv API ----------------------------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"expected {self.num_envs} seeds, got {len(seeds)}")
            self._rngs = [seeding.np_random(int(s))[0] for s in seeds]
        everyone = np.ones(self.num_envs, dtype=bool)
        self._held[:] = False
        self._reset_rows(everyone)
        self._started = True
        obs = self._reset_obs(np.flatnonzero(everyone))
        self._last_obs = obs.copy()
        return obs, {"is_success": np.zeros(self.num_envs, bool), "distance": self._dist.copy()}

    def step(self, actions):
        obs, reward, terminated, truncated, dist = self._step_rows(actions)
        info: dict[str, Any] = {"is_success": terminated.copy(), "distance": dist.copy()}
        done = terminated | truncated
        if done.any():
            info["final_obs"] = obs.copy()
            info["_final_obs"] = done
            if self._holding:  # held where they ended, not reset (hold_ended)
                self._held |= done
            else:
                self._reset_rows(done)
                rows = np.flatnonzero(done)
                obs[rows] = self._reset_obs(rows)
        self._last_obs = obs.copy()
        return obs, reward, terminated, truncated, info

    def hold_ended(self, on: bool) -> np.ndarray:
        """``on``: from now, an arm whose episode ends is held where it ended instead of reset: it is neither
        stepped nor reset, keeps its last observation, earns 0 and never ends again. An evaluation holds them
        (:meth:`geoadapt.rollout.Rollout.first_episodes` scores each arm's first episode alone): every arm is its
        own ``MjData`` with its own generator, so the other arms' episodes are exactly what they would be, and the
        ended ones cost nothing (a reset costs ~0.8 ms, ~40 steps of physics). Off: the held arms are reset now (as
        autoreset would have, from their own generators) and the observation of every arm is returned."""
        self._holding = bool(on)
        if not on and self._held.any():
            rows = np.flatnonzero(self._held)
            self._held[:] = False
            self._reset_rows(np.isin(np.arange(self.num_envs), rows))
            self._last_obs[rows] = self._reset_obs(rows)
        return self._last_obs.copy()

    def hand_positions(self) -> np.ndarray:
        """``(num_envs, 3)`` float64 hand positions now (the observation's 0:3 before float32 rounding)."""
        return self._sim.xpos[:, 0].copy()

    def tcp_positions(self) -> np.ndarray:
        """``(num_envs, 3)`` tool centre points now (what success is measured on)."""
        return self._sim.tcp()


class SawyerReachEnv(gym.Env):
    """One Sawyer arm (a :class:`SawyerReachVectorEnv` of one sub-env, without autoreset): the Gymnasium
    single-env API with the same observation, action, reward, start and episode rules. Reset with ``seed=s``
    it gives the trajectories sub-env ``i`` of a vector env reset with ``seed=s - i`` gives. ``info`` holds
    ``is_success`` and ``distance`` (tcp to goal, m). Truncates by itself after ``max_episode_steps``."""

    metadata = {"render_modes": [], "render_fps": 1.0 / (0.0025 * FRAME_SKIP)}

    def __init__(self, goal: Sequence[float] = BASE_GOALS[0], **kwargs: Any) -> None:
        self._vec = SawyerReachVectorEnv(num_envs=1, goal=goal, **kwargs)
        self.goal = tuple(float(v) for v in self._vec.goals[0])
        self.max_episode_steps = self._vec.max_episode_steps
        self.action_space = self._vec.single_action_space
        self.observation_space = self._vec.single_observation_space
        self._done = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._vec._rngs[0] = self.np_random
        self._vec._reset_rows(np.ones(1, dtype=bool))
        self._vec._started = True
        self._done = False
        obs = self._vec._reset_obs(np.zeros(1, dtype=np.int64))[0]
        return obs, {"is_success": False, "distance": float(self._vec._dist[0])}

    def step(self, action):
        if self._done:
            raise RuntimeError("the episode has ended; call reset()")
        obs, reward, terminated, truncated, dist = self._vec._step_rows(np.reshape(action, (1, ACT_DIM)))
        self._done = bool(terminated[0] or truncated[0])
        info = {"is_success": bool(terminated[0]), "distance": float(dist[0])}
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), info


# -- the expert ---------------------------------------------------------------------------------------------
EXPERT_GAIN = 5.0  # Meta-World's SawyerReachV3Policy: move(hand, to_xyz=goal, p=5.0)


def sawyer_expert_action(obs: np.ndarray, goals: np.ndarray, gains: Sequence[float] | None = None) -> np.ndarray:
    """Meta-World's scripted ``SawyerReachV3Policy`` given the true goal, batched: actions ``(n, 4)`` float32
    for observations ``(n, 39)`` and goals ``(n, 3)`` (or one goal ``(3,)``).

    The policy reads the goal from obs[36:39], which the goal-hidden observation leaves zero; this is its
    action with the goal written there: ``5 * (goal - hand)`` for the hand and 0 for the gripper, clipped to
    the action box (the env clips too, so the executed motion is the same). ``gains``: the actuator's (the env's
    ``x_gain`` ... ``gripper_gain``), which the expert compensates as one who knows the arm would: the command that
    the actuator turns into that motion (divided by the gain, clipped; 0 on an axis of gain 0).
    """
    obs = np.atleast_2d(np.asarray(obs))
    goals = np.broadcast_to(np.asarray(goals, dtype=np.float64), (len(obs), GOAL_DIM))
    action = np.zeros((len(obs), ACT_DIM), dtype=np.float32)
    action[:, :3] = EXPERT_GAIN * (goals - obs[:, 0:3])
    action = np.clip(action, -1.0, 1.0)
    if gains is None:
        return action
    g = np.asarray(gains, dtype=np.float32)
    return np.clip(np.divide(action, g, out=np.zeros_like(action), where=g != 0), -1.0, 1.0)


if SAWYER_ENV_ID not in registry:
    register(
        id=SAWYER_ENV_ID,
        entry_point="geoadapt.envs.sawyer:SawyerReachEnv",
        vector_entry_point="geoadapt.envs.sawyer:SawyerReachVectorEnv",
    )

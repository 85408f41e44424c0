"""Sawyer reach: Meta-World's ``reach-v3-goal-hidden`` arm as a geoadapt task env, stepped lean and batched.

The arm, its MuJoCo model (Meta-World's ``sawyer_xyz/sawyer_reach_v3.xml``) and its observation are
Meta-World's; the episode rules are geoadapt's (terminate on success, a shorter time limit, a randomised hand
start, a shaped reward). Meta-World and MuJoCo are an optional extra: they are imported only when an env is
built (``pip install 'geoadapt[metaworld]'``), so importing this module never needs them.

## Lean stepping
Meta-World's own ``step`` spends most of its time in Python (about 2,900 steps/s on one core). Here every
sub-env is one ``MjData`` of a shared ``MjModel`` and a step does only what changes the physics or the
observation, in Meta-World's order and arithmetic: the mocap target moves by ``clip(a[:3]) * 0.01`` within
the mocap box, the gripper gets ``ctrl = (a[3], -a[3])``, ``mj_step`` runs ``frame_skip = 5`` times, then
``mj_forward`` (Meta-World calls it after each step; it also sets the solver's warm start, so leaving it out
would change later steps in the last bits, and the puck's contact with the table amplifies that). The
observation is then built from ``xpos``/``site_xpos``/``geom_xmat`` for all sub-envs at once. The result equals
Meta-World's own env for the same state and actions (``tests/test_sawyer_env.py`` checks it step by step).

## Observation
``Box(39,)`` float32, Meta-World's goal-hidden layout: hand position (0:3, the ``hand`` body), gripper
opening (3), puck position (4:7) and quaternion (7:11, x y z w), zeros (11:18), the same 18 numbers of the
previous step (18:36; at reset a copy of the first 18), and the goal slot (36:39), always zero. The puck sits
at Meta-World's default position ``(0, 0.6, 0.02)`` on the table in every episode, far below every goal and
start, so 4:11 and 22:29 are (nearly) constant.

## Action
``Box(-1, 1, (4,))``: hand displacement ``x, y, z`` (1 means 1 cm per step; the mocap target is clipped to
the box ``MOCAP_LOW..MOCAP_HIGH``) and the gripper effort.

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

import math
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

from geoadapt.errors import UsageError

SAWYER_ENV_ID = "geoadapt/SawyerReach-v0"
MODEL_FILE = "sawyer_xyz/sawyer_reach_v3.xml"
OBS_DIM = 39
ACT_DIM = 4
GOAL_DIM = 3
OBS_HAND = (0, 1, 2)
OBS_PREV_HAND = (18, 19, 20)
OBS_GOAL = (36, 37, 38)
#: What a translation moves: the hand positions of this and the previous step.
OBS_POSITIONS = (OBS_HAND, OBS_PREV_HAND)
#: World ``(x, y)`` of the robot base's vertical axis (joint ``right_j0``: anchor ``(0, 0, 0.08)``, axis z).
BASE_AXIS_XY = (0.0, 0.0)

FRAME_SKIP = 5  # Meta-World's: 5 MuJoCo steps of 2.5 ms per env step (80 Hz control)
ACTION_SCALE = 0.01  # Meta-World's: metres of mocap displacement per unit action
MAX_EPISODE_STEPS = 150
METAWORLD_MAX_PATH_LENGTH = 500
SUCCESS_RADIUS = 0.05  # Meta-World's reach success: tcp within 5 cm of the goal
HAND_INIT_POS = (0.0, 0.6, 0.2)  # Meta-World's reach-v3 hand_init_pos
OBJ_INIT_POS = (0.0, 0.6, 0.02)  # Meta-World's reach-v3 obj_init_pos (the puck)
MOCAP_LOW = (-0.5, 0.40, 0.05)  # Meta-World's reach-v3 hand_low = mocap_low
MOCAP_HIGH = (0.5, 1.0, 0.5)  # Meta-World's reach-v3 hand_high = mocap_high
HAND_SPACE_LOW = (-0.525, 0.348, -0.0525)  # Meta-World's observation bounds of the hand
HAND_SPACE_HIGH = (0.525, 1.025, 0.7)
TCP_OFFSET = (0.0, 0.0, -0.045)  # tcp relative to the hand body (measured; the hand's orientation is held)
#: The arm's reach, measured by driving the mocap target slowly to points around the base: the hand follows it
#: to within ~1 cm inside this sphere (its centre on the base axis) and falls behind quickly outside it.
REACH_CENTER = (0.0, 0.0, 0.25)
REACH_RADIUS = 0.83
GRIPPER_OPEN_CTRL = (-1.0, 1.0)  # what Meta-World's reset holds while the hand settles
METAWORLD_RESET_FRAMES = 50

# -- goals --------------------------------------------------------------------------------------------------
GOAL_RADIUS = 0.75  # horizontal distance of every goal from the base axis (m)
GOAL_HEIGHT = 0.25  # height of every goal (m)
BASE_AZIMUTHS_DEG = (75.0, 90.0, 105.0)
TARGET_AZIMUTH_DEG = 120.0


def goal_at(azimuth_deg: float, radius: float = GOAL_RADIUS, height: float = GOAL_HEIGHT) -> tuple[float, float, float]:
    """The point at ``azimuth_deg`` (degrees from +x, counter-clockwise seen from above) about the base axis, at
    ``radius`` from it and ``height`` (coordinates within 1e-12 of zero are zero: 90 degrees gives x = 0.0)."""
    a = math.radians(azimuth_deg)
    x, y = BASE_AXIS_XY[0] + radius * math.cos(a), BASE_AXIS_XY[1] + radius * math.sin(a)
    return (0.0 if abs(x) < 1e-12 else x, 0.0 if abs(y) < 1e-12 else y, float(height))


#: Base goals: 0.75 m from the base axis, 0.25 m high, at azimuths 75, 90 and 105 degrees (90 is straight ahead
#: of the base, through Meta-World's hand start). Equal radius and height make each an exact rotation of the
#: others about the base axis; 15 degrees apart they are 0.196 m apart (four success radii), distinct tasks.
BASE_GOALS: tuple[tuple[float, float, float], ...] = tuple(goal_at(a) for a in BASE_AZIMUTHS_DEG)
#: The default target: the same radius and height at 120 degrees, outside the base goals' azimuth range and so
#: outside their convex hull (0.196 m from the nearest base goal), and an exact rotation of each base goal
#: (by 15, 30, 45 degrees). It lies inside the mocap box (x = -0.375 > -0.5) and the arm's reach.
TARGET_GOAL: tuple[float, float, float] = goal_at(TARGET_AZIMUTH_DEG)


class MetaWorldMissingError(ImportError, UsageError):
    """Meta-World (or MuJoCo) is not installed; the Sawyer task needs the ``metaworld`` extra."""


def _require_metaworld() -> tuple[Any, str]:
    """``(mujoco, path of the reach-v3 model XML)``, importing them now; a clear error if they are missing."""
    try:
        import mujoco
        from metaworld.asset_path_utils import full_V3_path_for
    except ImportError as exc:
        raise MetaWorldMissingError(
            f"the Sawyer reach task needs Meta-World and MuJoCo ({exc}); install them with "
            "pip install 'geoadapt[metaworld]'"
        ) from exc
    return mujoco, full_V3_path_for(MODEL_FILE)


def check_goal(goal: Sequence[float]) -> tuple[float, float, float]:
    """Parse and check a goal ``(x, y, z)`` in metres; raises ``ValueError`` naming the bound it breaks.

    A goal is in the arm's workspace when it lies in Meta-World's mocap box (``MOCAP_LOW``..``MOCAP_HIGH``: the
    hand can be put on it, and the tcp then lies 4.5 cm below it, inside the success radius) and within
    ``REACH_RADIUS`` of ``REACH_CENTER`` (where the hand actually follows its mocap target).
    """
    values = list(goal) if not isinstance(goal, str) else []
    if len(values) != GOAL_DIM:
        raise ValueError(f"a Sawyer goal is three numbers (x, y, z), got {goal!r}")
    try:
        x, y, z = (float(v) for v in values)
    except (TypeError, ValueError):
        raise ValueError(f"a Sawyer goal is three numbers (x, y, z), got {goal!r}") from None
    if not all(math.isfinite(v) for v in (x, y, z)):
        raise ValueError(f"goal coordinates must be finite, got {goal!r}")
    for axis, v, lo, hi in zip("xyz", (x, y, z), MOCAP_LOW, MOCAP_HIGH, strict=True):
        if v < lo:
            raise ValueError(f"goal {axis}={v:g} is below the workspace's lower bound {axis} >= {lo:g} "
                             f"(Meta-World's mocap box)")
        if v > hi:
            raise ValueError(f"goal {axis}={v:g} is above the workspace's upper bound {axis} <= {hi:g} "
                             f"(Meta-World's mocap box)")
    reach = math.dist((x, y, z), REACH_CENTER)
    if reach > REACH_RADIUS:
        raise ValueError(f"goal {(x, y, z)} is {reach:.3f} m from {REACH_CENTER}, beyond the arm's reach bound "
                         f"{REACH_RADIUS} m")
    return (x, y, z)


def sample_hand_start(rng: np.random.Generator, radius: float, dz: float,
                      center: Sequence[float] = HAND_INIT_POS) -> np.ndarray:
    """A hand start: uniform on the horizontal disc of ``radius`` around ``center``, height ``center_z ± dz``."""
    r = radius * math.sqrt(rng.random())
    phi = 2.0 * math.pi * rng.random()
    h = dz * (2.0 * rng.random() - 1.0)
    return np.array([center[0] + r * math.cos(phi), center[1] + r * math.sin(phi), center[2] + h])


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


def observation_space() -> spaces.Box:
    """Meta-World's goal-hidden observation bounds (hand box, gripper in [-1, 1], puck unbounded, goal zero)."""
    low, high = _obs_bounds()
    return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)


def _obs_bounds() -> tuple[np.ndarray, np.ndarray]:
    inf = np.full(14, np.inf)
    low = np.hstack([HAND_SPACE_LOW, -1.0, -inf, HAND_SPACE_LOW, -1.0, -inf, np.zeros(3)])
    high = np.hstack([HAND_SPACE_HIGH, 1.0, inf, HAND_SPACE_HIGH, 1.0, inf, np.zeros(3)])
    return low, high


def _as_actions(actions: Any, n: int) -> np.ndarray:
    """``(n, 4)`` actions, NaN as 0, clipped to [-1, 1], in their own float precision (float32 stays float32, as
    in Meta-World, whose mocap update ``clip(a) * 0.01`` is computed in the action's dtype)."""
    a = np.asarray(actions)
    if a.dtype not in (np.float32, np.float64):
        a = a.astype(np.float64)
    a = np.nan_to_num(a.reshape(n, ACT_DIM), nan=0.0)
    return np.clip(a, -1, 1)


#: The reach model (welds set as Meta-World's reset sets them) and its rest pose, by model path: loading the XML
#: and settling the arm cost ~0.3 s, which every evaluation's new env would otherwise pay again.
_SHARED: dict[str, tuple[Any, np.ndarray]] = {}


class _SawyerSim:
    """``n`` copies of Meta-World's reach-v3 physics: one ``MjModel``, ``n`` ``MjData``, batched observations."""

    def __init__(self, n: int, settle_frames: int | None) -> None:
        mujoco, path = _require_metaworld()
        from scipy.spatial.transform import Rotation  # a Meta-World dependency

        self._mj, self._rotation = mujoco, Rotation
        self.n = int(n)
        self.settle_frames = settle_frames
        cached = _SHARED.get(path)  # the model and the rest pose, once per process (neither changes after)
        if cached is None:
            model = mujoco.MjModel.from_xml_path(path)
            # Meta-World's reset_mocap_welds: the weld that drags the hand after the mocap body.
            for i in range(model.eq_data.shape[0]):
                if model.eq_type[i] == mujoco.mjtEq.mjEQ_WELD:
                    model.eq_data[i] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 5.0]
        else:
            model = cached[0]
        self.model = model
        self.datas = [mujoco.MjData(model) for _ in range(self.n)]
        self._bodies = np.array([model.body(b).id for b in ("hand", "rightclaw", "leftclaw", "obj")])
        self._sites = np.array([model.site(s).id for s in ("rightEndEffector", "leftEndEffector")])
        self._geom = model.geom("objGeom").id
        self._mocap_id = model.body_mocapid[model.body("mocap").id]
        self._obj_qpos = model.jnt_qposadr[model.joint("objjoint").id]
        self._obj_qvel = model.jnt_dofadr[model.joint("objjoint").id]
        self._state_spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self._low, self._high = _obs_bounds()
        self.mocap = np.zeros((self.n, 3))
        self.xpos = np.zeros((self.n, len(self._bodies), 3))
        self.site = np.zeros((self.n, len(self._sites), 3))
        self.xmat = np.zeros((self.n, 9))
        self.prev = np.zeros((self.n, 18))
        if cached is None:
            # Meta-World's reset for the default hand start, once: the rest pose every episode starts from.
            scratch = mujoco.MjData(model)
            self._metaworld_reset(scratch, np.asarray(HAND_INIT_POS, dtype=np.float64))
            template = np.empty(mujoco.mj_stateSize(model, self._state_spec))
            mujoco.mj_getState(model, scratch, template, self._state_spec)
            _SHARED[path] = cached = (model, template)
        self._template = cached[1]

    # -- physics ------------------------------------------------------------------------------------------
    def _hold(self, d: Any, target: np.ndarray, frames: int) -> None:
        """Meta-World's ``_reset_hand`` loop: hold the mocap at ``target`` with the gripper open."""
        mj, m = self._mj, self.model
        for _ in range(frames):
            d.mocap_pos[self._mocap_id] = target
            d.mocap_quat[self._mocap_id] = (1.0, 0.0, 1.0, 0.0)
            d.ctrl[:] = GRIPPER_OPEN_CTRL
            mj.mj_step(m, d, nstep=FRAME_SKIP)

    def _place_puck(self, d: Any) -> None:
        """Meta-World's ``_set_obj_xyz(obj_init_pos)`` then ``mj_forward``."""
        qa, va = self._obj_qpos, self._obj_qvel
        d.qpos[qa:qa + 3] = OBJ_INIT_POS
        d.qvel[va:va + 6] = 0.0
        self._mj.mj_forward(self.model, d)

    def _metaworld_reset(self, d: Any, start: np.ndarray) -> None:
        """Meta-World's reset from the model's initial state (``mj_resetData``, 50 hand steps, puck)."""
        self._mj.mj_resetData(self.model, d)
        self._hold(d, start, METAWORLD_RESET_FRAMES)
        self._place_puck(d)

    def reset_row(self, i: int, start: np.ndarray) -> None:
        """Put sub-env ``i`` at rest with its hand at (about) ``start``; its observation is ready to read."""
        d = self.datas[i]
        if self.settle_frames is None:
            self._metaworld_reset(d, start)
        else:
            self._mj.mj_setState(self.model, d, self._template, self._state_spec)
            self._hold(d, start, self.settle_frames)
            self._place_puck(d)
        self.mocap[i] = d.mocap_pos[self._mocap_id]
        self._read_row(i)

    def step(self, a: np.ndarray, active: np.ndarray | None = None) -> None:
        """One env step of every sub-env (``active``: of those rows alone) for clipped actions ``a`` (n, 4);
        Meta-World's arithmetic and order."""
        mj, m = self._mj, self.model
        moved = np.clip(self.mocap + a[:, :3] * ACTION_SCALE, MOCAP_LOW, MOCAP_HIGH)
        self.mocap = moved if active is None else np.where(active[:, None], moved, self.mocap)
        grip = a[:, 3].astype(np.float64)
        mocap_id = self._mocap_id
        bodies, sites, geom = self._bodies, self._sites, self._geom
        xpos, site, xmat = self.xpos, self.site, self.xmat
        for i in range(self.n) if active is None else np.flatnonzero(active):
            d = self.datas[i]
            d.mocap_pos[mocap_id] = self.mocap[i]
            g = grip[i]
            d.ctrl[0] = g
            d.ctrl[1] = -g
            mj.mj_step(m, d, nstep=FRAME_SKIP)
            mj.mj_forward(m, d)
            xpos[i] = d.xpos[bodies]
            site[i] = d.site_xpos[sites]
            xmat[i] = d.geom_xmat[geom]

    def _read_row(self, i: int) -> None:
        d = self.datas[i]
        self.xpos[i] = d.xpos[self._bodies]
        self.site[i] = d.site_xpos[self._sites]
        self.xmat[i] = d.geom_xmat[self._geom]

    # -- what the env reads -------------------------------------------------------------------------------
    def tcp(self) -> np.ndarray:
        """``(n, 3)``: the tool centre point, midway between the finger sites (Meta-World's ``tcp_center``)."""
        return (self.site[:, 0] + self.site[:, 1]) / 2.0

    def current(self, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Meta-World's 18 numbers of this step (``_get_curr_obs_combined_no_goal``) for ``rows``, float64."""
        xpos = self.xpos[rows]
        out = np.zeros((len(xpos), 18))
        out[:, 0:3] = xpos[:, 0]
        out[:, 3] = np.clip(np.linalg.norm(xpos[:, 1] - xpos[:, 2], axis=1) / 0.1, 0.0, 1.0)
        out[:, 4:7] = xpos[:, 3]
        out[:, 7:11] = self._rotation.from_matrix(self.xmat[rows].reshape(-1, 3, 3)).as_quat()
        return out

    def observe(self, clip: bool) -> np.ndarray:
        """The 39-number observation of every sub-env (previous-step copy from ``prev``), and ``prev`` moves on.
        Meta-World clips step observations to its observation bounds, not reset observations."""
        cur = self.current()
        obs = np.zeros((self.n, OBS_DIM))
        obs[:, :18] = cur
        obs[:, 18:36] = self.prev
        self.prev = cur
        if clip:
            np.clip(obs, self._low, self._high, out=obs)
        return obs

    def get_state(self, i: int) -> np.ndarray:
        """Sub-env ``i``'s full integration state (``mj_getState``, ``mjSTATE_INTEGRATION``)."""
        state = np.empty(self._mj.mj_stateSize(self.model, self._state_spec))
        self._mj.mj_getState(self.model, self.datas[i], state, self._state_spec)
        return state


def _parse_goals(goals: Sequence[Sequence[float]], n: int) -> np.ndarray:
    parsed = np.array([check_goal(g) for g in goals], dtype=np.float64).reshape(-1, GOAL_DIM)
    if len(parsed) == 1:
        parsed = np.repeat(parsed, n, axis=0)
    if parsed.shape != (n, GOAL_DIM):
        raise ValueError(f"goals must hold 1 or num_envs={n} goals, got {len(parsed)}")
    return parsed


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
        self.render_mode = None
        self.set_goals(goals if goals is not None else [goal if goal is not None else BASE_GOALS[0]])
        self._check_starts()

        self.single_action_space = spaces.Box(-1.0, 1.0, (ACT_DIM,), dtype=np.float32)
        self.single_observation_space = observation_space()
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

        self._sim = _SawyerSim(self.num_envs, self.settle_frames)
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
        self.goals = _parse_goals(goals, self.num_envs)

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
        sim.step(_as_actions(actions, self.num_envs), ~held if held.any() else None)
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


def sawyer_expert_action(obs: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Meta-World's scripted ``SawyerReachV3Policy`` given the true goal, batched: actions ``(n, 4)`` float32
    for observations ``(n, 39)`` and goals ``(n, 3)`` (or one goal ``(3,)``).

    The policy reads the goal from obs[36:39], which the goal-hidden observation leaves zero; this is its
    action with the goal written there: ``5 * (goal - hand)`` for the hand and 0 for the gripper, clipped to
    the action box (the env clips too, so the executed motion is the same).
    """
    obs = np.atleast_2d(np.asarray(obs))
    goals = np.broadcast_to(np.asarray(goals, dtype=np.float64), (len(obs), GOAL_DIM))
    action = np.zeros((len(obs), ACT_DIM), dtype=np.float32)
    action[:, :3] = EXPERT_GAIN * (goals - obs[:, 0:3])
    return np.clip(action, -1.0, 1.0)


if SAWYER_ENV_ID not in registry:
    register(
        id=SAWYER_ENV_ID,
        entry_point="geoadapt.envs.sawyer:SawyerReachEnv",
        vector_entry_point="geoadapt.envs.sawyer:SawyerReachVectorEnv",
    )

"""The Sawyer reach env's physics: Meta-World's reach-v3 arm model, its constants and observation layout, and
:class:`SawyerSim`, ``n`` copies of the physics stepped lean and batched (the gym envs are
:mod:`geoadapt.envs.sawyer`; the goals and the workspace :mod:`geoadapt.envs.sawyer_workspace`).

## Lean stepping
Meta-World's own ``step`` spends most of its time in Python (about 2,900 steps/s on one core). Here every
sub-env is one ``MjData`` of a shared ``MjModel`` and a step does only what changes the physics or the
observation, in Meta-World's order and arithmetic: the mocap target moves by ``clip(a[:3]) * 0.01`` within
the mocap box, the gripper gets ``ctrl = (a[3], -a[3])``, ``mj_step`` runs ``frame_skip = 5`` times, then
``mj_forward`` (Meta-World calls it after each step; it also sets the solver's warm start, so leaving it out
would change later steps in the last bits, and the puck's contact with the table amplifies that). The
observation is then built from ``xpos``/``site_xpos``/``geom_xmat`` for all sub-envs at once. The result equals
Meta-World's own env for the same state and actions (``tests/test_sawyer_env.py`` checks it step by step).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from geoadapt.errors import UsageError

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



def observation_space() -> spaces.Box:
    """Meta-World's goal-hidden observation bounds (hand box, gripper in [-1, 1], puck unbounded, goal zero)."""
    low, high = _obs_bounds()
    return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)


def _obs_bounds() -> tuple[np.ndarray, np.ndarray]:
    inf = np.full(14, np.inf)
    low = np.hstack([HAND_SPACE_LOW, -1.0, -inf, HAND_SPACE_LOW, -1.0, -inf, np.zeros(3)])
    high = np.hstack([HAND_SPACE_HIGH, 1.0, inf, HAND_SPACE_HIGH, 1.0, inf, np.zeros(3)])
    return low, high


def as_actions(actions: Any, n: int) -> np.ndarray:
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


class SawyerSim:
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


"""The Sawyer reach env: Gymnasium conventions, equivalence with Meta-World's own env, episode rules, the
expert, the workspace check, the lazy import, and the shipped base policies."""

from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np
import pytest

pytest.importorskip("metaworld")

import mujoco  # noqa: E402  (after the skip: an optional extra)

from geoadapt.envs.sawyer import (  # noqa: E402
    ACT_DIM,
    BASE_GOALS,
    MAX_EPISODE_STEPS,
    OBS_DIM,
    SAWYER_ENV_ID,
    SUCCESS_RADIUS,
    TARGET_GOAL,
    SawyerReachEnv,
    SawyerReachVectorEnv,
    check_goal,
    goal_at,
    sawyer_expert_action,
)
from geoadapt.envs.sawyer_sim import OBJ_INIT_POS  # noqa: E402


def _metaworld_env():
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_HIDDEN

    return ALL_V3_ENVIRONMENTS_GOAL_HIDDEN["reach-v3-goal-hidden"](seed=0)


def _actions(rng: np.random.Generator, obs: np.ndarray, goal) -> np.ndarray:
    """Noisy expert actions (float32, as a policy gives): the arm travels, the gripper moves."""
    a = rng.uniform(-1.0, 1.0, (len(obs), ACT_DIM)).astype(np.float32)
    a[:, :3] = 0.5 * a[:, :3] + sawyer_expert_action(obs, goal)[:, :3]
    return a


# -- conventions ------------------------------------------------------------------------------------------------
@pytest.mark.smoke
def test_spaces_shapes_and_reset_observation() -> None:
    env = SawyerReachVectorEnv(num_envs=3, goal=TARGET_GOAL)
    obs, info = env.reset(seed=0)
    assert env.single_observation_space.shape == (OBS_DIM,) and env.single_action_space.shape == (ACT_DIM,)
    assert obs.shape == (3, OBS_DIM) and obs.dtype == np.float32
    assert (env.single_action_space.low == -1).all() and (env.single_action_space.high == 1).all()
    np.testing.assert_array_equal(obs[:, 18:36], obs[:, :18])  # previous-step copy at reset
    assert (obs[:, 36:39] == 0).all()  # goal hidden
    np.testing.assert_allclose(obs[:, 4:7], np.tile(OBJ_INIT_POS, (3, 1)), atol=1e-3)
    assert info["is_success"].shape == (3,) and info["distance"].shape == (3,)
    assert (info["distance"] > SUCCESS_RADIUS).all()
    obs2, reward, terminated, truncated, info = env.step(np.zeros((3, ACT_DIM), np.float32))
    assert obs2.shape == (3, OBS_DIM) and reward.shape == terminated.shape == truncated.shape == (3,)
    np.testing.assert_array_equal(obs2[:, 18:36], obs[:, :18])  # previous step's first 18 numbers
    assert env.observation_space.contains(obs2)


@pytest.mark.smoke
def test_hand_start_is_spread_within_the_start_region() -> None:
    env = SawyerReachVectorEnv(num_envs=40, goal=BASE_GOALS[1])
    obs, _ = env.reset(seed=5)
    hand = obs[:, :3].astype(np.float64)
    horizontal = np.hypot(hand[:, 0] - 0.0, hand[:, 1] - 0.6)
    assert horizontal.max() < env.hand_init_radius + 0.01 and np.ptp(hand[:, 0]) > 0.05
    assert np.abs(hand[:, 2] - 0.2).max() < env.hand_init_dz + 0.01


@pytest.mark.smoke
def test_seeding_sub_env_i_is_a_single_env_seeded_s_plus_i() -> None:
    goal = BASE_GOALS[2]
    vec = SawyerReachVectorEnv(num_envs=3, goal=goal)
    obs, _ = vec.reset(seed=11)
    again = SawyerReachVectorEnv(num_envs=3, goal=goal)
    np.testing.assert_array_equal(again.reset(seed=11)[0], obs)
    single = SawyerReachEnv(goal=goal)
    o1, _ = single.reset(seed=13)
    np.testing.assert_array_equal(o1, obs[2])
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = _actions(rng, obs, goal)
        obs, r, te, tr, _ = vec.step(a)
        o1, r1, te1, tr1, _ = single.step(a[2])
        np.testing.assert_array_equal(o1, obs[2])
        assert r1 == r[2] and te1 == te[2] and tr1 == tr[2]
    assert isinstance(vec.reset(seed=[4, 5, 6])[0], np.ndarray)
    with pytest.raises(ValueError, match="expected 3 seeds"):
        vec.reset(seed=[1, 2])


@pytest.mark.smoke
def test_autoreset_same_step_with_final_obs_and_time_limit() -> None:
    env = SawyerReachVectorEnv(num_envs=2, goal=BASE_GOALS[0], max_episode_steps=4)
    obs, _ = env.reset(seed=0)
    start = obs.copy()
    for _ in range(4):
        prev = obs
        obs, reward, terminated, truncated, info = env.step(np.zeros((2, ACT_DIM), np.float32))
    assert truncated.all() and not terminated.any() and not info["is_success"].any()
    assert info["_final_obs"].all()
    np.testing.assert_array_equal(info["final_obs"][:, 18:36], prev[:, :18])  # the episode's last observation
    np.testing.assert_array_equal(obs[:, 18:36], obs[:, :18])  # already the next episode's first
    assert not np.array_equal(obs, start)  # a new start drawn from the generator
    obs, _, _, truncated, info = env.step(np.zeros((2, ACT_DIM), np.float32))
    assert not truncated.any() and "final_obs" not in info


@pytest.mark.smoke
def test_gymnasium_registration_builds_both_envs() -> None:
    import gymnasium as gym

    vec = gym.make_vec(SAWYER_ENV_ID, num_envs=2, goal=TARGET_GOAL)
    assert isinstance(vec, SawyerReachVectorEnv) and vec.max_episode_steps == MAX_EPISODE_STEPS
    single = gym.make(SAWYER_ENV_ID, goal=TARGET_GOAL, disable_env_checker=True)
    obs, _ = single.reset(seed=0)
    assert obs.shape == (OBS_DIM,)
    single.close()


# -- equivalence with Meta-World's own env ------------------------------------------------------------------
def _compare_with_metaworld(settle_frames: int | None, steps: int) -> None:
    goal = np.asarray(TARGET_GOAL)
    env = SawyerReachVectorEnv(num_envs=1, goal=goal, settle_frames=settle_frames)
    obs, _ = env.reset(seed=3)
    mw = _metaworld_env()
    mw._last_rand_vec = np.r_[OBJ_INIT_POS, goal]  # Meta-World's frozen task vector: puck position, goal
    mw.hand_init_pos = env._sim.mocap[0].copy()  # the start drawn for this episode
    mw_obs, _ = mw.reset()
    if settle_frames is not None:  # the lean reset differs from Meta-World's (shorter): start from its state
        mujoco.mj_setState(mw.model, mw.data, env._sim.get_state(0), mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_kinematics(mw.model, mw.data)
        mw._prev_obs = mw._get_curr_obs_combined_no_goal()
        mw_obs = np.hstack([mw._prev_obs, mw._prev_obs, np.zeros(3)])
    np.testing.assert_allclose(obs[0], mw_obs, rtol=0, atol=1e-7)
    rng = np.random.default_rng(1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for t in range(steps):
            a = _actions(rng, obs, goal)
            mw_obs, _, _, _, mw_info = mw.step(a[0])
            obs, _, terminated, _, info = env.step(a)
            last = info["final_obs"][0] if "final_obs" in info else obs[0]
            np.testing.assert_allclose(last, mw_obs, rtol=0, atol=1e-7, err_msg=f"step {t + 1}")
            np.testing.assert_allclose(info["distance"][0], mw_info["obj_to_target"], rtol=0, atol=1e-12)
            assert bool(info["is_success"][0]) == bool(mw_info["success"])
            if terminated[0]:  # the lean env has already reset the arm for its next episode
                break
            np.testing.assert_array_equal(env._sim.get_state(0), _mw_state(mw))  # bit for bit
    assert terminated[0], "the noisy expert should reach the goal within the test's steps"
    mw.close()


def _mw_state(mw) -> np.ndarray:
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(mw.model, spec))
    mujoco.mj_getState(mw.model, mw.data, state, spec)
    return state


@pytest.mark.exact
def test_lean_step_matches_metaworld_from_the_lean_start() -> None:
    """Same state, same (float32) actions: observations equal to float32 rounding, the physics state (qpos,
    qvel, mocap, solver warm start, ...) equal bit for bit, distance and success equal to Meta-World's
    reach_dist and success, step by step until success."""
    _compare_with_metaworld(settle_frames=10, steps=MAX_EPISODE_STEPS)


@pytest.mark.exact
def test_metaworld_reset_mode_matches_metaworld_reset_and_steps() -> None:
    """``settle_frames=None`` repeats Meta-World's reset exactly: the same first observation for the same hand
    start, then the same steps."""
    _compare_with_metaworld(settle_frames=None, steps=MAX_EPISODE_STEPS)


# -- episode rules -------------------------------------------------------------------------------------------------
@pytest.mark.smoke
def test_episode_terminates_on_success() -> None:
    goal = TARGET_GOAL
    env = SawyerReachVectorEnv(num_envs=4, goal=goal)
    obs, _ = env.reset(seed=0)
    ended = np.zeros(4, bool)
    for _ in range(MAX_EPISODE_STEPS):
        obs, reward, terminated, truncated, info = env.step(sawyer_expert_action(obs, goal))
        assert not truncated.any()
        assert (info["is_success"] == terminated).all()
        assert (info["distance"][terminated] <= SUCCESS_RADIUS).all()
        assert (info["distance"][~terminated & ~ended] > SUCCESS_RADIUS).all()
        assert (reward[terminated & ~ended] > 0.9).all()  # the success bonus (1.0 after scaling) is paid
        ended |= terminated
        if ended.all():
            break
    assert ended.all()


@pytest.mark.smoke
def test_set_goals_per_env_and_validation() -> None:
    env = SawyerReachVectorEnv(num_envs=2, goals=[BASE_GOALS[0], BASE_GOALS[2]])
    np.testing.assert_allclose(env.goals, [BASE_GOALS[0], BASE_GOALS[2]])
    env.set_goals([TARGET_GOAL])
    np.testing.assert_allclose(env.goals, [TARGET_GOAL, TARGET_GOAL])
    with pytest.raises(ValueError, match="num_envs=2"):
        env.set_goals([BASE_GOALS[0]] * 3)
    with pytest.raises(ValueError, match="either"):
        SawyerReachVectorEnv(num_envs=2, goal=BASE_GOALS[0], goals=[BASE_GOALS[1]])
    with pytest.raises(ValueError, match="upper bound x"):
        SawyerReachVectorEnv(num_envs=1, goal=(0.7, 0.6, 0.2))


# -- the expert ----------------------------------------------------------------------------------------------------
@pytest.mark.exact
def test_expert_is_metaworlds_policy_with_the_goal_written_in() -> None:
    from metaworld.policies import SawyerReachV3Policy

    env = SawyerReachVectorEnv(num_envs=5, goal=TARGET_GOAL)
    obs, _ = env.reset(seed=2)
    goals = np.array([TARGET_GOAL, *BASE_GOALS, goal_at(100.0, 0.6, 0.1)])
    batched = sawyer_expert_action(obs, goals)
    assert batched.shape == (5, ACT_DIM) and batched.dtype == np.float32
    policy = SawyerReachV3Policy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its "constants may be too high" warning
        for i in range(5):
            o = obs[i].astype(np.float64)
            o[36:39] = goals[i]
            np.testing.assert_allclose(batched[i], np.clip(policy.get_action(o), -1, 1), rtol=0, atol=1e-6)


@pytest.mark.smoke
@pytest.mark.parametrize("goal", [*BASE_GOALS, TARGET_GOAL], ids=["base75", "base90", "base105", "target120"])
def test_expert_reaches_every_goal_from_every_start(goal) -> None:
    from geoadapt.evaluation import evaluate

    class Expert:
        def act(self, obs):
            import torch

            return torch.as_tensor(sawyer_expert_action(obs.numpy(), goal))

    scores = evaluate(Expert(), goal, episodes=40, seed=10_000, task="sawyer_reach")
    assert scores["eval/success_rate"] == 1.0
    assert scores["eval/mean_episode_length"] < 70


# -- goals and the workspace ---------------------------------------------------------------------------------------
@pytest.mark.exact
def test_goals_are_rotations_about_the_base_axis() -> None:
    radii = [np.hypot(g[0], g[1]) for g in (*BASE_GOALS, TARGET_GOAL)]
    np.testing.assert_allclose(radii, 0.75)
    assert len({g[2] for g in (*BASE_GOALS, TARGET_GOAL)}) == 1
    azimuths = [np.degrees(np.arctan2(g[1], g[0])) for g in (*BASE_GOALS, TARGET_GOAL)]
    np.testing.assert_allclose(azimuths, [75.0, 90.0, 105.0, 120.0])
    for g in (*BASE_GOALS, TARGET_GOAL):
        assert check_goal(g) == tuple(g)
    # the base axis is the world z axis: joint right_j0 is anchored at x = y = 0 with axis z
    env = SawyerReachVectorEnv(num_envs=1)
    m, d = env._sim.model, env._sim.datas[0]
    mujoco.mj_kinematics(m, d)
    j0 = m.joint("right_j0").id
    np.testing.assert_allclose(d.xanchor[j0][:2], 0.0, atol=1e-12)
    np.testing.assert_allclose(d.xaxis[j0], [0.0, 0.0, 1.0], atol=1e-12)


@pytest.mark.exact
@pytest.mark.parametrize(
    "goal, message",
    [
        ((0.6, 0.7, 0.2), "goal x=0.6 is above the workspace's upper bound x <= 0.5"),
        ((-0.6, 0.7, 0.2), "goal x=-0.6 is below the workspace's lower bound x >= -0.5"),
        ((0.0, 0.3, 0.2), "goal y=0.3 is below the workspace's lower bound y >= 0.4"),
        ((0.0, 0.7, 0.0), "goal z=0 is below the workspace's lower bound z >= 0.05"),
        ((0.0, 0.7, 0.6), "goal z=0.6 is above the workspace's upper bound z <= 0.5"),
        ((0.45, 0.95, 0.25), "beyond the arm's reach bound 0.83 m"),
        ((0.0, 0.7), "three numbers"),
        ((0.0, 0.7, float("nan")), "finite"),
        ("0,0.7,0.2", "three numbers"),
    ],
)
def test_check_goal_refuses_goals_outside_the_workspace(goal, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        check_goal(goal)


# -- the optional extra ----------------------------------------------------------------------------------------
@pytest.mark.smoke
def test_importing_the_module_does_not_import_metaworld_or_mujoco() -> None:
    code = ("import sys; import geoadapt.envs.sawyer as s; "
            "assert 'metaworld' not in sys.modules and 'mujoco' not in sys.modules, sorted(sys.modules); "
            "s.SawyerReachVectorEnv(num_envs=1); assert 'mujoco' in sys.modules; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "ok"


@pytest.mark.smoke
def test_a_missing_metaworld_is_a_clear_import_error() -> None:
    code = ("import sys; sys.modules['metaworld'] = None; "
            "from geoadapt.envs.sawyer import SawyerReachVectorEnv, MetaWorldMissingError\n"
            "try:\n    SawyerReachVectorEnv(num_envs=1)\n"
            "except ImportError as e:\n    assert isinstance(e, MetaWorldMissingError); print(e)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "pip install 'geoadapt[metaworld]'" in out.stdout


# -- base policies ----------------------------------------------------------------------------------------------
@pytest.mark.smoke
def test_shipped_store_loads_and_each_policy_reaches_its_goal_not_the_target() -> None:
    from geoadapt.evaluation import PolicyActor, evaluate
    from geoadapt.policies.store import load_store
    from geoadapt.tasks import get_task

    bases = load_store(get_task("sawyer_reach").store_path())
    assert [b.name for b in bases] == ["az75", "az90", "az105"]
    assert [b.goal for b in bases] == list(BASE_GOALS)
    for base in bases:
        assert base.manifest["env"]["id"] == SAWYER_ENV_ID and base.manifest["success_rate"] >= 0.95
        assert base.policy.config.obs_dim == OBS_DIM and base.policy.config.act_dim == ACT_DIM
        scores = evaluate(PolicyActor(base.policy), base.goal, episodes=50, seed=123, task="sawyer_reach")
        assert scores["eval/success_rate"] >= 0.95
    # the target is off-distribution: no base reaches it as it is
    scores = evaluate(PolicyActor(bases[2].policy), TARGET_GOAL, episodes=20, seed=123, task="sawyer_reach")
    assert scores["eval/success_rate"] == 0.0


@pytest.mark.learning
def test_ppo_learns_to_reach_a_goal_in_thirty_thousand_steps() -> None:
    from geoadapt.rl.base_policies import train_base_policy

    entry = train_base_policy(BASE_GOALS[1], seed=0, steps=30_720, task="sawyer_reach", eval_episodes=100)
    assert entry.env_steps == 30_720 and entry.name == "az90"
    assert entry.success_rate >= 0.9


# -- the task in a trial -------------------------------------------------------------------------------------------
@pytest.mark.smoke
@pytest.mark.parametrize("target_class,optimiser", [
    (c, o) for c in ("obs_align", "action_align", "action_realign", "residual", "obs_action_align", "soft_switch",
                     "hard_switch", "scratch") for o in ("cem", "sgd", "bc", "awr", "ppo")])
def test_every_pair_runs_on_the_arm_or_is_refused_with_its_reason(target_class, optimiser) -> None:
    """Every class x optimiser on the shipped arm store, tiny budgets: it runs (scores of the arm's evaluation), or
    is refused by the trial's validation with its reason, as on CarGoal."""
    from geoadapt.trial import TrialConfig, pair_reason, run_trial

    cfg = {"task": "sawyer_reach", "target_class": target_class, "optimiser": optimiser,
           "demo_timesteps": 0 if optimiser == "ppo" else 96, "iterations": 2, "env_steps": 256, "eval_episodes": 3,
           "optim": {"cem": {"population": 8, "minibatch": 32},
                     "awr": {"num_envs": 4, "num_steps": 16, "policy_steps": 2, "value_steps": 2},
                     "ppo": {"num_envs": 4, "num_steps": 16, "epochs": 1}}.get(optimiser, {})}
    reason = pair_reason(target_class, optimiser)
    if reason is not None:
        with pytest.raises(ValueError, match="does not apply"):
            TrialConfig.model_validate(cfg)
        return
    result = run_trial(cfg)
    m = result.metrics
    assert 0.0 <= m["eval/success_rate"] <= 1.0 and m["eval/episodes"] == 3
    assert m["data/demo_timesteps"] == (0 if optimiser == "ppo" else 96)
    assert (m["data/env_steps"] > 0) == (optimiser in ("awr", "ppo"))
    if target_class == "obs_align" and optimiser != "ppo":  # the arm's prior: translations only (world-frame actions)
        assert all(p["theta_deg"] == 0.0 and "shift_z" in p for p in result.info["member_priors"].values())
    if target_class == "obs_action_align" and optimiser != "ppo":  # composed: rotations too, the actions turned back
        assert any(p["theta_deg"] != 0.0 for p in result.info["member_priors"].values())


@pytest.mark.smoke
def test_an_evaluation_holding_ended_arms_scores_exactly_what_stepping_them_on_scores() -> None:
    """``first_episodes`` holds each arm where its scored episode ended (``hold_ended``); the scores are those of
    an env that steps them on into their next episodes, and a stream used again after it continues correctly."""
    import torch

    from geoadapt.evaluation import PolicyActor, evaluate
    from geoadapt.policies.store import load_store
    from geoadapt.rollout import Rollout
    from geoadapt.tasks import get_task

    class NoHold:
        """The same env without hold_ended (as every env without independent sub-envs)."""

        def __init__(self, env):
            self.env = env

        def __getattr__(self, name):
            if name == "hold_ended":
                raise AttributeError(name)
            return getattr(self.env, name)

    task = get_task("sawyer_reach")
    base = load_store(task.store_path())[1]
    actor = PolicyActor(base.policy)
    original = task.make_vec
    for goal in (base.goal, TARGET_GOAL):
        held = evaluate(actor, goal, episodes=12, seed=5, task=task, max_episode_steps=40)
        task.make_vec = lambda *a, **k: NoHold(original(*a, **k))
        try:
            stepped = evaluate(actor, goal, episodes=12, seed=5, task=task, max_episode_steps=40)
        finally:
            del task.make_vec
        assert held == stepped
    rollout = Rollout(task.make_vec(4, goal=base.goal), seed=3)
    with torch.no_grad():
        first = rollout.first_episodes(lambda obs: actor.act(torch.as_tensor(obs)).numpy())
        assert len(first.episodes.env_index) == 4 and first.episodes.success.all()
        after = rollout.collect(lambda obs: actor.act(torch.as_tensor(obs)).numpy(), 30)
    assert after.episodes.success.all() and len(after.episodes.env_index) >= 4  # every arm was reset and reached again
    assert np.all(after.rewards[0] != 0.0)  # no arm still held


@pytest.mark.smoke
def test_the_arm_without_its_extra_and_a_goal_outside_its_workspace_are_one_line_and_exit_2(tmp_path) -> None:
    """Without metaworld (blocked in a subprocess), a command and a spec naming sawyer_reach say which extra to
    install; a goal outside the arm's workspace is refused naming the bound; nothing is written."""
    spec = tmp_path / "arm.yaml"
    spec.write_text("name: arm\ntask: sawyer_reach\nfixed: {target_class: obs_align, optimiser: cem}\n")
    out = tmp_path / "d.npz"
    code = ("import sys; sys.modules['metaworld'] = None; sys.modules['mujoco'] = None\n"
            "from geoadapt.cli import main\n"
            f"print(main(['evaluate', '--task', 'sawyer_reach', '--episodes', '2']))\n"
            f"print(main(['sweep', 'run', {str(spec)!r}, '--dry-run']))\n"
            f"print(main(['demos', '--task', 'sawyer_reach', '--goal', '0,0.7,0.2', '--timesteps', '5', "
            f"'--out', {str(out)!r}]))\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.stdout.split() == ["2", "2", "2"], run.stderr
    errors = run.stderr.strip().splitlines()
    assert len(errors) == 3 and all("pip install 'geoadapt[metaworld]'" in e for e in errors), errors
    assert "Traceback" not in run.stderr and not out.exists()

    for argv in (["adapt", "--task", "sawyer_reach", "--goal", "0.9,0.7,0.2", "--target-class", "obs_align",
                  "--optimiser", "cem"],
                 ["demos", "--task", "sawyer_reach", "--goal", "0,0.7,0.9", "--timesteps", "5", "--out", str(out)],
                 ["evaluate", "--task", "sawyer_reach", "--goal", "0,0.7"]):
        run = subprocess.run([sys.executable, "-m", "geoadapt.cli", *argv], capture_output=True, text=True,
                             timeout=120)
        assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1, run.stderr
        assert "goal" in run.stderr and "Traceback" not in run.stderr
    assert not out.exists()


@pytest.mark.exact
def test_an_inverted_axis_executes_the_mirrored_command_and_the_expert_compensates_it() -> None:
    """``y_gain=-1``, ``gripper_gain=-1``: stepping the command a is stepping the nominal arm with a's y and gripper
    negated, to the last bit; the expert's command under those gains is the nominal expert's, negated there."""
    flip = np.array([1.0, -1.0, 1.0, -1.0], dtype=np.float32)
    inverted = SawyerReachVectorEnv(num_envs=3, goal=BASE_GOALS[1], y_gain=-1.0, gripper_gain=-1.0)
    nominal = SawyerReachVectorEnv(num_envs=3, goal=BASE_GOALS[1])
    obs, _ = inverted.reset(seed=5)
    np.testing.assert_array_equal(nominal.reset(seed=5)[0], obs)
    rng = np.random.default_rng(1)
    for _ in range(10):
        a = rng.uniform(-1.5, 1.5, (3, ACT_DIM)).astype(np.float32)
        obs, *_ = inverted.step(a)
        np.testing.assert_array_equal(nominal.step(np.clip(a, -1, 1) * flip)[0], obs)
    expert = sawyer_expert_action(obs, BASE_GOALS[1])
    np.testing.assert_array_equal(sawyer_expert_action(obs, BASE_GOALS[1], gains=(1.0, -1.0, 1.0, -1.0)),
                                  expert * flip)
    halved = sawyer_expert_action(obs, BASE_GOALS[1], gains=(2.0, 1.0, 0.0, 1.0))
    np.testing.assert_allclose(halved[:, 0], expert[:, 0] / 2)
    assert not halved[:, 2].any()  # an axis of gain 0: nothing to command


@pytest.mark.exact
def test_the_arms_actuator_parameters_are_the_tasks_and_change_its_expert() -> None:
    from geoadapt.tasks import get_task

    task = get_task("sawyer_reach")
    assert task.env_kwargs({"y_gain": -1}) == {"y_gain": -1.0}
    with pytest.raises(ValueError, match="unknown parameter 'yaw_gain'"):
        task.env_kwargs({"yaw_gain": -1})
    assert task.expert_id({"x_gain": -1.0}) != task.expert_id({})
    assert task.env_defaults() == {"x_gain": 1.0, "y_gain": 1.0, "z_gain": 1.0, "gripper_gain": 1.0}
    assert task.geometry.action_flips == (0, 1, 2, 3)


@pytest.mark.learning
def test_action_alignment_mends_an_inverted_axis_on_a_base_goal(tmp_path) -> None:
    from geoadapt.trial import run_trial

    result = run_trial({"task": "sawyer_reach", "target_class": "action_align", "optimiser": "sgd",
                        "goal": BASE_GOALS[1], "demo_timesteps": 500, "seed": 1, "eval_episodes": 50,
                        "env": {"y_gain": -1.0}}, cache_dir=tmp_path)
    own = result.info["chosen_base"]
    assert own == "az90" and result.info["member_kept"][own] == "prior"
    assert result.info["member_priors"][own]["sign_1"] == -1.0 and result.metrics["eval/success_rate"] >= 0.9

"""The one rollout primitive: what a segment holds, episodes across calls, first-episode mode, the switch rate,
and rollout sources: a remote source (through a pickling transport, and through the sweep's Ray rollout workers)
gives AWR, PPO and a whole trial the same numbers as the local default."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch

from geoadapt.adapters import build_adapter
from geoadapt.demos import generate_demos
from geoadapt.envs import ENV_ID
from geoadapt.evaluation import evaluate
from geoadapt.expert import expert_action
from geoadapt.losses import default_objective, demo_batch
from geoadapt.optim import OPTIMISERS
from geoadapt.optim.base import Budget, FitContext
from geoadapt.policies.store import load_store
from geoadapt.rl.base_policies import seeded_policy
from geoadapt.rl.ppo import train_ppo
from geoadapt.rl.ppo_config import PPOConfig
from geoadapt.rl.ppo_rollout import PolicySampler
from geoadapt.rollout import LocalRollouts, RemoteRollouts, Rollout, StreamServer
from geoadapt.trial import run_trial

GOAL = (21.2, 21.2)


class _Constant:
    """Full gas, straight ahead."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.tile(np.array([0.0, 1.0, 0.0], np.float32), (len(obs), 1))


class _Recording(_Constant):
    """Records its reset masks and reports a fake ``last_choice`` that changes base every second step."""

    def __init__(self) -> None:
        self.resets: list[np.ndarray] = []
        self.last_choice: np.ndarray | None = None
        self.t = 0

    def reset(self, mask: np.ndarray) -> None:
        self.resets.append(mask.copy())

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        self.last_choice = np.full(len(obs), self.t // 2 % 2)
        self.t += 1
        return torch.as_tensor(self(obs.numpy()))


@pytest.mark.exact
def test_segment_holds_the_steps_and_episodes_continue_across_calls() -> None:
    env = gym.make_vec(ENV_ID, num_envs=3, goal=GOAL, max_episode_steps=5)
    rollout = Rollout(env, seed=2)
    first, second = rollout.collect(_Constant(), 3), rollout.collect(_Constant(), 4)
    assert first.obs.shape == (3, 3, 8) and first.actions.shape == (3, 3, 3) and first.rewards.shape == (3, 3)
    np.testing.assert_array_equal(second.obs[0], first.last_obs)  # the stream carries on
    np.testing.assert_array_equal(first.obs[1:], first.next_obs[:-1])  # no episode ends in the first 3 steps
    assert len(first.episodes) == 0 and second.truncated[1].all() and not second.truncated[[0, 2, 3]].any()
    # Each car's episode spans both calls: 3 + 2 steps, its return the sum of those rewards.
    rewards = np.concatenate([first.rewards, second.rewards[:2]])
    np.testing.assert_array_equal(second.episodes.env_index, [0, 1, 2])
    np.testing.assert_array_equal(second.episodes.lengths, [5, 5, 5])
    np.testing.assert_allclose(second.episodes.returns, rewards.sum(axis=0), rtol=1e-12)
    assert not np.array_equal(second.next_obs[1], second.obs[2])  # the final observation, not the reset one
    np.testing.assert_array_equal(second.cut, second.truncated & ~second.terminated)
    rollout.close()


@pytest.mark.exact
def test_first_episodes_scores_one_episode_per_car_and_resets_the_actor_at_its_end() -> None:
    env = gym.make_vec(ENV_ID, num_envs=3, goal=GOAL, max_episode_steps=4)
    actor = _Recording()
    segment = Rollout(env, seed=0).first_episodes(actor)
    assert len(segment) == 4 and len(segment.episodes) == 3
    np.testing.assert_array_equal(segment.episodes.lengths, [4, 4, 4])
    assert [m.tolist() for m in actor.resets] == [[True] * 3, [True] * 3]  # start, then the scored ends


@pytest.mark.exact
def test_switch_rate_counts_switches_within_each_scored_episode() -> None:
    # The choice changes at steps 2 and 4 of every car's 6-step episode (step 6 is the next episode's):
    # 2 switches per car over 6 - 1 decisions after the first.
    scores = evaluate(_Recording(), GOAL, episodes=4, seed=5, max_episode_steps=6)
    assert scores["eval/mean_episode_length"] == 6.0
    assert scores["eval/switch_rate"] == pytest.approx(4 * 2 / (24 - 4))


@pytest.mark.exact
def test_trajectory_is_car_0s_path_to_its_final_observation() -> None:
    scores = evaluate(_Recording(), GOAL, episodes=2, seed=1, record_trajectory=True, max_episode_steps=7)
    env = gym.make_vec(ENV_ID, num_envs=2, goal=GOAL, max_episode_steps=7)
    obs, _ = env.reset(seed=1)
    path = [tuple(map(float, obs[0, :2]))]
    for _ in range(7):
        obs, _, _, _, info = env.step(_Constant()(obs))
        final = info["final_obs"][0] if "final_obs" in info else obs[0]
        path.append((float(final[0]), float(final[1])))
    assert scores["trajectory"] == path


@pytest.mark.exact
def test_demos_equal_the_single_env_expert_loop() -> None:
    """Demo collection through the primitive is the plain single-env loop: reset with the seed, later episodes
    continue the env's generator, the expert labels what it meant, DART noise is what the env executed."""
    rng = np.random.default_rng([4, 0xDA27])
    env = gym.make(ENV_ID, goal=GOAL, max_episode_steps=30)
    obs, _ = env.reset(seed=4)
    rows = []
    for _ in range(70):
        action = expert_action(obs, np.asarray(GOAL))[0]
        executed = np.clip(action + 0.4 * rng.standard_normal(3), env.action_space.low,
                           env.action_space.high).astype(np.float32)
        nxt, reward, terminated, truncated, _ = env.step(executed)
        rows.append((obs, action, nxt, np.float32(reward), terminated, truncated))
        obs = env.reset()[0] if terminated or truncated else nxt
    demos = generate_demos(GOAL, 70, seed=4, noise=0.4, max_episode_steps=30)
    for i, key in enumerate(("obs", "actions", "next_obs", "rewards", "terminated")):
        np.testing.assert_array_equal(getattr(demos, key), np.array([r[i] for r in rows]))
    assert demos.num_episodes == 3 and demos.truncated[-1]


class _PicklingTransport:
    """A remote source's transport without Ray: every argument and result goes through pickle, as it would
    between processes, to one of ``workers`` stream servers."""

    def __init__(self, workers: int = 2) -> None:
        self.servers = [StreamServer() for _ in range(workers)]
        self.calls: list[str] = []

    def __call__(self, worker: int, op: str, *args):
        self.calls.append(op)
        result = getattr(self.servers[worker], op)(*pickle.loads(pickle.dumps(args)))
        return pickle.loads(pickle.dumps(result))


def _segments_equal(a, b) -> None:
    for key in ("obs", "actions", "rewards", "terminated", "truncated", "next_obs", "last_obs"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
    np.testing.assert_array_equal(a.episodes.returns, b.episodes.returns)


@pytest.mark.exact
def test_a_remote_stream_gives_the_local_segments_and_carries_the_generator_back() -> None:
    transport = _PicklingTransport()
    policy = seeded_policy(None, 3)
    local_gen, remote_gen = torch.Generator().manual_seed(9), torch.Generator().manual_seed(9)
    local = LocalRollouts().open(GOAL, 4, 7, max_episode_steps=10)
    remote = RemoteRollouts(transport, 2).open(GOAL, 4, 7, max_episode_steps=10)
    assert (remote.num_envs, remote.obs_shape, remote.act_shape) == (4, (8,), (3,))
    for steps in (6, 9):
        _segments_equal(local.collect(PolicySampler(policy, local_gen), steps),
                        remote.collect(PolicySampler(policy, remote_gen), steps))
        assert torch.equal(local_gen.get_state(), remote_gen.get_state())
    remote.close()
    assert transport.calls == ["open", "collect", "collect", "close"]
    assert not any(server.streams for server in transport.servers)


@pytest.mark.smoke
def test_ppo_training_through_an_injected_source_gives_the_same_weights() -> None:
    config = PPOConfig(total_env_steps=2 * 4 * 16, num_envs=4, num_steps=16, epochs=2, minibatches=2)
    runs = []
    for source in (LocalRollouts(), RemoteRollouts(_PicklingTransport(), 2)):
        policy = seeded_policy(None, 1)
        result = train_ppo(policy, source.open(GOAL, 4, 3, max_episode_steps=20), config, seed=3)
        runs.append((policy.state_dict(), [h["train/loss"] for h in result.history]))
    (sd_a, loss_a), (sd_b, loss_b) = runs
    assert loss_a == loss_b and all(torch.equal(sd_a[k], sd_b[k]) for k in sd_a)


def _untimed(history: list[dict[str, float]]) -> list[dict[str, float]]:
    return [{k: v for k, v in h.items() if not k.endswith(("_s", "per_s"))} for h in history]


def _fit(optimiser: str, rollouts, demos) -> tuple:
    bases = [e.policy for e in load_store(None)]
    adapter = build_adapter("action_align", bases, 0, None, 2)
    objective = default_objective(adapter, None)
    context = FitContext(goal=GOAL, demos=demos, batch=demo_batch(demos, adapter) if demos else None,
                         objective=objective, seed=2, rollouts=rollouts)
    settings = {"num_envs": 3, "num_steps": 16}
    settings.update({"policy_steps": 3, "value_steps": 3} if optimiser == "awr" else {"epochs": 1})
    fit = OPTIMISERS[optimiser](settings).fit(adapter, context, Budget(env_steps=144, iterations=3))
    return fit, adapter.adapter_state()


@pytest.mark.smoke
@pytest.mark.parametrize("optimiser", ["awr", "ppo"])
def test_awr_and_ppo_fit_through_an_injected_source_as_through_the_local_default(optimiser: str) -> None:
    demos = generate_demos(GOAL, 100, seed=2) if optimiser == "awr" else None
    transport = _PicklingTransport()
    local, local_state = _fit(optimiser, None, demos)
    remote, remote_state = _fit(optimiser, RemoteRollouts(transport, 2), demos)
    assert transport.calls.count("collect") == 3 and transport.calls[-1] == "close"
    assert remote.env_steps == local.env_steps == 144
    np.testing.assert_equal(_untimed(remote.history), _untimed(local.history))  # NaN equals NaN here
    np.testing.assert_equal((remote.loss, remote.selection), (local.loss, local.selection))
    assert all(np.array_equal(local_state[k], remote_state[k]) for k in local_state)


class _RemoteEvaluator:
    """An evaluator that also serves training rollouts, as the sweep's pool does."""

    def __init__(self) -> None:
        self.transport = _PicklingTransport()
        self.rollouts = RemoteRollouts(self.transport, 2)

    def __call__(self, actor, goal, **kwargs):
        return evaluate(actor, goal, **kwargs)


@pytest.mark.smoke
def test_run_trial_takes_training_rollouts_from_the_evaluators_source() -> None:
    config = {"target_class": "soft_switch", "optimiser": "ppo", "demo_timesteps": 0, "iterations": 2,
              "env_steps": 192, "eval_episodes": 4, "seed": 1, "optim": {"num_envs": 3, "num_steps": 32, "epochs": 1}}
    local = run_trial(config)
    evaluator = _RemoteEvaluator()
    remote = run_trial(config, evaluator=evaluator)
    assert evaluator.transport.calls.count("collect") == 2
    drop = {k for k in local.metrics if k.startswith("time/")}
    np.testing.assert_equal({k: v for k, v in remote.metrics.items() if k not in drop},
                            {k: v for k, v in local.metrics.items() if k not in drop})


class _EvaluationOnly:
    """The pool's evaluation without its training rollouts (the pool's chunked evaluation is compared with itself:
    its chunk means are combined in another order of additions than one env's)."""

    def __init__(self, pool) -> None:
        self.pool = pool

    def __call__(self, actor, goal, **kwargs):
        return self.pool(actor, goal, **kwargs)


@pytest.mark.integration
def test_the_sweeps_rollout_workers_serve_training_rollouts(ray_local) -> None:
    from geoadapt.sweep.run.actors import NAMESPACE, PoolEvaluator, RolloutWorker

    names = ("geoadapt-rollout-test-train-0", "geoadapt-rollout-test-train-1")
    workers = [RolloutWorker.options(name=n, namespace=NAMESPACE, get_if_exists=True).remote() for n in names]
    config = {"target_class": "action_align", "optimiser": "awr", "demo_timesteps": 100, "iterations": 2,
              "env_steps": 144, "eval_episodes": 4, "seed": 4,
              "optim": {"num_envs": 3, "num_steps": 16, "policy_steps": 2, "value_steps": 2}}
    pool = PoolEvaluator(names)
    try:
        local = run_trial(config, evaluator=_EvaluationOnly(pool))
        pooled = run_trial(config, evaluator=pool)
        stats = ray_local.get([w.stream.remote("stats") for w in workers])
    finally:
        for w in workers:
            ray_local.kill(w)
    assert sum(s["opened"] for s in stats) == 3 and not any(s["open"] for s in stats)  # one stream per member
    drop = {k for k in local.metrics if k.startswith("time/")}
    np.testing.assert_equal({k: v for k, v in pooled.metrics.items() if k not in drop},
                            {k: v for k, v in local.metrics.items() if k not in drop})
    assert all(np.array_equal(local.adapter_state[k], pooled.adapter_state[k]) for k in local.adapter_state)

"""PPO: GAE and the clipped loss against hand-computed values, a smoke run, determinism, frozen parameters,
and (marked ``learning``) learning a near goal."""

from __future__ import annotations

import math
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn
from torch.distributions import Categorical, Independent

from geoadapt.envs import ENV_ID
from geoadapt.errors import UsageError
from geoadapt.evaluation import PolicyActor, evaluate
from geoadapt.policies import GaussianMLPPolicy
from geoadapt.rl import PPOConfig, compute_gae, ppo_loss, sample_action, train_ppo
from geoadapt.rl.base_policies import seeded_policy


@pytest.mark.exact
def test_gae_against_hand_computed_values() -> None:
    # Column 0: an episode ends at t=1 (no bootstrap across it); column 1: no ends, bootstrap from 0.
    rewards = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 1.0]])
    values = np.array([[0.5, 0.0], [1.0, 0.0], [1.5, 0.0]])
    dones = np.array([[False, False], [True, False], [False, False]])
    last = np.array([2.0, 0.0])
    adv, ret = compute_gae(rewards, values, dones, last, gamma=0.9, gae_lambda=0.8)
    # col 0: d2 = 3 + .9*2 - 1.5 = 3.3; d1 = 2 - 1 = 1 (done); d0 = 1 + .9*1 - .5 = 1.4, A0 = 1.4 + .72*1
    # col 1: d = (0, 0, 1): A2 = 1, A1 = .72, A0 = .72^2
    expected = np.array([[2.12, 0.5184], [1.0, 0.72], [3.3, 1.0]])
    np.testing.assert_allclose(adv, expected, rtol=1e-12)
    np.testing.assert_allclose(ret, expected + values, rtol=1e-12)


@pytest.mark.exact
def test_gae_lambda_one_is_discounted_return_minus_value() -> None:
    rng = np.random.default_rng(0)
    rewards, values = rng.normal(size=(5, 1)), rng.normal(size=(5, 1))
    dones = np.zeros((5, 1), bool)
    last = np.array([0.7])
    adv, _ = compute_gae(rewards, values, dones, last, gamma=0.95, gae_lambda=1.0)
    for t in range(5):
        g = sum(0.95 ** (k - t) * rewards[k, 0] for k in range(t, 5)) + 0.95 ** (5 - t) * 0.7
        assert adv[t, 0] == pytest.approx(g - values[t, 0], rel=1e-12)


@pytest.mark.exact
def test_clipped_loss_on_a_hand_made_batch() -> None:
    cfg = PPOConfig(clip=0.2, ent_coef=0.01, vf_coef=0.5, norm_adv=False, clip_vloss=True)
    new_logp = torch.log(torch.tensor([1.5, 0.5, 1.1])).requires_grad_(True)
    old_logp = torch.zeros(3)
    adv = torch.tensor([1.0, -1.0, 2.0])
    new_v = torch.tensor([1.0, 0.0, 0.0])
    old_v = torch.tensor([0.5, 0.5, 0.0])
    ret = torch.tensor([2.0, 0.0, 0.0])
    entropy = torch.tensor([1.0, 3.0, 2.0])
    loss, parts = ppo_loss(new_logp, old_logp, adv, new_v, old_v, ret, entropy, cfg)
    # surrogate: min(1.5*1, 1.2*1) = 1.2; min(.5*-1, .8*-1) = -.8; min(1.1*2, 1.1*2) = 2.2
    assert parts["policy_loss"].item() == pytest.approx(-(1.2 - 0.8 + 2.2) / 3)
    # value: clipped V = (0.7, 0.3, 0); max((1-2)^2, (0.7-2)^2) = 1.69, max(0, 0.09) = 0.09, 0
    assert parts["value_loss"].item() == pytest.approx(0.5 * (1.69 + 0.09) / 3)
    assert parts["entropy"].item() == pytest.approx(2.0)
    assert loss.item() == pytest.approx(-(2.6 / 3) - 0.01 * 2.0 + 0.5 * 0.5 * 1.78 / 3)
    assert parts["clip_frac"].item() == pytest.approx(2 / 3)
    r = np.array([1.5, 0.5, 1.1])
    assert parts["approx_kl"].item() == pytest.approx(np.mean((r - 1) - np.log(r)), rel=1e-6)
    # Clipped samples carry no policy gradient; the unclipped one gets -A * ratio / n.
    parts["policy_loss"].backward()
    np.testing.assert_allclose(new_logp.grad.numpy(), [0.0, 0.0, -2.2 / 3], atol=1e-7)


@pytest.mark.exact
def test_loss_normalises_advantages_and_plain_value_loss() -> None:
    cfg = PPOConfig(norm_adv=True, clip_vloss=False, ent_coef=0.0)
    adv = torch.tensor([1.0, 2.0, 6.0])
    zeros = torch.zeros(3)
    _, parts = ppo_loss(zeros, zeros, adv, torch.tensor([1.0, 2.0, 3.0]), zeros, zeros, zeros, cfg)
    normed = (adv - adv.mean()) / (adv.std() + 1e-8)
    assert parts["policy_loss"].item() == pytest.approx(float(-normed.mean()), abs=1e-7)
    assert parts["value_loss"].item() == pytest.approx(0.5 * (1 + 4 + 9) / 3)


@pytest.mark.exact
def test_config_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match="num_steps"):
        PPOConfig(num_steps=0)
    with pytest.raises(ValueError, match="minibatches"):
        PPOConfig(num_envs=3, num_steps=3, minibatches=2)
    with pytest.raises(ValueError, match="gamma"):
        PPOConfig(gamma=1.5)


@pytest.mark.exact
def test_sample_action_uses_only_the_given_generator() -> None:
    policy = seeded_policy(None, 0)
    obs = torch.randn(5, 8, generator=torch.Generator().manual_seed(1))
    state = torch.get_rng_state()
    a = sample_action(policy.distribution(obs), torch.Generator().manual_seed(3))
    b = sample_action(policy.distribution(obs), torch.Generator().manual_seed(3))
    cat = Categorical(logits=torch.zeros(5, 4))
    c = sample_action(cat, torch.Generator().manual_seed(3))
    d = sample_action(cat, torch.Generator().manual_seed(3))
    assert torch.equal(torch.get_rng_state(), state)
    assert torch.equal(a, b) and torch.equal(c, d)
    assert a.shape == (5, 3) and c.shape == (5,)


class _ShiftedBase(nn.Module):
    """A frozen base policy plus a trainable action shift: only the shift may change."""

    def __init__(self, base: GaussianMLPPolicy) -> None:
        super().__init__()
        self.base = base.freeze()
        self.shift = nn.Parameter(torch.zeros(3))

    def distribution(self, obs: torch.Tensor):
        d = self.base.distribution(obs)
        return torch.distributions.Independent(
            torch.distributions.Normal(d.base_dist.loc + self.shift, d.base_dist.scale), 1)


def _small_config(**kw) -> PPOConfig:
    base = dict(total_env_steps=2 * 4 * 32, num_envs=4, num_steps=32, epochs=2, minibatches=2)
    return PPOConfig(**{**base, **kw})


@pytest.mark.smoke
def test_smoke_run_metrics_budget_and_determinism() -> None:
    cfg = _small_config()
    runs = []
    for _ in range(2):
        policy = seeded_policy(None, 5)
        env = gym.make_vec(ENV_ID, num_envs=cfg.num_envs, goal=(10.0, 0.0), max_episode_steps=20)
        seen: list[int] = []
        result = train_ppo(policy, env, cfg, seed=5, on_update=lambda m, s, seen=seen: seen.append(s))
        runs.append((policy.state_dict(), result))
        assert seen == [128, 256]
    (sd_a, res_a), (sd_b, res_b) = runs
    assert res_a.env_steps == cfg.total_env_steps and len(res_a.history) == 2 and res_a.wall_s > 0
    for metrics in res_a.history:
        assert all(k.startswith("train/") for k in metrics)
        for key in ("train/loss", "train/policy_loss", "train/value_loss", "train/entropy", "train/approx_kl"):
            assert math.isfinite(metrics[key])
    assert res_a.history[0]["train/episodes"] > 0  # 20-step episodes end inside each rollout
    assert all(torch.equal(sd_a[k], sd_b[k]) for k in sd_a)
    assert [h["train/loss"] for h in res_a.history] == [h["train/loss"] for h in res_b.history]
    assert not torch.equal(sd_a["body.0.weight"], seeded_policy(None, 5).state_dict()["body.0.weight"])
    assert float(sd_a["obs_norm.count"]) > 1  # the normaliser learnt from the rollouts


@pytest.mark.smoke
def test_only_trainable_parameters_change() -> None:
    base = seeded_policy(None, 2)
    before = {k: v.clone() for k, v in base.state_dict().items()}
    adapter = _ShiftedBase(base)
    env = gym.make_vec(ENV_ID, num_envs=4, goal=(10.0, 0.0), max_episode_steps=20)
    train_ppo(adapter, env, _small_config(update_obs_norm=False), seed=0)
    after = base.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert not base.training  # PPO leaves a frozen base in eval mode
    assert adapter.shift.abs().sum() > 0


class _Mixture(nn.Module):
    """A soft-switch-like policy: a state-independent mixture of two frozen bases (no closed-form entropy)."""

    def __init__(self) -> None:
        super().__init__()
        self.bases = nn.ModuleList([seeded_policy(None, 3).freeze(), seeded_policy(None, 4).freeze()])
        self.logits = nn.Parameter(torch.zeros(2))

    def distribution(self, obs: torch.Tensor):
        from torch.distributions import MixtureSameFamily, Normal

        means = torch.stack([b(obs) for b in self.bases], dim=-2)  # (n, 2, 3)
        comp = Independent(Normal(means, torch.full_like(means, 0.5)), 1)
        return MixtureSameFamily(Categorical(logits=self.logits.expand(obs.shape[0], 2)), comp)


@pytest.mark.smoke
def test_ppo_trains_a_mixture_policy() -> None:
    policy = _Mixture()
    env = gym.make_vec(ENV_ID, num_envs=4, goal=(10.0, 0.0), max_episode_steps=20)
    result = train_ppo(policy, env, _small_config(ent_coef=0.01), seed=0)
    assert policy.logits.abs().sum() > 0
    assert all(math.isfinite(h["train/entropy"]) for h in result.history)


@pytest.mark.smoke
def test_a_diverged_policy_is_reported_not_crashed() -> None:
    adapter = _ShiftedBase(seeded_policy(None, 2))
    with torch.no_grad():
        adapter.shift.fill_(float("nan"))
    env = gym.make_vec(ENV_ID, num_envs=4, goal=(10.0, 0.0), max_episode_steps=20)
    result = train_ppo(adapter, env, _small_config(), seed=0)
    assert all(h["train/skipped_nonfinite"] == 4 for h in result.history)  # 2 epochs x 2 minibatches
    assert math.isnan(result.history[-1]["train/loss"])


@pytest.mark.exact
def test_budget_smaller_than_one_rollout_is_refused() -> None:
    env = gym.make_vec(ENV_ID, num_envs=4)
    with pytest.raises(ValueError, match="less than one rollout"):
        train_ppo(seeded_policy(None, 0), env, _small_config(total_env_steps=100), seed=0)


@pytest.mark.exact
def test_bench_without_sb3_is_a_usage_error(monkeypatch: pytest.MonkeyPatch) -> None:
    from geoadapt.bench import ppo as bench_ppo

    monkeypatch.setitem(sys.modules, "stable_baselines3", None)
    with pytest.raises(UsageError, match=r"pip install -e '\.\[bench\]'"):
        bench_ppo._require_sb3()


@pytest.mark.learning
def test_ppo_learns_a_near_goal() -> None:
    from geoadapt.rl.base_policies import BASE_PPO_CONFIG, TRAIN_MAX_EPISODE_STEPS

    torch.set_num_threads(1)
    # two thirds of the base goals' distance: 120 rollouts of 1024 steps (80 gave 0.71 on seed 0 on one CPU and 1.00
    # on seeds 1-3; 120 gave 0.98-1.00 on seeds 0-3 there)
    goal = (20.0, 0.0)
    cfg = PPOConfig(**{**BASE_PPO_CONFIG.to_dict(), "total_env_steps": 120 * 1024})
    policy = seeded_policy(None, 0)
    env = gym.make_vec(ENV_ID, num_envs=cfg.num_envs, goal=goal, max_episode_steps=TRAIN_MAX_EPISODE_STEPS)
    train_ppo(policy, env, cfg, seed=0)
    scores = evaluate(PolicyActor(policy.freeze()), goal, episodes=100)
    assert scores["eval/success_rate"] >= 0.9


@pytest.mark.smoke
def test_bench_ppo_runs_both_sides(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("stable_baselines3")
    import json

    from geoadapt.cli import main

    assert main(["bench", "ppo", "--steps", "2048", "--episodes", "4", "--sb3-defaults", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for side in ("geoadapt", "sb3", "sb3_defaults"):
        assert out[side]["env_steps"] == 2048 and out[side]["env_steps_per_s"] > 0
        assert 0.0 <= out[side]["eval/success_rate"] <= 1.0
    assert out["speed_ratio"] == pytest.approx(out["geoadapt"]["env_steps_per_s"] / out["sb3"]["env_steps_per_s"])


@pytest.mark.smoke
def test_bench_ppo_times_both_to_a_success_threshold(capsys):
    """With --eval-every, each side is evaluated during training and reports when it first reached the threshold
    (a threshold of 0 is reached at the first evaluation)."""
    pytest.importorskip("stable_baselines3")
    import json

    from geoadapt.cli import main

    assert main(["bench", "ppo", "--steps", "2048", "--episodes", "4", "--eval-every", "1024", "--eval-episodes", "4",
                 "--threshold", "0", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["task"] == "cargoal" and out["threshold"] == 0.0
    for side in ("geoadapt", "sb3"):
        assert [s for s, _ in out[side]["success_curve"]] == [1024, 2048]
        assert out[side]["env_steps_to_threshold"] == 1024
        assert 0 < out[side]["train_wall_s_to_threshold"] <= out[side]["train_wall_s"]
    assert out["env_steps_to_threshold_ratio"] == 1.0

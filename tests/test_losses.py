"""BC and switching losses and the bases' posterior against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from adapt_fixtures import one_thread, random_base  # noqa: F401 (one_thread: autouse fixture)

from geoadapt.adapters import build_adapter
from geoadapt.adapters.soft_switch import base_posterior
from geoadapt.losses import DemoBatch, ImitationLoss, adjacent_pairs, mse_loss, nll_loss, switching_loss
from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig
from geoadapt.tasks import CarGoal

pytestmark = pytest.mark.exact


def constant_base(mean: list[float], log_std: float) -> GaussianMLPPolicy:
    """A base whose action distribution is N(mean, exp(log_std)^2) in every state."""
    p = GaussianMLPPolicy(PolicyConfig.of_task(CarGoal))
    with torch.no_grad():
        p.mean_head.weight.zero_()
        p.mean_head.bias.copy_(torch.tensor(mean))
        p.log_std.fill_(log_std)
    return p.freeze()


def test_adjacent_pairs_never_cross_episodes():
    nxt, has_next = adjacent_pairs(np.array([0, 0, 1, 1, 1, 2]))
    assert has_next.tolist() == [True, False, True, True, False, False]
    assert nxt[has_next].tolist() == [1, 3, 4]


def test_posterior_by_hand():
    post = base_posterior(torch.log(torch.tensor([[0.1, 0.3, 0.1]])))
    assert torch.allclose(post, torch.tensor([[0.2, 0.6, 0.2]]))


def test_posterior_of_constant_bases_matches_gaussian_densities():
    bases = [constant_base([0.0, 0.5, 0.0], 0.0), constant_base([1.0, 0.5, 0.0], 0.0)]
    adapter = build_adapter("soft_switch", bases)
    obs, action = torch.zeros((1, 8)), torch.tensor([[0.25, 0.5, 0.0]])
    post = base_posterior(adapter.base_log_probs(obs, action))
    d0, d1 = math.exp(-0.5 * 0.25**2), math.exp(-0.5 * 0.75**2)  # unit std, only steer differs
    assert torch.allclose(post, torch.tensor([[d0 / (d0 + d1), d1 / (d0 + d1)]]), atol=1e-6)


def test_switching_loss_by_hand():
    w = torch.tensor([[0.7, 0.2, 0.1], [0.5, 0.25, 0.25], [0.1, 0.1, 0.8]])
    post = torch.tensor([[1.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.0, 0.0, 1.0]])
    nxt = torch.tensor([1, 2, 2])
    has_next = torch.tensor([True, False, False])  # only (s0, s1) is an adjacent pair of one episode
    alpha = 0.7
    first = -(math.log(0.7) + 0.5 * math.log(0.5) + 0.5 * math.log(0.25) + math.log(0.8)) / 3
    second = -(0.5 * math.log(0.7) + 0.25 * math.log(0.2) + 0.25 * math.log(0.1))  # CE[W(s0), W(s1)]
    got = switching_loss(w.log(), w[nxt].log(), post, has_next, alpha)
    assert got.item() == pytest.approx(alpha * first + (1 - alpha) * second, rel=1e-6)
    assert switching_loss(w.log(), w[nxt].log(), post, has_next, 1.0).item() == pytest.approx(first, rel=1e-6)


def test_switch_objective_on_an_adapter_matches_the_formula():
    bases = [random_base(i) for i in range(3)]
    adapter = build_adapter("soft_switch", bases, seed=1)
    obs, actions = torch.randn((5, 8)) * 3, torch.rand((5, 3))
    post = base_posterior(adapter.base_log_probs(obs, actions))
    nxt = torch.tensor([1, 2, 3, 4, 4])
    has = torch.tensor([True, True, False, True, False])
    batch = DemoBatch(obs, actions, obs[nxt], has, post)
    log_w = adapter.log_weights(obs)
    want = switching_loss(log_w, log_w[nxt], post, has, 0.9)
    assert torch.allclose(ImitationLoss("switch", 0.9)(adapter, batch), want)
    with pytest.raises(ValueError, match="switching"):
        ImitationLoss("switch")(build_adapter("obs_align", bases, 0), batch)


def test_nll_and_mse_by_hand():
    base = constant_base([0.1, 0.2, 0.3], math.log(0.5))
    adapter = build_adapter("action_align", [base], 0)
    obs = torch.zeros((2, 8))
    actions = torch.tensor([[0.1, 0.2, 0.3], [0.6, 0.2, 0.3]])
    per_dim = math.log(0.5) + 0.5 * math.log(2 * math.pi)
    want = (3 * per_dim + (3 * per_dim + 0.5 * (0.5 / 0.5) ** 2)) / 2
    assert nll_loss(adapter, obs, actions).item() == pytest.approx(want, rel=1e-6)
    assert mse_loss(adapter, obs, actions).item() == pytest.approx(0.25 / 2, rel=1e-6)
    # executed action: a mean beyond the bound the demo action sits on costs nothing
    sat = build_adapter("action_align", [constant_base([-3.0, 2.0, -1.0], 0.0)], 0)
    on_bounds = torch.tensor([[-1.0, 1.0, 0.0], [0.5, 1.0, 0.0]])
    assert mse_loss(sat, obs, on_bounds, executed=True).item() == pytest.approx((0 + 1.5**2) / 2, rel=1e-6)
    assert mse_loss(sat, obs, on_bounds).item() == pytest.approx((4 + 1 + 1 + 3.5**2 + 1 + 1) / 2, rel=1e-6)
    weights = torch.tensor([0.0, 2.0])
    assert nll_loss(adapter, obs, actions, weights).item() == pytest.approx(3 * per_dim + 0.5, rel=1e-6)


def test_switch_posterior_ties_bases_saturated_beyond_the_same_bound():
    from geoadapt.adapters.base import executed_log_prob

    # two bases whose steer means (2.0 and 3.5) both execute +1, a third executing -1; the demo steers +1
    mean = torch.tensor([[[2.0, 0.5, 0.0], [3.5, 0.5, 0.0], [-2.0, 0.5, 0.0]]])
    log_std = torch.zeros_like(mean)
    lp = executed_log_prob(mean, log_std, torch.tensor([[[1.0, 0.5, 0.0]]]), CarGoal.action_box)
    assert lp[0, 0] == pytest.approx(float(lp[0, 1])) and lp[0, 2] < lp[0, 0] - 1.0

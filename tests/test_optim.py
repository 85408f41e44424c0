"""Optimisers: the interface, batched population evaluation, each optimiser lowering its loss, AWR returns."""

from __future__ import annotations

import math

import numpy as np
import pydantic
import pytest
import torch
from adapt_fixtures import one_thread, random_base, random_obs  # noqa: F401 (one_thread: autouse fixture)

from geoadapt.adapters import ADAPTERS, build_adapter
from geoadapt.adapters.soft_switch import base_posterior
from geoadapt.losses import DemoBatch, ImitationLoss, default_objective
from geoadapt.optim import OPTIMISERS
from geoadapt.optim.awr import lambda_returns
from geoadapt.optim.base import Budget, FitContext
from geoadapt.optim.rollout import Transitions
from geoadapt.tasks import TARGET_GOAL


@pytest.fixture(scope="module")
def bases():
    return [random_base(20 + i, log_std=-0.5) for i in range(3)]


def teacher_batch(adapter, n: int = 300, seed: int = 0) -> DemoBatch:
    """Demo actions from a perturbed copy of ``adapter`` (a reachable optimum), clipped to the action box."""
    teacher = build_adapter(adapter.name, adapter.bases, 0, seed=99) if adapter.bases else None
    teacher = teacher or adapter
    gen = torch.Generator().manual_seed(seed)
    flat = adapter.get_flat()
    teacher.set_flat(flat + 0.2 * torch.randn(flat.shape, generator=gen))
    obs = random_obs(n, seed + 1)
    with torch.no_grad():
        actions = teacher.sample(obs, gen).clamp(torch.tensor([-1.0, 0.0, 0.0]), torch.ones(3))
    nxt = torch.arange(1, n + 1).clamp(max=n - 1)
    has = torch.ones(n, dtype=torch.bool)
    has[-1] = False
    post = None
    if hasattr(adapter, "base_log_probs"):
        post = base_posterior(adapter.base_log_probs(obs, actions, censored=True))
    return DemoBatch(obs, actions, obs[nxt], has, post)


@pytest.mark.exact
@pytest.mark.parametrize("name", [n for n in ADAPTERS if n != "scratch"])
@pytest.mark.exact
def test_batched_population_equals_python_loop(name, bases):
    adapter = build_adapter(name, bases, 0, seed=1)
    batch = teacher_batch(adapter, 64)
    objective = default_objective(adapter, None)
    pop = adapter.get_flat() + 0.1 * torch.randn((9, adapter.num_params), generator=torch.Generator().manual_seed(0))
    batched = objective.population_losses(adapter, batch, pop)
    looped = objective.population_losses_loop(adapter, batch, pop)
    chunked = objective.population_losses(adapter, batch, pop, chunk_size=4)
    assert batched.shape == (9,)
    assert torch.allclose(batched, looped, rtol=1e-5, atol=1e-5)
    assert torch.allclose(chunked, looped, rtol=1e-5, atol=1e-5)
    adapter.set_flat(pop[3])
    assert float(objective(adapter, batch).detach()) == pytest.approx(float(looped[3]), rel=1e-5, abs=1e-5)


def _fit(opt_name, adapter, batch, iterations, seed=0, **settings):
    objective = default_objective(adapter, None)
    context = FitContext(goal=TARGET_GOAL, demos=None, batch=batch, objective=objective, seed=seed)
    before = float(objective(adapter, batch).detach())
    result = OPTIMISERS[opt_name](settings).fit(adapter, context, Budget(iterations=iterations))
    return before, result


@pytest.mark.smoke
@pytest.mark.parametrize("opt_name,name,iterations,settings", [
    ("cem", "obs_align", 25, {"population": 64}),
    ("cem", "action_align", 25, {"population": 64}),
    ("sgd", "action_realign", 100, {}),
    ("sgd", "soft_switch", 100, {}),
    ("bc", "residual", 150, {}),
    ("bc", "scratch", 150, {}),
])
@pytest.mark.smoke
def test_optimiser_lowers_its_loss(opt_name, name, iterations, settings, bases):
    adapter = build_adapter(name, bases, 0, seed=2)
    batch = teacher_batch(adapter)
    if name == "scratch":
        adapter.obs_norm.update(batch.obs)
    before, result = _fit(opt_name, adapter, batch, iterations, **settings)
    assert not result.diverged
    assert result.iterations == iterations
    assert result.loss < before - 0.05 * abs(before)
    assert result.loss == pytest.approx(float(default_objective(adapter, None)(adapter, batch)), rel=1e-5)


@pytest.mark.smoke
def test_cem_and_bc_are_deterministic(bases):
    flats = []
    for _ in range(2):
        adapter = build_adapter("obs_align", bases, 0)
        _fit("cem", adapter, teacher_batch(adapter), 5, seed=3, population=32)
        flats.append(adapter.get_flat())
    assert torch.equal(*flats)
    other = build_adapter("obs_align", bases, 0)
    _fit("cem", other, teacher_batch(other), 5, seed=4, population=32)
    assert not torch.equal(flats[0], other.get_flat())


@pytest.mark.smoke
def test_sgd_step_size_adapts_instead_of_diverging(bases):
    adapter = build_adapter("action_realign", bases, 0)
    batch = teacher_batch(adapter)
    before, result = _fit("sgd", adapter, batch, 60, lr=1e4)  # far too large a start
    assert not result.diverged and math.isfinite(result.loss) and result.loss < before


@pytest.mark.smoke
def test_sgd_stops_once_converged_and_tol_zero_uses_the_whole_budget(bases):
    runs = {}
    for tol in (0.25, 0.0):
        adapter = build_adapter("soft_switch", bases, seed=0)
        runs[tol] = _fit("sgd", adapter, teacher_batch(adapter), 400, tol=tol)[1]
    assert runs[0.0].iterations == 400
    assert 100 < runs[0.25].iterations < 400  # stopped at a window boundary, after the first window
    assert runs[0.25].iterations % 100 == 1
    assert runs[0.25].loss >= runs[0.0].loss - 1e-6


@pytest.mark.smoke
def test_bc_divergence_is_reported_not_raised(bases):
    adapter = build_adapter("scratch", [], seed=0)
    batch = teacher_batch(build_adapter("obs_align", bases, 0))
    with torch.no_grad():
        adapter.policy.log_std.fill_(-200.0)  # density underflows: the loss is inf
    _, result = _fit("bc", adapter, batch, 20, lr=1e6)
    assert result.diverged


@pytest.mark.exact
def test_settings_are_validated_by_name():
    with pytest.raises(pydantic.ValidationError, match="populaton"):
        OPTIMISERS["cem"]({"populaton": 10})
    with pytest.raises(pydantic.ValidationError, match="elite_frac"):
        OPTIMISERS["cem"]({"elite_frac": 0.9})
    assert OPTIMISERS["cem"]().settings.population >= 256  # a default that does not stall
    assert OPTIMISERS["cem"].pair_reason(ADAPTERS["scratch"]) is not None
    assert all(OPTIMISERS[o].pair_reason(ADAPTERS["obs_align"]) is None for o in OPTIMISERS)


@pytest.mark.exact
def test_lambda_returns_by_hand():
    # one segment of 3 steps ending in termination, then a 2-step segment cut (bootstrapped)
    t = Transitions(obs=np.zeros((5, 8), np.float32), actions=np.zeros((5, 3), np.float32),
                    rewards=np.array([1.0, 2.0, 3.0, 1.0, 1.0], np.float32), next_obs=np.zeros((5, 8), np.float32),
                    terminal=np.array([False, False, True, False, False]),
                    cut=np.array([False, False, False, False, True]))
    v_next = np.array([10.0, 20.0, 30.0, 40.0, 50.0])
    g, lam = 0.5, 0.5
    r2 = 3.0
    r1 = 2.0 + g * ((1 - lam) * 20.0 + lam * r2)
    r0 = 1.0 + g * ((1 - lam) * 10.0 + lam * r1)
    r4 = 1.0 + g * 50.0
    r3 = 1.0 + g * ((1 - lam) * 40.0 + lam * r4)
    got = lambda_returns(t, v_next, g, lam)
    assert np.allclose(got, [r0, r1, r2, r3, r4])


@pytest.mark.exact
def test_objective_kinds(bases):
    adapter = build_adapter("soft_switch", bases)
    assert default_objective(adapter, None) == ImitationLoss("switch", 0.9)
    assert default_objective(adapter, 0.3).alpha == 0.3
    assert default_objective(build_adapter("obs_align", bases, 0), None).kind == "mse_executed"
    assert default_objective(build_adapter("action_realign", bases, 0), None).kind == "nll_raw"
    assert default_objective(build_adapter("residual", bases, 0), None).kind == "nll"

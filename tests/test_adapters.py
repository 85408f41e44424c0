"""Target policy classes: identity initialisation, the frozen bases, the flat view, hysteresis."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
import torch
from adapt_fixtures import one_thread, random_base, random_obs  # noqa: F401 (one_thread: autouse fixture)

from geoadapt import adapters
from geoadapt.adapters import ADAPTERS, build_adapter, hysteresis
from geoadapt.adapters.hard_switch import HardSwitch
from geoadapt.adapters.soft_switch import SoftSwitch

pytestmark = pytest.mark.exact

SINGLE = ("obs_align", "action_align", "action_realign", "residual", "obs_action_align")


@pytest.fixture(scope="module")
def bases():
    return [random_base(10 + i) for i in range(3)]


@pytest.mark.parametrize("name", SINGLE)
def test_identity_adapter_reproduces_base_distribution(name, bases):
    obs = random_obs(64)
    actions = torch.rand((64, 3))
    adapter = build_adapter(name, bases, base_index=1)
    base = bases[1]
    got, want = adapter.distribution(obs), base.distribution(obs)
    assert torch.allclose(got.mean, want.mean, atol=1e-6)
    assert torch.allclose(got.stddev, want.stddev)
    assert torch.allclose(got.log_prob(actions), want.log_prob(actions), atol=1e-5)
    assert torch.allclose(adapter.log_prob(obs, actions), want.log_prob(actions), atol=1e-5)
    assert torch.allclose(adapter.act(obs), base(obs), atol=1e-6)
    assert not torch.allclose(adapter.act(obs), bases[0](obs), atol=1e-3)  # it really is base 1


@pytest.mark.parametrize("name", ("soft_switch", "hard_switch"))
def test_switching_over_one_base_is_that_base(name, bases):
    obs, actions = random_obs(32), torch.rand((32, 3))
    adapter = build_adapter(name, bases[:1], epsilon=0.2)
    want = bases[0].distribution(obs).log_prob(actions)
    assert torch.allclose(adapter.distribution(obs).log_prob(actions), want, atol=1e-5)
    assert torch.allclose(adapter.log_prob(obs, actions), want, atol=1e-5)
    adapter.reset(np.ones(32, bool))
    assert torch.allclose(adapter.act(obs), bases[0](obs), atol=1e-6)
    assert (adapter.last_choice == 0).all()


def test_soft_switch_acts_with_the_highest_weight_base(bases):
    adapter = build_adapter("soft_switch", bases, seed=3)
    with torch.no_grad():
        adapter.W[-1].bias.copy_(torch.tensor([0.0, 5.0, 0.0]))  # base 1 dominates everywhere
    obs = random_obs(16)
    assert torch.allclose(adapter.act(obs), bases[1](obs))
    assert (adapter.last_choice == 1).all()
    w = adapter.log_weights(obs).exp()
    assert torch.allclose(w.sum(-1), torch.ones(16))
    mixture = adapter.distribution(obs)
    actions = torch.rand((16, 3))
    by_hand = torch.logsumexp(torch.stack([w[:, k].log() + b.distribution(obs).log_prob(actions)
                                           for k, b in enumerate(bases)], -1), -1)
    assert torch.allclose(mixture.log_prob(actions), by_hand, atol=1e-5)
    assert mixture.entropy().shape == (16,)


def test_hysteresis_follows_the_equation_on_a_hand_made_sequence():
    seq = torch.tensor([[0.50, 0.30, 0.20],   # fresh: argmax 0
                        [0.40, 0.45, 0.15],   # 0.40 + 0.1 > 0.45: keep 0
                        [0.35, 0.50, 0.15],   # 0.35 + 0.1 < 0.50: switch to argmax 1
                        [0.45, 0.40, 0.15],   # 0.40 + 0.1 > 0.45: keep 1
                        [0.60, 0.30, 0.10],   # 0.30 + 0.1 < 0.60: switch to 0
                        [0.20, 0.20, 0.60]])  # 0.20 + 0.1 < 0.60: switch to 2
    current = torch.tensor([-1])
    got_eps, got_zero = [], []
    cur0 = torch.tensor([-1])
    for w in seq:
        current = hysteresis(w.unsqueeze(0), current, 0.1)
        cur0 = hysteresis(w.unsqueeze(0), cur0, 0.0)
        got_eps.append(int(current))
        got_zero.append(int(cur0))
    assert got_eps == [0, 0, 1, 1, 0, 2]
    assert got_zero == [int(w.argmax()) for w in seq]  # epsilon 0 is the argmax


def test_hard_switch_state_is_per_car_and_reset_at_episode_start(bases):
    adapter = build_adapter("hard_switch", bases, epsilon=0.1)
    assert isinstance(adapter, HardSwitch)
    seq = [torch.tensor([[0.5, 0.3, 0.2], [0.2, 0.3, 0.5]]), torch.tensor([[0.4, 0.45, 0.15], [0.4, 0.45, 0.15]])]
    it = iter(seq)
    adapter.log_weights = lambda obs: next(it).log()  # a hand-made W
    obs = random_obs(2)
    adapter.reset(np.ones(2, bool))
    adapter.act(obs)
    assert adapter.last_choice.tolist() == [0, 2]
    adapter.act(obs)
    assert adapter.last_choice.tolist() == [0, 1]  # car 0 keeps 0 (hysteresis); car 1: 0.15 + 0.1 < 0.45
    adapter.reset(np.array([True, False]))
    seq.append(torch.tensor([[0.4, 0.45, 0.15], [0.4, 0.45, 0.15]]))
    it = iter(seq[2:])
    adapter.act(obs)
    assert adapter.last_choice.tolist() == [1, 1]  # car 0 forgot its base: argmax


@pytest.mark.parametrize("name", list(ADAPTERS))
def test_only_own_parameters_are_trainable_and_flat_view_round_trips(name, bases):
    adapter = build_adapter(name, bases, base_index=0, seed=5)
    base_ids = {id(p) for b in bases for p in b.parameters()}
    assert all(id(p) not in base_ids for p in adapter.parameters())
    assert all(not p.requires_grad for b in bases for p in b.parameters())
    flat = adapter.get_flat()
    assert flat.dtype == torch.float32 and flat.ndim == 1 and flat.numel() == adapter.num_params
    assert adapter.num_params == sum(p.numel() for p in adapter.parameters() if p.requires_grad)
    new = flat + torch.arange(flat.numel(), dtype=torch.float32) * 1e-3
    adapter.set_flat(new)
    assert torch.equal(adapter.get_flat(), new)
    with pytest.raises(ValueError, match="numbers"):
        adapter.unflatten(torch.zeros(flat.numel() + 1))
    state = adapter.adapter_state()
    assert all(isinstance(v, np.ndarray) for v in state.values())
    fresh = build_adapter(name, bases, base_index=0, seed=6)
    fresh.load_adapter_state(state)
    assert torch.equal(fresh.get_flat(), new)


def test_expected_parameter_counts(bases):
    counts = {n: build_adapter(n, bases, 0).num_params for n in ADAPTERS}
    assert counts["obs_align"] == 8 * 8 + 8
    assert counts["action_align"] == 3 * 3 + 3
    assert counts["action_realign"] == 3 * 64 + 3
    assert counts["soft_switch"] == counts["hard_switch"] == 8 * 32 + 32 + 32 * 3 + 3


@pytest.mark.parametrize("name", list(ADAPTERS))
def test_sampling_is_seeded(name, bases):
    adapter = build_adapter(name, bases, 0, seed=1)
    obs = random_obs(8)
    a = adapter.sample(obs, torch.Generator().manual_seed(4))
    b = adapter.sample(obs, torch.Generator().manual_seed(4))
    assert torch.equal(a, b) and a.shape == (8, 3)


def test_same_seed_same_init_and_switching_weights_start_near_uniform(bases):
    a, b = build_adapter("soft_switch", bases, seed=2), build_adapter("soft_switch", bases, seed=2)
    assert torch.equal(a.get_flat(), b.get_flat())
    assert isinstance(a, SoftSwitch)
    w = a.log_weights(random_obs(50)).exp()
    assert torch.allclose(w, torch.full_like(w, 1 / 3), atol=0.05)
    s1, s2 = build_adapter("scratch", [], seed=7), build_adapter("scratch", [], seed=7)
    assert torch.equal(s1.get_flat(), s2.get_flat())
    assert not torch.equal(s1.get_flat(), build_adapter("scratch", [], seed=8).get_flat())


@pytest.mark.parametrize(("name", "cache", "direct"), [
    ("action_realign", "features", lambda base, obs: base.features(obs)),
    ("residual", "base_part", lambda base, obs: (base(obs), base.obs_norm(obs))),
    ("action_align", "base_mean", lambda base, obs: base(obs)),
])
def test_frozen_base_outputs_are_reused_only_for_the_same_unmodified_tensor(bases, name, cache, direct):
    adapter = build_adapter(name, bases, 0)
    frozen = getattr(adapter, cache)
    obs = random_obs(32)
    first = adapter.mean_log_std(obs)[0]
    assert frozen(obs) is frozen(obs)  # the same demo tensor: computed once
    torch.testing.assert_close(adapter.mean_log_std(obs)[0], first)
    torch.testing.assert_close(frozen(obs), direct(bases[0], obs))
    obs.mul_(2.0)  # modified in place: recomputed
    torch.testing.assert_close(frozen(obs), direct(bases[0], obs))
    assert frozen(obs.clone()) is not frozen(obs)


def _run_time_imports(tree: ast.Module) -> list[str]:
    """The modules a file imports when it runs: every import but those under ``if TYPE_CHECKING:``."""
    found = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.extend(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.append(node.module)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def test_adapters_import_neither_losses_nor_optimisers():
    """The arrows run one way: losses and optimisers build on the adapters, never the reverse (the rigid prior
    reaches the population loss through the objective it is given)."""
    package = Path(adapters.__file__).parent
    wrong = {f"{path.name}: {m}" for path in package.glob("*.py")
             for m in _run_time_imports(ast.parse(path.read_text()))
             if m.startswith(("geoadapt.losses", "geoadapt.optim"))}
    assert not wrong


@pytest.mark.exact
def test_the_composed_prior_turns_world_frame_actions_back_by_the_rotation():
    """obs_action_align's rigid motion: T_s rotates the positions by theta, T_a the action vectors by -theta, the
    gripper (no vector) untouched; at the identity it is its base exactly."""
    import math

    import torch

    from geoadapt.adapters import build_adapter
    from geoadapt.adapters.rigid import rigid_action_affine
    from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig
    from geoadapt.tasks import get_task

    geometry = get_task("sawyer_reach", require=False).geometry
    a, b = rigid_action_affine(torch.tensor([[math.pi / 2, 0.1, 0.2, 0.3]]), 4, geometry)
    assert torch.allclose(a[0] @ torch.tensor([1.0, 0.0, 0.5, 0.7]), torch.tensor([0.0, -1.0, 0.5, 0.7]), atol=1e-6)
    assert torch.count_nonzero(b) == 0
    base = GaussianMLPPolicy(PolicyConfig(obs_dim=39, act_dim=4), generator=torch.Generator().manual_seed(0))
    adapter = build_adapter("obs_action_align", [base], 0)
    obs = torch.randn(5, 39, generator=torch.Generator().manual_seed(1))
    assert torch.allclose(adapter.mean_log_std(obs)[0], base(obs), atol=1e-6)
    flat = adapter.rigid_flat(torch.tensor([[0.3, 0.0, 0.0, 0.0]]), geometry)
    assert flat.shape == (1, 39 * 39 + 39 + 16 + 4) == (1, adapter.num_params)

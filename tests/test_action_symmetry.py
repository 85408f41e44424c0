"""Action alignment under a changed actuator (the task's declared action symmetries, geoadapt.adapters.action_symmetry):
hand-made bases and demos where the exact T(a) = A a + b exists, which the trial's own path must find; the member
choice that keeps the goal's own base; a smoke trial on CarGoal with the steering mirrored and offset."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from geoadapt.adapters import build_adapter
from geoadapt.adapters.action_symmetry import fit_action_prior, symmetry_maps
from geoadapt.demos import Demos
from geoadapt.goals import goal_name
from geoadapt.losses import ImitationLoss, demo_batch
from geoadapt.optim.base import FitResult
from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig
from geoadapt.tasks import BASE_GOALS, Geometry
from geoadapt.trial import TrialConfig, run_trial
from geoadapt.trial.members import Member
from geoadapt.trial.selection import StateSelection, fit_ensemble

#: A linear base over CarGoal's 8 observations (no hidden layer, the normaliser the identity): mean = W s + c.
W = torch.zeros(3, 8)
W[0, 0], W[1, 1], W[2, 2] = 0.8, 0.4, 0.4
C = torch.tensor([0.0, 0.5, 0.5])


def linear_base(w: torch.Tensor = W, c: torch.Tensor = C, log_std: float = -1.0) -> GaussianMLPPolicy:
    base = GaussianMLPPolicy(PolicyConfig(obs_dim=8, act_dim=3, hidden=(), log_std_init=log_std))
    with torch.no_grad():
        base.mean_head.weight.copy_(w)
        base.mean_head.bias.copy_(c)
    return base


def hand_demos(actions_of, rows: int = 400, seed: int = 0) -> Demos:
    """``rows`` states uniform in [-1, 1]^8 (every base mean then inside the action box), in 4 episodes, with the
    actions ``actions_of(base mean)`` of the linear base."""
    obs = np.random.default_rng(seed).uniform(-1.0, 1.0, (rows, 8)).astype(np.float32)
    with torch.no_grad():
        actions = actions_of(linear_base()(torch.as_tensor(obs))).numpy().astype(np.float32)
    episode = np.repeat(np.arange(4), rows // 4)
    ends = np.r_[episode[1:] != episode[:-1], True]
    return Demos(obs=obs, actions=actions, next_obs=obs, rewards=np.zeros(rows, np.float32),
                 terminated=np.zeros(rows, bool), truncated=ends, episode=episode, goal=BASE_GOALS[1], seed=seed,
                 frame_skip=4)


def mirrored_and_offset(mean: torch.Tensor) -> torch.Tensor:
    """What a base composed with the exact T does: steer -mu + 0.1, gas and brake as they are."""
    return torch.stack([-mean[:, 0] + 0.1, mean[:, 1], mean[:, 2]], 1)


@pytest.mark.exact
def test_the_declared_flips_and_swaps_generate_their_signed_permutations_identity_first():
    geometry = Geometry(positions=((0, 1),), action_flips=(0, 2), action_swaps=((0, 1),))
    maps = symmetry_maps(3, geometry)
    assert torch.equal(maps[0], torch.eye(3)) and len(maps) == 8
    e = torch.eye(3)
    expected = [torch.stack([s0 * r0, r1, s2 * e[2]]) for r0, r1 in ((e[0], e[1]), (e[1], e[0]))
                for s0 in (1.0, -1.0) for s2 in (1.0, -1.0)]
    assert sorted(m.flatten().tolist() for m in maps) == sorted(m.flatten().tolist() for m in expected)
    assert len(symmetry_maps(3, Geometry(positions=((0, 1),)))) == 1  # nothing declared: the identity alone


@pytest.mark.exact
def test_a_geometry_refuses_swaps_that_share_an_index_and_a_map_outside_the_actions():
    with pytest.raises(ValueError, match="disjoint pairs"):
        Geometry(positions=((0, 1),), action_swaps=((0, 1), (1, 2)))
    with pytest.raises(ValueError, match="outside act_dim 3"):
        symmetry_maps(3, Geometry(positions=((0, 1),), action_flips=(3,)))


@pytest.mark.exact
def test_the_prior_finds_a_swap_a_flip_and_an_offset_exactly():
    """A crossed and inverted actuator on a box of [-1, 1]^3: the demo's action i is a signed, shifted copy of the
    base's action perm(i); the prior's search over the declared symmetries finds that map, its offset on the grid."""
    geometry = Geometry(positions=((0, 1),), action_flips=(0, 1, 2), action_swaps=((0, 1),), action_offsets=(2,))
    demos = hand_demos(lambda m: torch.stack([-m[:, 1], m[:, 0], m[:, 2] - 0.2], 1))
    adapter = build_adapter("action_align", [linear_base()], 0, task="cargoal").set_action_box((-1.0,) * 3,
                                                                                                 (1.0,) * 3)
    prior = fit_action_prior(adapter, ImitationLoss("nll"), demo_batch(demos), torch.Generator().manual_seed(0),
                             geometry)
    assert prior.candidates == 16
    assert torch.allclose(adapter.A, torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
    assert torch.allclose(adapter.b, torch.tensor([0.0, 0.0, -0.2]), atol=1e-6)
    assert prior.as_info(geometry) == {"sign_0": -1.0, "sign_1": 1.0, "sign_2": 1.0, "from_0": 1.0, "from_1": 0.0,
                                       "offset_2": -0.2, "loss": prior.loss, "candidates": 16.0}


@pytest.mark.exact
@pytest.mark.parametrize("prior", ["rigid", "identity"])
def test_the_trials_fit_recovers_the_exact_mirrored_and_offset_steering(prior):
    """CarGoal's declared symmetries (steer flipped, steer offset) on a hand-made base; the demo's actions are the
    base's under A = diag(-1, 1, 1), b = (0.1, 0, 0). Through the trial's own path (build, prior, SGD) the fit
    finds them: from the prior, which is already exact; and from the identity, across A = 0, as the censored
    likelihood is convex in (A, b) and the demos pin its one minimum."""
    config = TrialConfig(target_class="action_align", optimiser="sgd", goal=BASE_GOALS[1], demo_timesteps=400,
                         selection="train", prior=prior)
    entries = [SimpleNamespace(policy=linear_base(), name="own", goal=BASE_GOALS[1], manifest={})]
    ensemble = fit_ensemble(config, entries, hand_demos(mirrored_and_offset), None, [])
    adapter = ensemble.best.adapter
    tol = 1e-6 if prior == "rigid" else 2e-3
    assert torch.allclose(adapter.A, torch.diag(torch.tensor([-1.0, 1.0, 1.0])), atol=tol)
    assert torch.allclose(adapter.b, torch.tensor([0.1, 0.0, 0.0]), atol=tol)
    if prior == "rigid":
        assert ensemble.member_priors["own"]["sign_0"] == -1.0
        assert ensemble.member_priors["own"]["offset_0"] == pytest.approx(0.1, abs=1e-6)
    else:
        assert ensemble.member_priors == {}


@pytest.mark.exact
@pytest.mark.parametrize("target_class,near", [("action_align", False), ("obs_align", True)])
def test_cem_searches_near_a_prior_only_where_the_class_refines_it(target_class, near):
    """obs_align's rigid T is close to the answer (CEM starts with a small sigma about it); action_align's symmetry
    is kept alone where the states confirm it and is only a start elsewhere (CEM searches from it as widely as from
    the identity)."""
    from geoadapt.optim.cem import CEM
    from geoadapt.trial.members import MemberFitter

    seen: list[bool] = []

    class Recording(CEM):
        def fit(self, adapter, context, budget):
            seen.append(context.prior_fitted)
            return super().fit(adapter, context, budget)

    config = TrialConfig(target_class=target_class, optimiser="cem", goal=BASE_GOALS[1], demo_timesteps=400,
                         selection="train", prior="rigid", iterations=1, optim={"population": 8})
    entries = [SimpleNamespace(policy=linear_base(), name="own", goal=BASE_GOALS[1], manifest={})]
    fitter = MemberFitter(config, entries, Recording(config.optim), None, [], None, None)
    _, prior, _ = fitter.fit(0, "own", hand_demos(mirrored_and_offset), None)
    assert prior is not None and seen == [near]


class _Evidence:
    """A member's state evidence, given by hand (what StateEvidence.score_of returns)."""

    def __init__(self, end: float) -> None:
        self.usable, self.end = True, end

    def score_of(self, a, b) -> dict[str, float]:
        return {"path": 0.1, "end": self.end, "score": 0.1 + self.end, "reference_success": 1.0}


class _Fitter:
    """A stand-in for the trial's MemberFitter: each member already fitted, its prior the exact map, its fit a
    distorted one whose training loss is given."""

    objective = ImitationLoss("nll")
    env_steps = iterations = 0

    def __init__(self, ends: list[float], losses: list[float]) -> None:
        self.ends, self.losses = ends, losses

    def fit_keeping_start(self, index, label, demos):
        adapter = build_adapter("action_align", [linear_base()], 0, task="cargoal")
        identity = adapter.get_flat().clone()
        start = adapter.action_map_flat(torch.diag(torch.tensor([-1.0, 1.0, 1.0]))[None],
                                        torch.tensor([[0.1, 0.0, 0.0]]))[0]
        adapter.set_flat(start + 0.3)  # the optimiser's fit, away from the prior
        member = Member(index, label, adapter, FitResult(loss=self.losses[index]), identity)
        return member, {"sign_0": -1.0, "offset_0": 0.1, "loss": 1.0, "candidates": 2.0}, start

    def evidence(self, index, demos):
        return _Evidence(self.ends[index])


@pytest.mark.exact
@pytest.mark.parametrize("env,kept_as", [({"steer_gain": -1.0}, "prior"), ({}, "base")])
def test_the_member_whose_base_goes_where_the_demo_goes_is_kept_not_the_lowest_loss(env, kept_as):
    """Three members: the demo's goal is base 1's own (end 0.4 spreads), the others' hundreds away, and base 2's fit
    has the lowest training loss. Base 1 is kept, through its prior (the actuator symmetry) where the env changed
    and as it is where nothing did; the others keep their fits."""
    entries = [SimpleNamespace(name=f"b{i}") for i in range(3)]
    config = TrialConfig(target_class="action_align", optimiser="sgd", goal=BASE_GOALS[1], env=env)
    ensemble = StateSelection().choose(config, entries, [0, 1, 2], None,
                                       _Fitter(ends=[900.0, 0.4, 1200.0], losses=[0.9, 1.1, 0.7]))
    assert ensemble.best.label == "b1"
    assert ensemble.member_kept == {"b0": "fit", "b1": kept_as, "b2": "fit"}
    if kept_as == "prior":
        assert torch.allclose(ensemble.best.adapter.A, torch.diag(torch.tensor([-1.0, 1.0, 1.0])))
        assert torch.allclose(ensemble.best.adapter.b, torch.tensor([0.1, 0.0, 0.0]))
    else:
        assert torch.equal(ensemble.best.adapter.A, torch.eye(3)) and not ensemble.best.adapter.b.any()


@pytest.mark.exact
def test_where_no_base_goes_where_the_demo_goes_the_training_loss_chooses_among_the_fits():
    entries = [SimpleNamespace(name=f"b{i}") for i in range(3)]
    config = TrialConfig(target_class="action_align", optimiser="sgd", env={"steer_gain": -1.0})
    ensemble = StateSelection().choose(config, entries, [0, 1, 2], None,
                                       _Fitter(ends=[900.0, 40.0, 1200.0], losses=[0.9, 1.1, 0.7]))
    assert ensemble.best.label == "b2" and set(ensemble.member_kept.values()) == {"fit"}


@pytest.mark.exact
def test_action_aligns_prior_is_a_field_of_its_own_with_a_default():
    assert TrialConfig(target_class="action_align", optimiser="sgd").resolved()["prior"] == "rigid"
    with pytest.raises(ValueError, match="prior"):
        TrialConfig(target_class="action_align", optimiser="sgd", prior="states")


@pytest.mark.smoke
def test_a_mirrored_offset_steering_on_a_base_goal_keeps_that_bases_symmetry(tmp_path):
    goal = BASE_GOALS[1]
    result = run_trial({"target_class": "action_align", "optimiser": "sgd", "goal": goal, "demo_timesteps": 300,
                        "iterations": 3, "eval_episodes": 4, "env": {"steer_gain": -1.0, "steer_offset": 0.05}},
                       cache_dir=tmp_path)
    own = goal_name(goal)
    assert result.info["chosen_base"] == own and result.info["member_kept"][own] == "prior"
    assert result.info["member_priors"][own]["sign_0"] == -1.0
    assert result.metrics["eval/success_rate"] == 1.0


@pytest.mark.learning
@pytest.mark.parametrize("goal,offset", [(BASE_GOALS[0], 0.05), (BASE_GOALS[1], -0.03), (BASE_GOALS[2], 0.03)])
def test_action_alignment_drives_a_mirrored_offset_steering_on_every_base_goal(goal, offset, tmp_path):
    result = run_trial({"target_class": "action_align", "optimiser": "sgd", "goal": goal, "demo_timesteps": 500,
                        "seed": 1, "eval_episodes": 50, "env": {"steer_gain": -1.0, "steer_offset": offset}},
                       cache_dir=tmp_path)
    assert result.info["chosen_base"] == goal_name(goal) and result.metrics["eval/success_rate"] >= 0.9

"""Learning tests on the shipped base-policy store (the paper's claims): one-seed regression guards, then the
full bars (5 seeds, 100 evaluation episodes each). Every test here trains to a success threshold, so the whole
file is the ``learning`` tier (``pytest -m learning``; ``make test`` leaves it out)."""

from __future__ import annotations

import numpy as np
import pytest
from adapt_fixtures import one_thread  # noqa: F401 (autouse fixture)

from geoadapt.policies.store import load_store
from geoadapt.trial import run_trial

pytestmark = pytest.mark.learning

SEEDS = range(5)


@pytest.fixture(scope="module")
def store():
    return load_store()


def mean_success(store, seeds=SEEDS, **cfg) -> float:
    return float(np.mean([run_trial({**cfg, "seed": s}, bases=store).metrics["eval/success_rate"] for s in seeds]))


def test_action_realign_sgd_one_seed(store):
    """A regression guard on the shipped store (measured 0.93 for seed 0), not the paper's bar (below)."""
    result = run_trial({"target_class": "action_realign", "optimiser": "sgd", "demo_timesteps": 2000, "seed": 0},
                       bases=store)
    assert result.metrics["eval/success_rate"] >= 0.85
    assert result.info["chosen_base"] in {b.name for b in store}


def test_obs_align_cem_one_seed_finds_each_bases_rigid_re_alignment(store):
    """The rigid prior aligns every base with the exact rotation of its goal onto the target (the target is the
    base goals turned by -45, 45 and 135 degrees); the trial then succeeds (measured 0.97 for seed 1)."""
    result = run_trial({"target_class": "obs_align", "optimiser": "cem", "demo_timesteps": 2000, "seed": 1},
                       bases=store)
    exact = {"goal_30_0": -45.0, "goal_0_30": 45.0, "goal_m30_0": 135.0}
    found = {name: prior["theta_deg"] for name, prior in result.info["member_priors"].items()}
    assert found.keys() == exact.keys()
    assert all(abs(found[n] - exact[n]) < 5.0 for n in exact), found
    assert result.metrics["eval/success_rate"] >= 0.9


def test_soft_switching_from_dart_demos_one_seed(store):
    """W learned from the demos alone drives to the target: the posterior of each base's executed action on
    noise-injected demos (measured 1.00 for seed 1; 0.22 mean before, from clean demos and the censored
    posterior)."""
    result = run_trial({"target_class": "soft_switch", "optimiser": "bc", "demo_timesteps": 2000, "seed": 1},
                       bases=store)
    assert result.info["demo_noise"] == 0.5
    assert result.metrics["eval/success_rate"] >= 0.9
    assert result.metrics["eval/switch_rate"] > 0.0  # it does switch: no single base reaches the target


def test_identity_adapters_fail_and_alignment_beats_them(store):
    """The untrained (identity) adapter drives to its base goal, not the target; the same class aligned on 2,000
    demo timesteps reaches the target, on the same evaluation episodes (measured 0.00 and 1.00 for seed 0)."""
    same = {"target_class": "action_realign", "optimiser": "sgd", "seed": 0, "eval_episodes": 20}
    identity = run_trial({**same, "demo_timesteps": 64, "iterations": 1}, bases=store).metrics["eval/success_rate"]
    aligned = run_trial({**same, "demo_timesteps": 2000}, bases=store).metrics["eval/success_rate"]
    assert identity <= 0.2, identity
    assert aligned >= 0.85 and aligned - identity >= 0.6, (identity, aligned)


@pytest.mark.parametrize("target_class,optimiser", [("obs_align", "cem"), ("action_realign", "sgd")])
def test_paper_bar_2000_demos(store, target_class, optimiser):
    assert mean_success(store, target_class=target_class, optimiser=optimiser, demo_timesteps=2000) >= 0.9


@pytest.mark.parametrize("target_class,optimiser,demos", [("obs_align", "cem", 250), ("action_realign", "sgd", 1000)])
def test_fewest_demos_measured_at_the_bar(store, target_class, optimiser, demos):
    """The lowest demo counts of {250, 500, 1000, 2000} measured at >= 90% on the 5-seed mean."""
    assert mean_success(store, target_class=target_class, optimiser=optimiser, demo_timesteps=demos) >= 0.9


def test_hard_switching_switch_rate_falls_with_epsilon(store):
    rates, success = [], []
    for eps in (0.0, 0.1, 0.2, 0.4):
        runs = [run_trial({"target_class": "hard_switch", "optimiser": "bc", "alpha": 0.9, "epsilon": eps,
                           "seed": s}, bases=store).metrics for s in SEEDS]
        rates.append(np.mean([m["eval/switch_rate"] for m in runs]))
        success.append(np.mean([m["eval/success_rate"] for m in runs]))
    assert all(a > b for a, b in zip(rates, rates[1:], strict=False)), rates
    assert success[-1] >= success[0] - 0.05, success
    assert success[0] >= 0.9, success  # and switching from demos succeeds (0.224 before DART demos)

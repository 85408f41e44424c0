"""The rigid prior of observation alignment: it recovers a known rigid re-alignment from demo actions alone."""

from __future__ import annotations

import math

import pytest
import torch
from adapt_fixtures import one_thread, random_base, random_entries, random_obs  # noqa: F401 (autouse fixture)

from geoadapt.adapters import build_adapter
from geoadapt.adapters.rigid import fit_rigid_prior, rigid_affine
from geoadapt.losses import DemoBatch, ImitationLoss
from geoadapt.tasks.cargoal import CarGoal
from geoadapt.trial import TrialConfig, run_trial


def _batch_acting_under(adapter, theta: float, shift: tuple[float, float], n: int = 600) -> DemoBatch:
    """Demo actions that the base takes on rigidly moved states: what an exact re-alignment would do."""
    obs = random_obs(n, seed=3)
    obs[:, 2:4] = torch.nn.functional.normalize(obs[:, 2:4], dim=1)  # headings are unit vectors
    a, b = rigid_affine(torch.tensor([[theta, *shift]]), CarGoal.obs_dim, CarGoal.geometry)
    with torch.no_grad():
        actions = adapter.base(obs @ a[0].T + b[0]).clamp(torch.tensor([-1.0, 0.0, 0.0]), torch.tensor(1.0))
    nxt = torch.zeros(n, dtype=torch.bool)
    return DemoBatch(obs, actions, obs, nxt)


@pytest.mark.exact
@pytest.mark.parametrize("theta,shift", [(2.4, (0.0, 0.0)), (-0.8, (2.0, -1.5))])
@pytest.mark.exact
def test_rigid_prior_recovers_a_known_rigid_motion(theta, shift):
    adapter = build_adapter("obs_align", [random_base(5)], 0)
    batch = _batch_acting_under(adapter, theta, shift)
    objective = ImitationLoss("mse_executed")
    with torch.no_grad():
        start = float(objective(adapter, batch))
    prior = fit_rigid_prior(adapter, objective, batch, torch.Generator().manual_seed(0), CarGoal.geometry)
    assert math.remainder(prior.theta - theta, 2 * math.pi) == pytest.approx(0.0, abs=0.03)
    assert prior.shift == pytest.approx(shift, abs=0.3)
    assert prior.loss < 0.01 * start
    with torch.no_grad():  # the adapter holds the rigid T it found
        assert float(objective(adapter, batch)) == pytest.approx(prior.loss)
        a, b = rigid_affine(torch.tensor([[prior.theta, *prior.shift]]), CarGoal.obs_dim, CarGoal.geometry)
        torch.testing.assert_close(adapter.A, a[0])
        torch.testing.assert_close(adapter.b, b[0])


@pytest.mark.exact
def test_rigid_prior_is_deterministic():
    found = []
    for _ in range(2):
        adapter = build_adapter("obs_align", [random_base(5)], 0)
        found.append(fit_rigid_prior(adapter, ImitationLoss("mse_executed"), _batch_acting_under(adapter, 1.0, (1, 1)),
                                     torch.Generator().manual_seed(7), CarGoal.geometry))
    assert found[0] == found[1]


def _tiny(**fields):
    return TrialConfig(target_class="obs_align", optimiser="cem", demo_timesteps=130, iterations=2, eval_episodes=2,
                       optim={"population": 8}, **fields)


@pytest.mark.smoke
def test_trial_records_the_rigid_motion_of_every_member_and_identity_skips_it():
    entries = random_entries()
    rigid = run_trial(_tiny(), bases=entries)
    assert set(rigid.info["member_priors"]) == {e.name for e in entries}
    assert all(-180.0 <= p["theta_deg"] <= 180.0 for p in rigid.info["member_priors"].values())
    identity = run_trial(_tiny(prior="identity"), bases=entries)
    assert "member_priors" not in identity.info
    assert rigid.info["member_losses"] != identity.info["member_losses"]


@pytest.mark.exact
def test_prior_applies_to_the_alignments_with_a_prior_only():
    with pytest.raises(ValueError, match="prior applies to obs_align, action_align and obs_action_align only, not "
                                         "action_realign"):
        TrialConfig(target_class="action_realign", optimiser="cem", prior="rigid")
    with pytest.raises(ValueError, match="prior"):
        TrialConfig(target_class="obs_align", optimiser="cem", prior="rotation")

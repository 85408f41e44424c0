"""Selection by state evidence (``selection: states``, the default) on the shipped CarGoal store: on a base goal
with nothing shifted the member kept is that goal's own base, whatever the class; the evidence behind every choice
is in ``info``; from one expert episode the states prior drives to targets off the bases' goals."""

from __future__ import annotations

import math

import pytest

from geoadapt.goals import goal_name
from geoadapt.tasks import BASE_GOALS
from geoadapt.trial import TrialConfig, run_trial

GENERALISATION_TARGETS = [(15.0, 25.980762), (14.142136, -14.142136)]  # 60 deg at 30 m, -45 deg at 20 m


def _base_name(goal) -> str:
    return goal_name(goal)  # the store names each base after its goal


@pytest.mark.smoke
@pytest.mark.parametrize("target_class", ["action_align", "action_realign", "residual"])
def test_on_a_base_goal_the_evidence_keeps_that_goals_own_base(target_class, tmp_path):
    """The classes without an observation map see the demo's states as they are: the base whose own episodes end
    where the demo ends scores best, however the optimiser's few iterations went."""
    goal = BASE_GOALS[1]
    result = run_trial({"target_class": target_class, "optimiser": "sgd", "goal": goal, "demo_timesteps": 300,
                        "iterations": 2, "eval_episodes": 2}, cache_dir=tmp_path)
    evidence = result.info["member_evidence"]
    assert result.info["chosen_base"] == _base_name(goal)
    assert set(evidence) == {_base_name(g) for g in BASE_GOALS}
    own = evidence[_base_name(goal)]  # its ends: on the same goal circle as the demo's (about 1 in their units)
    assert own["end"] < 3.0 and all(own["score"] < e["score"] for k, e in evidence.items() if k != _base_name(goal))
    assert all(e["reference_success"] > 0.9 for e in evidence.values())


@pytest.mark.smoke
def test_the_states_prior_records_its_evidence_and_keeps_the_prior_over_a_worse_fit(tmp_path):
    result = run_trial({"target_class": "obs_align", "optimiser": "sgd", "demo_episodes": 1, "iterations": 3,
                        "eval_episodes": 2}, cache_dir=tmp_path)
    priors, evidence, kept = (result.info[k] for k in ("member_priors", "member_evidence", "member_kept"))
    assert all(p["from"] == "states" for p in priors.values())
    for label, e in evidence.items():
        assert kept[label] in ("prior", "fit")
        other = e.get("fit_score") if kept[label] == "prior" else e.get("prior_score")
        assert other is not None and e["score"] <= other  # the kept one has the better evidence
        assert e["end"] < 0.5  # the demo's end is carried onto the base's


@pytest.mark.smoke
def test_the_old_prior_and_selection_are_still_there_by_name(tmp_path):
    config = TrialConfig(target_class="obs_align", optimiser="sgd", demo_episodes=1, iterations=3, eval_episodes=2,
                         prior="rigid", selection="train")
    result = run_trial(config, cache_dir=tmp_path)
    assert "member_evidence" not in result.info
    assert all("from" not in p for p in result.info["member_priors"].values())
    assert result.info["chosen_base"] == min(result.info["member_losses"], key=result.info["member_losses"].get)


@pytest.mark.learning
@pytest.mark.parametrize("goal", GENERALISATION_TARGETS)
def test_one_expert_episode_drives_to_a_target_off_the_bases_goals(goal, tmp_path):
    successes = [run_trial({"target_class": "obs_align", "optimiser": "cem", "goal": goal, "demo_episodes": 1,
                            "seed": seed, "eval_episodes": 50}, cache_dir=tmp_path).metrics["eval/success_rate"]
                 for seed in range(3)]
    assert sum(successes) / len(successes) >= 0.9, successes


@pytest.mark.learning
@pytest.mark.parametrize("target_class,optimiser", [("action_align", "cem"), ("action_realign", "sgd")])
def test_on_a_base_goal_the_kept_member_drives_there(target_class, optimiser, tmp_path):
    result = run_trial({"target_class": target_class, "optimiser": optimiser, "goal": BASE_GOALS[1],
                        "demo_timesteps": 500, "seed": 0, "eval_episodes": 50}, cache_dir=tmp_path)
    assert result.info["chosen_base"] == _base_name(BASE_GOALS[1])
    assert result.metrics["eval/success_rate"] >= 0.95 and math.isfinite(result.metrics["train/loss"])


@pytest.mark.smoke
def test_a_base_that_already_goes_where_the_demo_goes_is_kept_as_it_is_unless_the_dynamics_changed(tmp_path):
    """On a base's own goal, nothing shifted, a class that maps no observations keeps that base unadapted
    ("base"); under changed dynamics (mirrored steering) action alignment keeps its prior there, the actuator
    symmetry the demo's actions show ("prior"), and without a prior the fit, as the states cannot show that change."""
    from geoadapt.adapters import build_adapter
    from geoadapt.policies.store import load_store

    config = {"target_class": "action_align", "optimiser": "sgd", "goal": BASE_GOALS[1], "demo_timesteps": 300,
              "iterations": 3, "eval_episodes": 2}
    nominal = run_trial(config, cache_dir=tmp_path)
    own = _base_name(BASE_GOALS[1])
    assert nominal.info["member_kept"] == {_base_name(g): "base" if _base_name(g) == own else "fit"
                                           for g in BASE_GOALS}
    entries = load_store(TrialConfig(**config).store)
    identity = build_adapter("action_align", [e.policy for e in entries], nominal.info["chosen_base_index"])
    assert all((nominal.adapter_state[k] == v.detach().numpy()).all() for k, v in identity.state_dict().items())
    mirrored = run_trial({**config, "env": {"steer_gain": -1.0}}, cache_dir=tmp_path)
    assert mirrored.info["member_kept"][own] == "prior" and mirrored.info["chosen_base"] == own
    without = run_trial({**config, "env": {"steer_gain": -1.0}, "prior": "identity"}, cache_dir=tmp_path)
    assert own not in without.info.get("member_kept", {})


@pytest.mark.smoke
def test_where_no_base_goes_where_the_demo_goes_the_training_loss_chooses_a_class_without_an_observation_map(tmp_path):
    result = run_trial({"target_class": "action_realign", "optimiser": "sgd", "demo_timesteps": 300, "iterations": 3,
                        "eval_episodes": 2}, cache_dir=tmp_path)  # the default target: no base's goal
    losses = result.info["member_losses"]
    assert "member_kept" not in result.info and result.info["chosen_base"] == min(losses, key=losses.get)
    assert all(e["end"] > 4.0 for e in result.info["member_evidence"].values())

"""Learning from one or two demonstrations: demo sets sized in whole episodes, and model selection on held-out
demo episodes (the member, and whether the optimiser's fit beats the class's prior alone)."""

from __future__ import annotations

import numpy as np
import pytest
from adapt_fixtures import one_thread  # noqa: F401 (autouse fixture)

from geoadapt.demos import fold_demos, generate_demos, split_demos
from geoadapt.tasks import TARGET_GOAL
from geoadapt.trial import TrialConfig, run_trial


@pytest.mark.exact
def test_a_demo_set_splits_by_episodes_or_by_time_for_one_episode():
    demos = generate_demos(TARGET_GOAL, None, 3, episodes=4)
    fit, held = split_demos(demos)
    assert (fit.num_episodes, held.num_episodes) == (3, 1) and len(fit) + len(held) == len(demos)
    assert np.array_equal(np.concatenate([fit.obs, held.obs]), demos.obs)
    assert held.episode[0] == 0 and held.terminated[-1] == demos.terminated[-1]
    one = generate_demos(TARGET_GOAL, None, 3, episodes=1)
    fit, held = split_demos(one)
    assert fit.num_episodes == held.num_episodes == 1 and len(held) == round(0.25 * len(one))
    assert fit.truncated[-1] and not fit.terminated[-1]  # the fit part of the episode ends in a cut
    assert held.terminated[-1]


@pytest.mark.exact
def test_episodes_are_the_same_stream_as_their_timesteps():
    by_episodes = generate_demos(TARGET_GOAL, None, 7, episodes=2)
    by_steps = generate_demos(TARGET_GOAL, len(by_episodes), 7)
    assert by_episodes.num_episodes == 2 and np.array_equal(by_episodes.obs, by_steps.obs)
    assert np.array_equal(by_episodes.actions, by_steps.actions)


@pytest.mark.smoke
def test_a_trial_from_two_demonstrations_with_held_out_selection(tmp_path):
    config = TrialConfig(target_class="obs_align", optimiser="sgd", demo_episodes=2, selection="held_out",
                         iterations=20, eval_episodes=10)
    assert config.resolved()["demo_timesteps"] is None and config.resolved()["demo_episodes"] == 2
    result = run_trial(config, cache_dir=tmp_path)
    m, info = result.metrics, result.info
    assert m["data/demo_episodes"] == 2 and m["data/demo_timesteps"] == len(
        generate_demos(TARGET_GOAL, None, 0, episodes=2))
    assert set(info["member_kept"]) == set(info["member_losses"]) and set(info["member_kept"].values()) <= {
        "fit", "prior"}
    # the member kept is the one of lowest held-out loss
    assert info["chosen_base"] == min(info["member_losses"], key=info["member_losses"].get)
    with pytest.raises(ValueError, match="demo_episodes must be >= 1"):
        TrialConfig(target_class="obs_align", optimiser="sgd", demo_episodes=0)
    ppo = TrialConfig(target_class="scratch", optimiser="ppo", demo_episodes=2)
    assert not ppo.uses_demos  # an optimiser that learns from no demos builds none


@pytest.mark.smoke
def test_demo_episodes_with_demo_timesteps_and_zero_episodes_are_one_line_and_exit_2(capsys):
    from geoadapt.cli import main

    with pytest.raises(ValueError, match="give demo_episodes or demo_timesteps, not both"):
        TrialConfig(target_class="obs_align", optimiser="sgd", demo_episodes=2, demo_timesteps=500)
    base = ["adapt", "--target-class", "obs_align", "--optimiser", "sgd"]
    assert main([*base, "--demo-episodes", "2", "--demo-timesteps", "500"]) == 2
    err = capsys.readouterr().err.strip()
    assert "not both" in err and len(err.splitlines()) == 1
    with pytest.raises(SystemExit) as exit_info:
        main([*base, "--demo-episodes", "0"])
    assert exit_info.value.code == 2 and "positive integer" in capsys.readouterr().err


@pytest.mark.smoke
def test_held_out_episodes_choose_the_member_and_every_demo_fits_it(tmp_path, monkeypatch):
    import geoadapt.trial.members as trial

    sizes = []
    prepare = trial._prepare

    def spy(adapter, objective, demos, config, evidence=None):
        sizes.append(len(demos))
        return prepare(adapter, objective, demos, config, evidence)

    monkeypatch.setattr(trial, "_prepare", spy)
    config = TrialConfig(target_class="obs_align", optimiser="sgd", demo_episodes=4, selection="held_out",
                         iterations=5, eval_episodes=5)
    result = run_trial(config, cache_dir=tmp_path)
    demos = generate_demos(TARGET_GOAL, None, 0, episodes=4)
    fit, _ = split_demos(demos)
    assert sizes == [len(fit)] * 3 + [len(demos)]  # three members on the fit split, then the chosen one on all
    assert result.metrics["train/iterations"] == (3 + (result.info["member_kept"][result.info["chosen_base"]]
                                                       == "fit")) * 5


@pytest.mark.exact
def test_folds_hold_every_episode_out_once_and_one_episode_its_last_quarter():
    demos = generate_demos(TARGET_GOAL, None, 3, episodes=7)
    folds = fold_demos(demos)
    assert [held.num_episodes for _, held in folds] == [2, 2, 2, 1]  # episodes 0-1, 2-3, 4-5, 6
    assert [fit.num_episodes for fit, _ in folds] == [5, 5, 5, 6]
    assert np.array_equal(np.concatenate([held.obs for _, held in folds]), demos.obs)
    assert all(len(fit) + len(held) == len(demos) for fit, held in folds)
    assert [f.num_episodes for _, f in fold_demos(generate_demos(TARGET_GOAL, None, 3, episodes=2))] == [1, 1]
    one = generate_demos(TARGET_GOAL, None, 3, episodes=1)
    ((fit, held),) = fold_demos(one)  # one episode: held_out's split, its last quarter
    split = split_demos(one)
    assert np.array_equal(fit.obs, split[0].obs) and np.array_equal(held.obs, split[1].obs)


@pytest.mark.smoke
def test_cross_validation_fits_every_member_on_every_fold_then_the_chosen_one_on_all(tmp_path, monkeypatch):
    import geoadapt.trial.members as trial

    sizes, scores = [], []
    prepare, score = trial._prepare, trial.held_out_scores

    def spy(adapter, objective, demos, config, evidence=None):
        sizes.append(len(demos))
        return prepare(adapter, objective, demos, config, evidence)

    def scored(adapter, objective, held, at_prior):
        scores.append((len(held), *score(adapter, objective, held, at_prior)))
        return scores[-1][1:]

    monkeypatch.setattr(trial, "_prepare", spy)
    monkeypatch.setattr(trial, "held_out_scores", scored)
    config = TrialConfig(target_class="obs_align", optimiser="sgd", demo_episodes=3, selection="cross_val",
                         iterations=5, eval_episodes=5)
    result = run_trial(config, cache_dir=tmp_path)
    demos = generate_demos(TARGET_GOAL, None, 0, episodes=3)
    folds = fold_demos(demos)
    assert len(folds) == 3
    assert sizes == [len(fit) for fit, _ in folds] * 3 + [len(demos)]  # 3 members x 3 folds, then the chosen one
    kept, chosen = result.info["member_kept"], result.info["chosen_base"]
    names = list(result.info["member_losses"])  # the members in the order they were fitted
    sums = []  # per member: (summed fit loss, summed prior loss) over its folds, weighted by held-out rows
    for m in range(3):
        rows = scores[3 * m:3 * m + 3]
        sums.append((sum(n * f for n, f, _ in rows), sum(n * p for n, _, p in rows)))
    best = min(range(3), key=lambda m: min(sums[m]))
    assert chosen == names[best]
    assert result.info["member_losses"][chosen] == pytest.approx(min(sums[best]) / len(demos))
    assert kept[chosen] == ("prior" if sums[best][1] <= sums[best][0] else "fit")
    assert result.metrics["train/iterations"] == (9 + (kept[chosen] == "fit")) * 5

"""One episode a person drove, and nothing else: a noisy, late-steering driver written here (not the package's
expert) drives CarGoal once to a goal no base was trained for; the episode is saved as a Minari dataset with
Minari's own ``create_dataset_from_buffers``; ``geoadapt adapt --demos minari:ID`` learns from it alone (no expert
is asked, the fit never sees the goal) and is scored at that goal.

Measured (docs/bring_your_own.md): ``pytest -m learning tests/test_recorded_driver.py``."""

from __future__ import annotations

import json

import gymnasium as gym
import pytest
from recordings import PERSON_GOAL, minari_dataset, person_episode

from geoadapt.envs import ENV_ID
from geoadapt.tasks import BASE_GOALS

pytestmark = pytest.mark.learning


def test_one_episode_a_person_drove_adapts_the_bases_to_a_new_goal(tmp_path, monkeypatch, cli_in_process):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    assert PERSON_GOAL not in BASE_GOALS
    episode = person_episode(PERSON_GOAL, seed=0)
    assert episode["terminations"][-1]  # the person got there
    minari_dataset("person/drive-v0", [episode], env=gym.make(ENV_ID, goal=PERSON_GOAL))
    rates = []
    for seed in (0, 1, 2):
        proc = cli_in_process(["adapt", "--target-class", "obs_align", "--optimiser", "cem", "--demos",
                               "minari:person/drive-v0", "--demo-episodes", "1", "--goal", "-15,20", "--seed",
                               str(seed), "--eval-episodes", "50", "--json"])
        assert proc.returncode == 0, proc.stderr
        doc = json.loads(proc.stdout)
        assert doc["data/demo_timesteps"] == len(episode["actions"]) and doc["data/env_steps"] == 0
        assert doc["demo_source"] == "minari:person/drive-v0" and doc["goal_from"] == "given"
        rates.append(doc["eval/success_rate"])
    print(json.dumps({"success_rate": rates, "demo_timesteps": len(episode["actions"])}))
    assert min(rates) >= 0.9, rates

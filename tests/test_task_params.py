"""A trial's task parameters: ``env`` for the demos, the training rollouts and the evaluation, ``eval_env`` for the
evaluation alone; validated against the task's parameter model, sweepable as ``env.NAME``, on the command line as
``--env KEY=VALUE``, part of the demo cache key and recorded as MLflow params."""

from __future__ import annotations

import json

import pytest
from adapt_fixtures import one_thread  # noqa: F401 (autouse fixture)

from geoadapt.cache import ArtifactCache
from geoadapt.cli import main
from geoadapt.sweep.tracking.mlflow_runs import flatten_params
from geoadapt.trial import TrialConfig, run_trial, trial_demos

pytestmark = pytest.mark.smoke

BASE = {"target_class": "obs_align", "optimiser": "sgd", "demo_timesteps": 100, "iterations": 2, "eval_episodes": 4}


def test_env_and_eval_env_are_validated_by_the_task_model():
    config = TrialConfig(**BASE, env={"friction": 0.3}, eval_env={"steer_gain": -1})
    assert config.env_kwargs == {"friction": 0.3}
    assert config.eval_kwargs == {"friction": 0.3, "steer_gain": -1}
    params = flatten_params(config.resolved())
    assert params["env.friction"] == "0.3" and params["eval_env.steer_gain"] == "-1"
    with pytest.raises(ValueError, match=r"env: unknown parameter 'frction' \(known: .*friction"):
        TrialConfig(**BASE, env={"frction": 0.3})
    with pytest.raises(ValueError, match="eval_env: parameter 'mass' should be greater than 0"):
        TrialConfig(**BASE, eval_env={"mass": -1})


def test_env_reaches_the_demos_and_eval_env_the_evaluation_alone(tmp_path):
    cache = ArtifactCache(tmp_path)
    plain = trial_demos(TrialConfig(**BASE), cache)
    heavy = trial_demos(TrialConfig(**BASE, env={"mass": 2500}), cache)
    mirrored = trial_demos(TrialConfig(**BASE, env={"steer_gain": -1}), cache)
    evaluated_elsewhere = trial_demos(TrialConfig(**BASE, eval_env={"steer_gain": -1}), cache)
    assert (plain.obs != heavy.obs).any()  # the demos were collected under the parameters (another cache key)
    # the expert knows the mirrored steering: it commands the opposite steer and drives the same path
    assert (mirrored.obs == plain.obs).all() and (mirrored.actions[:, 0] == -plain.actions[:, 0]).all()
    assert (plain.obs == evaluated_elsewhere.obs).all()  # eval_env leaves the demos alone
    seen = []

    def evaluator(actor, goal, episodes, task, **env):
        seen.append(env)
        return {"eval/success_rate": 0.0, "eval/mean_return": 0.0, "eval/switch_rate": 0.0,
                "eval/mean_episode_length": 1.0, "eval/episodes": episodes}

    run_trial(TrialConfig(**BASE, env={"friction": 0.5}, eval_env={"mass": 2000}), evaluator=evaluator,
              cache_dir=tmp_path)
    assert seen == [{"friction": 0.5, "mass": 2000}]


def test_a_tighter_time_limit_cuts_online_training_and_the_evaluation(tmp_path):
    result = run_trial(TrialConfig(target_class="scratch", optimiser="ppo", demo_timesteps=0, env_steps=256,
                                   eval_episodes=3, env={"max_episode_steps": 5},
                                   optim={"num_envs": 4, "num_steps": 16, "epochs": 1}), cache_dir=tmp_path)
    assert result.metrics["eval/mean_episode_length"] <= 5


def test_the_command_line_takes_env_and_refuses_an_unknown_parameter(tmp_path, capsys):
    assert main(["adapt", "--target-class", "obs_align", "--optimiser", "sgd", "--demo-timesteps", "100",
                 "--iterations", "2", "--eval-episodes", "4", "--env", "friction=0.5", "--eval-env",
                 "steer_gain=-1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["config"]["env"] == {"friction": 0.5} and doc["config"]["eval_env"] == {"steer_gain": -1}
    out = tmp_path / "d.npz"
    assert main(["demos", "--goal", "30,0", "--timesteps", "10", "--out", str(out), "--env", "frction=1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--env: unknown parameter 'frction'" in err and len(err.splitlines()) == 1 and not out.exists()
    assert main(["adapt", "--target-class", "obs_align", "--optimiser", "sgd", "--eval-env", "mass=-3"]) == 2
    assert "--eval-env: parameter 'mass' should be greater than 0" in capsys.readouterr().err


def test_env_parameters_are_sweep_axes(tmp_path, capsys):
    spec = tmp_path / "dyn.yaml"
    spec.write_text("name: dyn\nfixed: {target_class: obs_align, optimiser: sgd, demo_timesteps: 100, "
                    "env: {mass: 1500}}\nspace:\n  env.friction: {grid: [0.3, 1.0]}\n"
                    "  eval_env.steer_gain: {grid: [1, -1]}\n")
    assert main(["sweep", "run", str(spec), "--dry-run"]) == 0
    plan = json.loads(capsys.readouterr().out)
    assert plan["trials"] == 4
    envs = sorted((c["config"]["env"]["friction"], c["config"]["eval_env"]["steer_gain"]) for c in plan["first"])
    assert envs == [(0.3, -1), (0.3, 1), (1.0, -1), (1.0, 1)]
    assert all(c["config"]["env"]["mass"] == 1500 for c in plan["first"])
    spec.write_text("name: dyn\nfixed: {target_class: obs_align, optimiser: sgd}\nspace:\n"
                    "  env.frction: {grid: [0.3, 1.0]}\n")
    assert main(["sweep", "run", str(spec), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "unknown parameter 'frction'" in err and len(err.strip().splitlines()) == 1

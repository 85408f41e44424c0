"""One trial: config validation, every applicable class x optimiser pair on a tiny budget, artifacts, CLI."""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys

import numpy as np
import pydantic
import pytest
from adapt_fixtures import one_thread, random_entries  # noqa: F401 (one_thread: autouse fixture)

from geoadapt.trial import TrialConfig, optimisers, pair_reason, run_trial, target_classes

PAIRS = [(c, o) for c, o in itertools.product(target_classes(), optimisers()) if pair_reason(c, o) is None]
TINY_OPTIM = {
    "cem": {"population": 16, "minibatch": 64},
    "awr": {"num_envs": 4, "num_steps": 16, "policy_steps": 3, "value_steps": 3},
    "ppo": {"num_envs": 4, "num_steps": 16, "epochs": 1},
}


@pytest.fixture(scope="module")
def entries():
    return random_entries(3)


def tiny(target_class: str, optimiser: str, **kw) -> dict:
    cfg = {"target_class": target_class, "optimiser": optimiser, "demo_timesteps": 0 if optimiser == "ppo" else 128,
           "iterations": 2, "env_steps": 192, "eval_episodes": 3, "optim": TINY_OPTIM.get(optimiser, {})}
    return {**cfg, **kw}


def fast_eval(actor, goal, episodes, task="cargoal"):
    """A short evaluation so smoke runs stay fast (random bases never reach the goal)."""
    from geoadapt.evaluation import evaluate

    return evaluate(actor, goal, episodes=episodes, max_episode_steps=40, task=task)


@pytest.mark.exact
def test_every_class_has_an_optimiser_and_only_scratch_cem_is_refused():
    refused = [(c, o) for c, o in itertools.product(target_classes(), optimisers()) if pair_reason(c, o)]
    assert refused == [("scratch", "cem")]


@pytest.mark.smoke
@pytest.mark.parametrize("target_class,optimiser", PAIRS)
def test_every_pair_runs_on_a_tiny_budget(target_class, optimiser, entries):
    seen: list[int] = []
    result = run_trial(tiny(target_class, optimiser), bases=entries, evaluator=fast_eval,
                       report=lambda m, step: seen.append(step))
    m = result.metrics
    for key in ("eval/success_rate", "eval/mean_return", "eval/switch_rate", "data/demo_timesteps",
                "data/env_steps", "train/loss", "time/wall_s"):
        assert key in m
    assert 0.0 <= m["eval/success_rate"] <= 1.0
    assert m["data/demo_timesteps"] == (0 if optimiser == "ppo" else 128)
    if optimiser in ("awr", "ppo"):
        assert 0 < m["data/env_steps"] <= 192  # split across ensemble members, whole rollouts
    else:
        assert m["data/env_steps"] == 0
    assert seen and seen == sorted(seen)
    single = target_class in ("obs_align", "action_align", "action_realign", "residual", "obs_action_align")
    assert (result.info["chosen_base"] in {"base0", "base1", "base2"}) if single else result.info["chosen_base"] is None
    assert result.adapter_state and result.info["n_trainable_params"] == sum(v.size for k, v in
                                                                           result.adapter_state.items()
                                                                           if "obs_norm" not in k)


@pytest.mark.smoke
def test_same_seed_same_numbers_and_ensemble_keeps_lowest_loss(entries):
    cfg = tiny("obs_align", "cem", iterations=3)
    a, b = run_trial(cfg, bases=entries, evaluator=fast_eval), run_trial(cfg, bases=entries, evaluator=fast_eval)
    drop = ("time/wall_s", "time/fit_s")
    same = {k: v for k, v in a.metrics.items() if k not in drop}
    assert same == {k: v for k, v in b.metrics.items() if k not in drop}
    assert all(np.array_equal(a.adapter_state[k], b.adapter_state[k]) for k in a.adapter_state)
    losses = a.info["member_losses"]
    assert a.info["chosen_base"] == min(losses, key=losses.get) and a.metrics["train/loss"] == min(losses.values())


@pytest.mark.smoke
def test_hard_switch_switch_rate_is_measured(entries):
    result = run_trial(tiny("hard_switch", "bc", epsilon=0.0), bases=entries)
    assert 0.0 <= result.metrics["eval/switch_rate"] <= 1.0
    assert result.info["epsilon"] == 0.0 and result.info["alpha"] == 0.9


@pytest.mark.exact
@pytest.mark.parametrize("fields,match", [
    ({"target_class": "nope"}, "unknown target class"),
    ({"optimiser": "adam"}, "unknown optimiser"),
    ({"target_class": "scratch", "optimiser": "cem"}, "does not apply"),
    ({"epsilon": 0.1}, "epsilon applies to hard_switch only"),
    ({"target_class": "hard_switch", "epsilon": 1.5}, "epsilon must be in"),
    ({"target_class": "soft_switch", "alpha": -0.1}, "alpha must be in"),
    ({"alpha": 0.5}, "alpha applies to soft_switch and hard_switch only, not obs_align"),
    ({"demo_timesteps": -1}, "demo_timesteps must be >= 0"),
    ({"demo_timesteps": 0}, "demo_timesteps must be > 0 for cem"),
    ({"optim": {"population": 1}}, "optim.population"),
    ({"optim": {"bogus": 1}}, "optim.bogus"),
    ({"colour": "red"}, "colour"),
])
@pytest.mark.exact
def test_bad_config_names_the_field(fields, match):
    with pytest.raises(pydantic.ValidationError, match=match):
        TrialConfig(**{"target_class": "obs_align", "optimiser": "cem", **fields})


@pytest.mark.smoke
def test_diverged_fit_reports_nan_and_returns(entries):
    result = run_trial(tiny("scratch", "bc", optim={"lr": 1e12}, iterations=30), bases=entries)
    assert result.info["diverged"] is True
    assert math.isnan(result.metrics["eval/success_rate"])


@pytest.mark.smoke
def test_a_diverged_trial_reports_the_metric_keys_of_a_normal_one(entries):
    """A seed group keeps only the keys every seed has: a diverged seed must not drop one for its group."""
    normal = run_trial(tiny("scratch", "bc"), bases=entries, evaluator=fast_eval)
    diverged = run_trial(tiny("scratch", "bc", optim={"lr": 1e12}, iterations=30), bases=entries,
                         evaluator=fast_eval)
    assert diverged.info["diverged"] and not normal.info["diverged"]
    assert set(diverged.metrics) == set(normal.metrics)
    evaluation = [k for k in normal.metrics if k.startswith("eval/")]
    assert "eval/mean_episode_length" in evaluation
    assert all(math.isnan(diverged.metrics[k]) for k in evaluation)
    assert all(math.isfinite(normal.metrics[k]) for k in evaluation)


@pytest.mark.exact
def test_resolved_config_records_the_values_a_trial_uses():
    hard = TrialConfig(target_class="hard_switch", optimiser="bc")
    used = hard.resolved()
    assert (used["epsilon"], used["alpha"], used["demo_noise"], used["prior"]) == (0.0, 0.9, 0.5, None)
    assert hard.defaulted() == ["demo_noise", "epsilon", "alpha"]
    assert hard.model_dump()["alpha"] is None  # the config itself keeps what was given
    obs = TrialConfig(target_class="obs_align", optimiser="cem").resolved()
    assert (obs["epsilon"], obs["alpha"], obs["demo_noise"], obs["prior"]) == (None, None, 0.0, "states")
    soft = TrialConfig(target_class="soft_switch", optimiser="sgd", alpha=0.3, demo_noise=0.1)
    assert (soft.resolved()["alpha"], soft.resolved()["demo_noise"], soft.resolved()["epsilon"]) == (0.3, 0.1, None)
    assert soft.defaulted() == []
    online = TrialConfig(target_class="hard_switch", optimiser="ppo", epsilon=0.2).resolved()
    assert (online["epsilon"], online["alpha"], online["demo_noise"]) == (0.2, 0.9, None)  # no demos: no noise


@pytest.mark.smoke
def test_resolved_values_are_what_the_trial_used(entries):
    config = TrialConfig(**tiny("hard_switch", "bc"))
    info = run_trial(config, bases=entries, evaluator=fast_eval).info
    used = config.resolved()
    assert (info["alpha"], info["epsilon"], info["demo_noise"]) == (used["alpha"], used["epsilon"], used["demo_noise"])


@pytest.mark.smoke
def test_a_sweep_trial_run_records_the_values_used_as_params(tmp_path):
    """The sweep's one MLflow writer logs ``resolved()`` (file-backed sqlite store, no server, no Ray started)."""
    from types import SimpleNamespace

    from mlflow.tracking import MlflowClient

    from geoadapt.sweep.spec import parse_spec
    from geoadapt.sweep.tracking.callback import TrackingCallback
    from geoadapt.sweep.tracking.mlflow_runs import SweepTracker

    loaded = parse_spec("name: s\nfixed: {target_class: hard_switch, optimiser: bc, demo_timesteps: 500}\n")
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    SweepTracker(tmp_path / "sweep", uri, "exp").start_sweep("s", "name: s\n", "hash", {})
    callback = TrackingCallback(str(tmp_path / "sweep"), loaded.spec.objective, loaded.plan, progress=False)
    callback.setup()
    trial = SimpleNamespace(trial_id="t0", config=loaded.plan.trials[0].to_tune())
    callback.on_trial_start(0, [trial], trial)
    callback.flush()  # the writes are made on the callback's tracking thread: wait for them
    key = loaded.plan.trials[0].key
    run = MlflowClient(tracking_uri=uri).get_run(callback.tracker.trial(key)["run_id"])
    params = run.data.params
    assert (params["alpha"], params["epsilon"], params["demo_noise"], params["prior"]) == ("0.9", "0.0", "0.5", "None")
    assert params["iterations"] == "1000" and params["base_policies"].endswith("base_policies")  # bc's, the shipped
    assert run.data.tags["geoadapt.defaulted"] == "demo_noise,epsilon,alpha,iterations,base_policies"
    callback.on_experiment_end([])


@pytest.mark.smoke
def test_artifacts(entries, tmp_path):
    result = run_trial(tiny("action_realign", "sgd"), bases=entries, evaluator=fast_eval, artifacts_dir=tmp_path)
    with np.load(tmp_path / "adapter.npz", allow_pickle=False) as z:
        assert set(z.files) == set(result.adapter_state) == {"A", "b"}
    doc = json.loads((tmp_path / "config.json").read_text())
    assert doc["config"]["target_class"] == "action_realign" and "eval/success_rate" in doc["metrics"]
    from PIL import Image

    with Image.open(tmp_path / "episode.gif") as gif:
        assert gif.n_frames > 1
    path = json.loads((tmp_path / "trajectory.json").read_text())
    assert len(path) > 1 and math.hypot(*path[0]) <= 3.0 + 1e-6  # starts in the start disc
    model = json.loads((tmp_path / "model.json").read_text())  # what the MLflow seam assembles a model from
    assert (model["obs_dim"], model["act_dim"]) == (8, 3) and not (tmp_path / "model").exists()
    assert not list(tmp_path.glob(".*tmp"))


@pytest.mark.smoke
@pytest.mark.parametrize("optimiser", ["cem", "sgd", "bc"])
def test_eval_every_reports_success_during_training(entries, optimiser):
    seen: list[tuple[int, dict]] = []
    cfg = tiny("hard_switch", optimiser, iterations=4, eval_every=2, train_eval_episodes=3, epsilon=0.1)
    run_trial(cfg, bases=entries, evaluator=fast_eval, report=lambda m, step: seen.append((step, m)))
    evaluated = [step for step, m in seen if "eval/success_rate" in m]
    assert evaluated == [2, 4]
    assert all("eval/switch_rate" in m for step, m in seen if step in evaluated)
    with pytest.raises(pydantic.ValidationError, match="eval_every"):
        TrialConfig(target_class="obs_align", optimiser="cem", eval_every=0)


@pytest.mark.smoke
@pytest.mark.parametrize("args,needle", [
    (["--target-class", "warp", "--optimiser", "cem"], "--target-class"),
    (["--target-class", "obs_align", "--optimiser", "newton"], "--optimiser"),
    (["--target-class", "hard_switch", "--optimiser", "bc", "--epsilon", "1.2"], "--epsilon"),
    (["--target-class", "soft_switch", "--optimiser", "bc", "--alpha", "-1"], "--alpha"),
    (["--target-class", "obs_align", "--optimiser", "cem", "--demo-timesteps", "-5"], "--demo-timesteps"),
    (["--target-class", "scratch", "--optimiser", "cem"], "does not apply"),
    (["--target-class", "obs_align", "--optimiser", "cem", "--epsilon", "0.1"], "epsilon"),
    (["--target-class", "obs_align", "--optimiser", "cem", "--optim", "population=2"], "optim.population"),
    (["--target-class", "obs_align", "--optimiser", "cem", "--base-policies", "/nonexistent/store"],
     "/nonexistent/store"),
])
@pytest.mark.smoke
def test_cli_bad_input_is_one_line_exit_2(args, needle, cli_in_process):
    proc = cli_in_process(["adapt", *args, "--json"])
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert proc.stdout == ""


@pytest.mark.smoke
def test_cli_prints_one_json_object_on_the_shipped_store(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "geoadapt.cli", "adapt", "--target-class", "action_realign",
                           "--optimiser", "sgd", "--demo-timesteps", "300", "--seed", "1", "--eval-episodes", "10",
                           "--artifacts", str(tmp_path), "--json"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1
    doc = json.loads(lines[0])
    for key in ("eval/success_rate", "eval/mean_return", "eval/switch_rate", "data/demo_timesteps", "data/env_steps",
                "time/wall_s", "chosen_base", "config"):
        assert key in doc
    assert doc["data/demo_timesteps"] == 300 and doc["config"]["seed"] == 1
    assert doc["chosen_base"].startswith("goal_")
    assert (tmp_path / "episode.gif").is_file()

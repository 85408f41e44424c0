"""The params a user groups a sweep's runs by in MLflow: every trial run records every env key any trial of the
sweep sets, with the value it used, and the resolved budgets instead of None; the config once as JSON, which the
report reads back; the report's best configuration chosen within a task condition."""

from __future__ import annotations

import json
import math

import pytest

from geoadapt.mlflow.run_config import RUN_CONFIG_PARAM, decode_run_config, encode_run_config, run_params
from geoadapt.sweep.tracking.params import UNSTATED_DEFAULT, sweep_env_keys, used_config


class _Entry:
    def __init__(self, **params):
        self.params = params


def _params(**extra):
    return {"task": "cargoal", "target_class": "obs_align", "optimiser": "cem", "iterations": None,
            "env_steps": None, "base_policies": None, "env": {}, "eval_env": {}, **extra}


@pytest.mark.exact
def test_a_nominal_trial_records_the_defaults_of_the_keys_other_trials_set():
    keys = sweep_env_keys([_Entry(**_params()), _Entry(**_params(env={"friction": 0.4})),
                           _Entry(**_params(eval_env={"start_radius": 15.0}))])
    assert keys == {"env": frozenset({"friction"}), "eval_env": frozenset({"start_radius"})}
    nominal, filled = used_config(_params(), keys)
    assert nominal["env"] == {"friction": 1.0} and nominal["eval_env"] == {"start_radius": 3.0}
    assert nominal["iterations"] == 30 and nominal["env_steps"] is None  # cem: 30 per member, no env steps
    assert nominal["base_policies"].endswith("base_policies")
    assert set(filled) == {"env.friction", "eval_env.start_radius", "iterations", "base_policies"}
    shifted, filled = used_config(_params(env={"friction": 0.4}, iterations=5), keys)
    # the evaluation ran with the trial's own env where eval_env leaves a key
    assert shifted["env"] == {"friction": 0.4} and shifted["eval_env"] == {"start_radius": 3.0}
    assert shifted["iterations"] == 5 and set(filled) == {"eval_env.start_radius", "base_policies"}
    ppo, _ = used_config(_params(target_class="scratch", optimiser="ppo"), keys)
    assert ppo["base_policies"] == "none" and ppo["env_steps"] == 200_000 and ppo["iterations"] > 0


@pytest.mark.exact
def test_a_key_the_task_states_no_default_of_is_recorded_as_default(monkeypatch):
    from geoadapt.tasks import get_task

    monkeypatch.setattr(type(get_task("cargoal")), "env_defaults", lambda self: {})
    config, _ = used_config(_params(), {"env": frozenset({"friction"}), "eval_env": frozenset()})
    assert config["env"] == {"friction": UNSTATED_DEFAULT}


@pytest.mark.exact
def test_the_run_config_round_trips_and_an_old_run_falls_back_to_its_params():
    config = {"goal": [21.2, 21.2], "env": {"friction": 0.4}, "epsilon": None, "seed": 3}
    params = {"goal": "21.2,21.2", "env.friction": "0.4", "epsilon": "None", "seed": "3",
              RUN_CONFIG_PARAM: encode_run_config(config)}
    assert decode_run_config(params) == config
    # what the report reads: the fields the run set, an unset one (None, an empty section) left out
    assert run_params(params) == {"goal": "21.2,21.2", "env.friction": "0.4", "seed": "3"}
    nested = {"adapter": {"epsilon": None}, "optim": {}, "env": {"friction": 0.4}, "seed": 3}
    assert run_params({RUN_CONFIG_PARAM: encode_run_config(nested)}) == {"env.friction": "0.4", "seed": "3"}
    old = {"seed": "3", "env": "{}", "epsilon": "None", "goal": ""}
    assert decode_run_config(old) is None and run_params(old) == {"seed": "3"}  # read as they were flattened
    assert run_params({**old, RUN_CONFIG_PARAM: "{not json"}) == {"seed": "3"}
    assert encode_run_config({"x": "y" * 7000}) is None  # beyond a param's limit: the flat params stand alone


@pytest.mark.exact
def test_the_best_configuration_is_chosen_within_each_task_condition():
    from geoadapt.report import SweepRuns, TrialRun, results_table

    def run(i, cls, lr, friction, rate):
        params = {"target_class": cls, "optimiser": "sgd", "demo_timesteps": "500", "seed": "0", "optim.lr": lr,
                  "env.friction": friction}
        return TrialRun(f"r{i}", f"t{i}", "FINISHED", params, {"eval/success_rate": rate, "eval/switch_rate": 0.0,
                                                              "data/demo_timesteps": 500.0},
                        defaulted=frozenset({"env.friction"} if friction == "1.0" else ()))

    trials = [run(0, "obs_align", "0.1", "1.0", 1.0), run(1, "obs_align", "0.01", "1.0", 0.6),
              run(2, "obs_align", "0.1", "0.4", 0.2), run(3, "obs_align", "0.01", "0.4", 0.5)]
    table = results_table(SweepRuns("cond", "1", [], trials))
    best = table.split("## Best configuration per target class")[1].split("##")[0]
    rows = [r for r in best.splitlines() if r.startswith("| obs_align")]
    assert "| class | task condition | best configuration |" in best
    assert len(rows) == 2  # one per condition, not the one friction the best run happened to have
    assert rows[0].startswith("| obs_align | nominal | demo_timesteps=500, optim.lr=0.1, optimiser=sgd | 1 | 1.000")
    assert rows[1].startswith("| obs_align | friction=0.4 | ") and "optim.lr=0.01" in rows[1] and "| 0.500" in rows[1]


@pytest.mark.integration
def test_search_runs_of_a_sweep_over_env_has_no_nan_in_a_swept_param(tmp_path):
    """A real (no-op) sweep over ``env`` and ``eval_env``: ``mlflow.search_runs`` of its trial runs has a value in
    every row of every swept param column, the value each trial ran with; the report reads the config back."""
    import mlflow

    from geoadapt.report import load_sweep_runs
    from geoadapt.sweep.run import run_sweep
    from geoadapt.sweep.spec import parse_spec

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    spec = parse_spec("name: envs\ntrial_fn: noop\nfixed: {target_class: obs_align, optimiser: cem}\nspace:\n"
                      "  env: {grid: [{}, {friction: 0.4}]}\n  eval_env: {grid: [{}, {start_radius: 15}]}\n"
                      "max_concurrent_trials: 2\ntracking: {experiment: envs}\n")
    out = run_sweep(spec, tracking_uri=uri, storage=tmp_path / "runs", progress=False)
    assert out.finished == 4
    mlflow.set_tracking_uri(uri)  # MLflow also exports it as MLFLOW_TRACKING_URI, for every later subprocess
    try:
        df = mlflow.search_runs(experiment_names=["envs"], filter_string="tags.`geoadapt.role` = 'trial'")
    finally:
        mlflow.set_tracking_uri(None)
    assert len(df) == 4
    for column in ("params.env.friction", "params.eval_env.start_radius", "params.iterations",
                   "params.base_policies", "params.target_class"):
        assert column in df and df[column].notna().all(), column
    rows = sorted(zip(df["params.env.friction"], df["params.eval_env.start_radius"], strict=True))
    assert rows == [("0.4", "15"), ("0.4", "3.0"), ("1.0", "15"), ("1.0", "3.0")]
    assert set(df["params.iterations"]) == {"30"} and "params.env" not in df  # no "{}" beside the keys
    configs = [json.loads(v) for v in df[f"params.{RUN_CONFIG_PARAM}"]]
    assert sorted(c["env"]["friction"] for c in configs) == [0.4, 0.4, 1.0, 1.0]
    runs = load_sweep_runs(mlflow.MlflowClient(uri), "envs")
    assert all(RUN_CONFIG_PARAM not in t.params and not math.isnan(t.number("env.friction")) for t in runs.trials)
    # a value filled in is no part of a task condition: the nominal trial is nominal, not "friction=1.0"
    conditions = {tuple(kv for kv in t.condition if kv[0] != "goal") for t in runs.trials}
    assert conditions == {(), (("env.friction", "0.4"),), (("eval_env.start_radius", "15"),),
                          (("env.friction", "0.4"), ("eval_env.start_radius", "15"))}

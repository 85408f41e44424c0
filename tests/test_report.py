"""``geoadapt report`` on MLflow runs: statistics against hand-computed values, every figure, missing runs listed."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from mlflow.tracking import MlflowClient

from geoadapt.report import demos_needed, load_sweep_runs, mean_ci, results_table, write_report
from geoadapt.stats import iqm


@pytest.mark.exact
def test_iqm_and_mean_ci_by_hand():
    assert iqm([0.0, 1.0, 2.0, 3.0]) == pytest.approx(1.5)  # middle two of four
    assert iqm([0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 100.0]) == pytest.approx(1.0)
    mean, lo, hi = mean_ci([0.8, 0.9, 1.0, 0.85, 0.95])
    assert mean == pytest.approx(0.9) and 0.8 <= lo < mean < hi <= 1.0
    assert mean_ci([0.7]) == (0.7, 0.7, 0.7)
    assert demos_needed([(250, 0.5, 0, 0, 5), (500, 0.91, 0, 0, 5), (1000, 0.89, 0, 0, 5)]) == 500
    assert demos_needed([(250, 0.5, 0, 0, 5)]) is None


def _log_trial(client, exp, parent, name, params, metrics, status="FINISHED", history=(), tags=None):
    run = client.create_run(exp, run_name=name, tags={"mlflow.parentRunId": parent, "geoadapt.role": "trial",
                                                      **(tags or {})})
    for k, v in params.items():
        client.log_param(run.info.run_id, k, v)
    for step, value in history:
        client.log_metric(run.info.run_id, "eval/success_rate", value, step=step)
    for k, v in metrics.items():
        client.log_metric(run.info.run_id, k, v, step=max(len(history) - 1, 0))
    client.set_terminated(run.info.run_id, status=status)
    return run.info.run_id


@pytest.fixture
def store(tmp_path, new_mlflow_store):
    uri = new_mlflow_store(tmp_path / "mlflow.db")
    client = MlflowClient(tracking_uri=uri)
    exp = client.create_experiment("rep", artifact_location=(tmp_path / "art").as_uri())
    parent = client.create_run(exp, run_name="rep", tags={"geoadapt.role": "sweep"}).info.run_id
    rates = {(250, 0): 0.6, (250, 1): 0.7, (2000, 0): 0.95, (2000, 1): 0.93}
    for (demos, seed), rate in rates.items():
        _log_trial(client, exp, parent, f"obs_align-cem-{demos}-{seed}",
                   {"target_class": "obs_align", "optimiser": "cem", "demo_timesteps": str(demos), "seed": str(seed),
                    "epsilon": "None", "goal": "21.2132,21.2132"},
                   {"eval/success_rate": rate, "eval/switch_rate": 0.0, "data/env_steps": 0.0})
    for eps, switch in ((0.0, 0.2), (0.2, 0.05)):
        for seed in (0, 1):
            _log_trial(client, exp, parent, f"hard-{eps}-{seed}",
                       {"target_class": "hard_switch", "optimiser": "sgd", "demo_timesteps": "2000",
                        "seed": str(seed), "epsilon": str(eps), "alpha": "0.9"},
                       {"eval/success_rate": 0.8, "eval/switch_rate": switch},
                       history=[(0, 0.1), (1, 0.5), (2, 0.8)])
    _log_trial(client, exp, parent, "scratch-ppo-0", {"target_class": "scratch", "optimiser": "ppo",
               "demo_timesteps": "0", "seed": "0"}, {"eval/success_rate": 0.9, "data/env_steps": 200000.0})
    _log_trial(client, exp, parent, "broken", {"target_class": "action_realign", "optimiser": "sgd",
               "demo_timesteps": "500", "seed": "0"}, {}, status="FAILED")
    client.set_terminated(parent)
    return uri, client, parent


@pytest.mark.exact
def test_table_from_runs(store):
    _, client, _ = store
    runs = load_sweep_runs(client, "rep")
    assert len(runs.trials) == 10 and len(runs.incomplete) == 1
    table = results_table(runs)
    assert "10 trial runs: 9 complete, 1 missing or incomplete." in table
    assert "| obs_align + cem | 250, 2000 | 0.65, 0.94 | 2, 2 | 2000 |" in table
    assert "| broken | FAILED | action_realign + sgd" in table
    assert "PPO from scratch (no demos): success 0.900" in table and "200,000 env steps" in table
    assert "| 0.2 | 0.9 | sgd | 2000 | 2 | 0.800 | 0.0500 |" in table


@pytest.mark.smoke
def test_report_command_writes_every_figure_and_logs_to_parent(store, tmp_path):
    uri, client, parent = store
    out = tmp_path / "report"
    proc = subprocess.run([sys.executable, "-m", "geoadapt.cli", "report", "--experiment", "rep", "--out", str(out),
                           "--tracking-uri", uri], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["incomplete"] == 1
    names = sorted(p.name for p in out.iterdir())
    assert names == ["fig1_sample_efficiency.png", "fig2_cargoal.png", "fig3_switching_training.png",
                     "fig4_switch_rate.png", "results.md"]  # one task condition: no Fig. 5
    from PIL import Image

    for name in names[:-1]:
        img = np.asarray(Image.open(out / name))
        assert img.shape[0] > 200 and img.std() > 10  # a real drawing, not a blank canvas
    logged = {a.path for a in client.list_artifacts(parent, "report")}
    assert "report/results.md" in logged and "report/fig1_sample_efficiency.png" in logged


@pytest.mark.smoke
def test_report_refuses_unknown_or_empty_experiment(store, tmp_path, capsys):
    from geoadapt.cli import main

    uri, client, _ = store
    client.create_experiment("empty", artifact_location=(tmp_path / "e").as_uri())
    for name, message in (("nope", "no MLflow experiment named"), ("empty", "has no trial runs")):
        code = main(["report", "--experiment", name, "--out", str(tmp_path / name), "--tracking-uri", uri])
        err = capsys.readouterr().err
        assert code == 2 and message in err and "Traceback" not in err
        assert len(err.strip().splitlines()) == 1
        assert not (tmp_path / name).exists()


@pytest.mark.smoke
def test_write_report_direct(store, tmp_path):
    _, client, _ = store
    summary = write_report(client, "rep", tmp_path / "r", log_to_parent=False)
    assert summary["complete"] == 9


@pytest.mark.exact
def test_best_configuration_shows_the_demo_timesteps_a_trial_used():
    from geoadapt.report import TrialRun, _fmt_config

    params = {"target_class": "scratch", "optimiser": "ppo", "demo_timesteps": "2000", "env_steps": "200000",
              "seed": "0"}
    ppo = TrialRun("r1", "scratch-ppo", "FINISHED", params, {"data/demo_timesteps": 0.0})
    assert "demo_timesteps" not in _fmt_config(ppo) and "env_steps=200000" in _fmt_config(ppo)
    bc = TrialRun("r2", "scratch-bc", "FINISHED", {**params, "optimiser": "bc", "demo_timesteps": "500"},
                  {"data/demo_timesteps": 500.0})
    assert "demo_timesteps=500" in _fmt_config(bc)


@pytest.mark.smoke
def test_table_is_the_same_whether_params_record_none_or_the_values_used(tmp_path, new_mlflow_store):
    """Runs logged when the params said None for a class default, and runs logged with the values used (and the
    tag naming the defaulted ones), give the same table: a configuration is shown as it was given."""
    from geoadapt.sweep.tracking.mlflow_runs import flatten_params
    from geoadapt.trial import TrialConfig

    trials = [("hard_switch", "sgd", {"epsilon": 0.1}, 0.8, 0.05), ("hard_switch", "sgd", {"alpha": 0.5}, 0.7, 0.2),
              ("soft_switch", "bc", {}, 0.9, 0.1), ("obs_align", "cem", {}, 0.95, 0.0),
              ("obs_align", "cem", {"prior": "identity"}, 0.5, 0.0), ("scratch", "ppo", {}, 0.6, 0.0)]
    tables = []
    for style in ("none", "used"):
        client = MlflowClient(tracking_uri=new_mlflow_store(tmp_path / f"{style}.db"))
        exp = client.create_experiment("same", artifact_location=(tmp_path / style).as_uri())
        parent = client.create_run(exp, run_name="same", tags={"geoadapt.role": "sweep"}).info.run_id
        for i, (cls, opt, given, rate, switch) in enumerate(trials):
            for seed in (0, 1):
                config = TrialConfig(target_class=cls, optimiser=opt, demo_timesteps=500, seed=seed, **given)
                params = config.model_dump(mode="json") if style == "none" else config.resolved()
                tags = {"geoadapt.defaulted": ",".join(config.defaulted())} if style == "used" else {}
                _log_trial(client, exp, parent, f"t{i}-{seed}", flatten_params(params),
                           {"eval/success_rate": rate + 0.01 * seed, "eval/switch_rate": switch,
                            "data/demo_timesteps": float(config.demo_steps), "data/env_steps": 0.0}, tags=tags)
        tables.append(results_table(load_sweep_runs(client, "same")))
    assert tables[0] == tables[1]
    assert "| hard_switch | demo_timesteps=500, epsilon=0.1, optimiser=sgd | 2 |" in tables[0]
    assert "| 0 | 0.5 | sgd | 500 | 2 | 0.705 | 0.2000 |" in tables[0] and "| 0.1 | 0.9 | sgd | 500 | 2 |" in tables[0]
    assert "PPO from scratch (no demos): success 0.605" in tables[0]


@pytest.mark.exact
def test_an_experiment_over_two_tasks_gets_a_table_per_task_never_pooled():
    from geoadapt.report import SweepRuns, TrialRun, results_table

    def run(i, task, rate):
        params = {"target_class": "obs_align", "optimiser": "cem", "demo_timesteps": "500", "seed": str(i % 2),
                  **({"task": task} if task else {})}
        return TrialRun(f"r{i}", f"t{i}", "FINISHED", params, {"eval/success_rate": rate, "eval/switch_rate": 0.0,
                                                              "data/demo_timesteps": 500.0, "data/env_steps": 0.0})

    trials = [run(0, None, 1.0), run(1, "cargoal", 0.9), run(2, "sawyer_reach", 0.2), run(3, "sawyer_reach", 0.4)]
    table = results_table(SweepRuns("mixed", "1", [], trials))
    car, arm = table.split("# Results: experiment `mixed`, task `sawyer_reach`")
    assert car.startswith("# Results: experiment `mixed`, task `cargoal`") and "2 trial runs" in car
    assert "| obs_align | demo_timesteps=500, optimiser=cem | 2 | 0.950" in car  # the run without a task is CarGoal's
    assert "2 trial runs" in arm and "| obs_align | demo_timesteps=500, optimiser=cem | 2 | 0.300" in arm
    one = results_table(SweepRuns("car", "1", [], trials[:2]))
    assert one.startswith("# Results: experiment `car`\n")  # one task: the table as it always was


@pytest.mark.exact
def test_an_honest_table_one_seed_has_no_interval_and_unlike_runs_stay_apart():
    """One seed prints no interval; runs that learn from env steps alone are ranked apart from those learning from
    demos; curves differing in a setting other than the demo size are separate rows; the ε table keeps demo sizes
    apart."""
    from geoadapt.report import SweepRuns, TrialRun, results_table

    def run(i, cls, opt, demos, rate, seed=0, **extra):
        params = {"target_class": cls, "optimiser": opt, "demo_timesteps": str(demos), "seed": str(seed),
                  **{k: str(v) for k, v in extra.items()}}
        return TrialRun(f"r{i}", f"t{i}", "FINISHED", params, {
            "eval/success_rate": rate, "eval/switch_rate": 0.1, "data/demo_timesteps": float(demos),
            "data/env_steps": 0.0 if opt != "ppo" else 1000.0})

    trials = [run(0, "scratch", "sgd", 500, 0.4), run(1, "scratch", "ppo", 0, 1.0),
              run(2, "hard_switch", "bc", 500, 0.5, epsilon=0.1), run(3, "hard_switch", "bc", 500, 0.9, epsilon=0.3),
              run(4, "hard_switch", "bc", 2000, 0.7, epsilon=0.1), run(5, "hard_switch", "ppo", 2000, 0.2, epsilon=0.1)]
    table = results_table(SweepRuns("honest", "1", [], trials))
    best, online = table.split("## Learning from the target's reward alone (env steps, no demos)")
    assert "| scratch | demo_timesteps=500, optimiser=sgd | 1 | 0.400 (1 seed: no interval) |" in best
    assert "| scratch | optimiser=ppo | 1 | 1.000 (1 seed: no interval) |" in online
    assert "| hard_switch + bc (epsilon=0.1) | 500, 2000 | 0.50, 0.70 | 1, 1 | not reached |" in table
    assert "| hard_switch + bc (epsilon=0.3) | 500 | 0.90 | 1 | 500 |" in table
    assert "| 0.1 | 0.9 | bc | 500 | 1 | 0.500 |" in table and "| 0.1 | 0.9 | bc | 2000 | 1 | 0.700 |" in table
    assert "| 0.1 | 0.9 | ppo | none (1,000 env steps) | 1 | 0.200 |" in table  # not the demo size it never used


@pytest.mark.exact
def test_which_method_to_trust_probability_of_improvement_and_iqm_difference():
    from geoadapt.report import SweepRuns, TrialRun, results_table
    from geoadapt.stats import compare, probability_of_improvement

    assert probability_of_improvement([1.0, 0.9], [0.5, 0.9]) == pytest.approx((1 + 0.5 + 1 + 1) / 4)
    c = compare([1.0, 1.0, 0.9, 1.0], [0.2, 0.3, 0.1, 0.2])
    assert c["poi"] == 1.0 and c["poi_low"] == 1.0 and c["iqm_diff"] == pytest.approx(0.8)
    assert c["iqm_diff_low"] > 0.5 and c["iqm_diff_high"] < 1.0
    assert compare([0.1, 0.2], [0.1, 0.2], seed=1) == compare([0.1, 0.2], [0.1, 0.2], seed=1)  # seeded
    with pytest.raises(ValueError, match="n = 1"):
        compare([0.5], [0.4, 0.3])

    def run(i, cls, rate, seed):
        return TrialRun(f"r{i}", f"t{i}", "FINISHED", {"target_class": cls, "optimiser": "sgd", "demo_timesteps": "500",
                                                      "seed": str(seed)},
                        {"eval/success_rate": rate, "eval/switch_rate": 0.0, "data/demo_timesteps": 500.0})

    trials = [run(0, "obs_align", 1.0, 0), run(1, "obs_align", 0.9, 1), run(2, "scratch", 0.5, 0),
              run(3, "scratch", 0.6, 1), run(4, "residual", 0.7, 0)]
    table = results_table(SweepRuns("trust", "1", [], trials))
    assert "| 500 | obs_align + sgd | scratch + sgd | 1.00 [1.00, 1.00] | +0.400 [+0.300, +0.500] |" in table
    assert "Not compared (n = 1, no interval): residual + sgd at 500." in table


@pytest.mark.exact
def test_an_experiment_over_task_conditions_compares_methods_on_the_same_task_only(tmp_path):
    """Runs over several goals and env settings: the needed table keeps goals apart, the table by task condition
    has each method on each task, geometry is set against learning from scratch per task and demo size, the trust
    table pairs methods on one task only, PPO from scratch is no pooled line, and Fig. 5 has a panel per task."""
    from geoadapt.report import SweepRuns, TrialRun, fig_generalisation, results_table

    def run(i, cls, opt, goal, rate, seed, env=None, episodes=2):
        params = {"target_class": cls, "optimiser": opt, "goal": goal, "seed": str(seed), "demo_timesteps": "None",
                  "demo_episodes": str(episodes) if opt != "ppo" else "None",
                  **{f"env.{k}": str(v) for k, v in (env or {}).items()}}
        return TrialRun(f"r{i}", f"t{i}", "FINISHED", params, {
            "eval/success_rate": rate, "data/demo_timesteps": 90.0 if opt != "ppo" else 0.0,
            "data/env_steps": 0.0 if opt != "ppo" else 1000.0})

    trials, i = [], 0
    for goal, env, geo, bc, ppo in (("15.0,26.0", None, (0.9, 1.0), (0.1, 0.3), (0.8, 0.6)),
                                    ("15.0,26.0", {"steer_gain": -1}, (0.2, 0.4), (0.5, 0.7), (0.1, 0.3)),
                                    ("14.0,-14.0", None, (1.0, 0.8), (0.2, 0.2), (1.0, 1.0))):
        for seed in range(2):
            trials += [run(i, "obs_align", "cem", goal, geo[seed], seed, env), run(i + 1, "scratch", "bc", goal,
                                                                                   bc[seed], seed, env),
                       run(i + 2, "scratch", "ppo", goal, ppo[seed], seed, env)]
            i += 3
    table = results_table(SweepRuns("conditions", "1", [], trials))
    # the needed table: one row per goal and env, never pooled over them
    assert "| obs_align + cem (episodes) (env.steer_gain=-1, goal=15.0,26.0) | 2 | 0.30 | 2 | not reached |" in table
    assert "| obs_align + cem (episodes) (goal=14.0,-14.0) | 2 | 0.90 | 2 | 2 |" in table
    # by task condition: each method on each task, PPO under "no demos"
    assert "| goal (15, 26); steer_gain=-1 | obs_align + cem (episodes) | 0.30 [0.20, 0.40] |  |" in table
    assert "| goal (14, -14) | scratch + ppo |  | 1.00 [1.00, 1.00] (1,000 env steps) |" in table
    assert "PPO from scratch (no demos): success" not in table  # three tasks: no line pooling them
    # geometry against scratch, per task and size: + where it wins, - where it loses
    assert ("| goal (15, 26) | 2 | obs_align + cem (episodes) | 0.95 | scratch + bc (episodes) | 0.20 | "
            "1.00 [1.00, 1.00] | +0.750 [+0.600, +0.900] |") in table
    assert ("| goal (15, 26); steer_gain=-1 | 2 | obs_align + cem (episodes) | 0.30 | scratch + bc (episodes) | 0.60 "
            "| 0.00 [0.00, 0.00] | -0.300 [-0.500, -0.100] |") in table
    trust = table.split("## Which method to trust")[1]
    rows = [r for r in trust.splitlines() if r.startswith("| goal")]
    assert len(rows) == 3 and all(r.count("obs_align + cem") == 1 and "scratch + bc" in r for r in rows)
    path = fig_generalisation(trials, tmp_path / "fig5.png")
    assert path is not None and path.stat().st_size > 10_000
    assert fig_generalisation([t for t in trials if t.params["goal"] == "14.0,-14.0"], tmp_path / "one.png") is None

"""Bad input, each one line and exit 2, no traceback, nothing written: a metric no trial reports, a YAML alias
bomb, negative goals (which must parse), a % in a help string, a pretrain budget below one rollout, pretrain over
the shipped store, an unknown optimiser setting, a report of an experiment that is not there, a closed pipe and
the diff's empty keys."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pydantic
import pytest

from geoadapt.cli import build_parser, main
from geoadapt.sweep.records import _changes
from geoadapt.sweep.spec import SpecError, parse_spec
from geoadapt.sweep.tracking.directory import SWEEP_FILE

NOOP = "name: m\ntrial_fn: noop\nfixed: {target_class: obs_align, optimiser: cem, iterations: 2}\n"


def _cli(args: list[str], cwd: Path, timeout: float = 120, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "geoadapt.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, **kw)


def _one_line(proc: subprocess.CompletedProcess, needle: str) -> None:
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert needle in proc.stderr, proc.stderr


# -- metric ----------------------------------------------------------------------------------------------------------
@pytest.mark.exact
def test_a_metric_no_trial_reports_is_refused_with_the_known_ones():
    with pytest.raises(SpecError, match=r"spec: metric \(line 4\): no trial reports 'eval/sucess_rate' \(known: "
                                        r"eval/success_rate, train/loss, time/wall_s"):
        parse_spec(NOOP + "metric: eval/sucess_rate\n")
    with pytest.raises(SpecError, match=r"early_stopping.metric .*no trial reports 'train/los' \(known: .*train/loss"):
        parse_spec(NOOP + "metric: train/loss\nmode: min\nearly_stopping: {metric: train/los, max_t: 10}\n")
    with pytest.raises(SpecError, match="no trial reports 'eval/mean_return'"):  # the no-op trial does not report it
        parse_spec(NOOP + "metric: eval/mean_return\n")
    assert parse_spec(NOOP + "metric: train/loss\nmode: min\nearly_stopping: {metric: train/loss}\n")
    seeds = NOOP.replace("fixed:", "seeds: {per_trial: 3}\nfixed:")
    assert parse_spec(seeds + "metric: eval/success_rate/std\nmode: min\n")  # a seed group's statistics


@pytest.mark.smoke
def test_the_metric_catalogue_holds_every_metric_trials_report():
    """run_trial's final and per-iteration metrics for every optimiser, and the no-op trial's, are all known."""
    from adapt_fixtures import random_entries

    from geoadapt.evaluation import evaluate
    from geoadapt.sweep.run.trainable import noop_trial
    from geoadapt.sweep.spec.check import FINAL_METRICS, ITERATION_METRICS
    from geoadapt.trial import run_trial

    def fast_eval(actor, goal, episodes, task="cargoal"):
        return evaluate(actor, goal, episodes=episodes, max_episode_steps=30, task=task)

    tiny = {"cem": {"population": 8, "minibatch": 32}, "awr": {"num_envs": 4, "num_steps": 16, "policy_steps": 2,
                                                               "value_steps": 2},
            "ppo": {"num_envs": 4, "num_steps": 16, "epochs": 1}}
    entries = random_entries(3)
    for optimiser in ("cem", "sgd", "bc", "awr", "ppo"):
        steps: set[str] = set()
        cfg = {"target_class": "hard_switch" if optimiser != "ppo" else "obs_align", "optimiser": optimiser,
               "demo_timesteps": 0 if optimiser == "ppo" else 64, "iterations": 2, "env_steps": 384,
               "eval_episodes": 2, "optim": tiny.get(optimiser, {})}
        if optimiser in ("cem", "sgd"):
            cfg.update(eval_every=1, train_eval_episodes=2)
        result = run_trial(cfg, bases=entries, evaluator=fast_eval, report=lambda m, s, seen=steps: seen.update(m))
        assert set(result.metrics) <= set(FINAL_METRICS["run_trial"]), set(result.metrics) - set(
            FINAL_METRICS["run_trial"])
        assert steps and steps <= set(ITERATION_METRICS["run_trial"]), (optimiser, steps - set(
            ITERATION_METRICS["run_trial"]))
    steps = set()
    noop = noop_trial({"target_class": "obs_align", "optimiser": "cem", "iterations": 2},
                      report=lambda m, s: steps.update(m))
    assert set(noop.metrics) <= set(FINAL_METRICS["noop"]) and steps <= set(ITERATION_METRICS["noop"])


# -- YAML bounds -----------------------------------------------------------------------------------------------------
BOMB = "name: bomb\na: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n" + "".join(
    f"{c}: &{c} [{', '.join([f'*{p}'] * 9)}]\n" for p, c in zip("abcdefgh", "bcdefghi", strict=True))


@pytest.mark.exact
def test_a_yaml_alias_bomb_is_refused_at_once(tmp_path):
    start = time.perf_counter()
    with pytest.raises(SpecError, match="expands to more than 100000 nodes"):
        parse_spec(BOMB)
    assert time.perf_counter() - start < 2.0
    with pytest.raises(SpecError, match="nesting deeper than 64"):  # an alias of itself: a cycle
        parse_spec("name: rec\nfixed: &x\n  a: [*x]\n")
    with pytest.raises(SpecError, match="more than a spec's 1000000"):
        parse_spec("name: big\ndescription: " + "x" * 1_000_001 + "\n")
    spec = tmp_path / "bomb.yaml"
    spec.write_text(BOMB)
    proc = _cli(["sweep", "run", str(spec), "--dry-run"], tmp_path)
    _one_line(proc, "bomb.yaml: the document expands to more than 100000 nodes")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bomb.yaml"]  # nothing written
    # aliases in a sane spec still work
    assert parse_spec(NOOP.replace("iterations: 2}", "iterations: &n 2, eval_episodes: *n}")).spec.fixed[
        "eval_episodes"] == 2


# -- negative goals --------------------------------------------------------------------------------------------------
@pytest.mark.exact
def test_negative_goals_parse_as_values():
    p = build_parser()
    assert p.parse_args(["adapt", "--goal", "-21.2,21.2", "--target-class", "obs_align", "--optimiser",
                         "cem"]).goal == (-21.2, 21.2)
    assert p.parse_args(["pretrain", "--goals", "30,0", "-30,0", "--seed", "1"]).goals == [(30.0, 0.0), (-30.0, 0.0)]
    assert p.parse_args(["pretrain", "--goals", "-30,-0.5"]).goals == [(-30.0, -0.5)]
    assert p.parse_args(["evaluate", "--goal", "-1e1,-2"]).goal == (-10.0, -2.0)
    assert p.parse_args(["demos", "--goal", "-5,5,-.5", "--timesteps", "10", "--out", "x.npz"]).goal == (-5, 5, -0.5)
    with pytest.raises(SystemExit):  # an option is still an option
        p.parse_args(["pretrain", "--goals", "30,0", "-x"])


# -- help ------------------------------------------------------------------------------------------------------------
@pytest.mark.exact
def test_bench_help_is_not_garbled_by_a_percent(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--help"])
    out = capsys.readouterr().out
    assert exc.value.code == 0 and "90% success" in out and "option_strings" not in out


# -- pretrain --------------------------------------------------------------------------------------------------------
@pytest.mark.exact
def test_pretrain_budget_below_one_rollout_and_the_shipped_store_are_refused(tmp_path):
    from geoadapt.rl.base_policies import base_ppo_config
    from geoadapt.tasks import get_task

    batch = base_ppo_config(get_task("cargoal")).batch_size
    proc = _cli(["pretrain", "--steps", "1", "--out", str(tmp_path / "store")], tmp_path)
    _one_line(proc, f"--steps 1: less than one PPO rollout of task cargoal ({batch} env steps")
    assert not (tmp_path / "store").exists()
    store = get_task("cargoal").store_path()
    before = {p.name: p.stat().st_mtime_ns for p in Path(store).iterdir()}
    proc = _cli(["pretrain", "--steps", str(batch)], tmp_path)
    _one_line(proc, "--out: name the store directory to write")
    assert {p.name: p.stat().st_mtime_ns for p in Path(store).iterdir()} == before


# -- optim -----------------------------------------------------------------------------------------------------------
@pytest.mark.exact
def test_an_unknown_optim_setting_lists_the_optimisers_settings():
    from geoadapt.optim import OPTIMISERS
    from geoadapt.trial import TrialConfig

    known = ", ".join(OPTIMISERS["cem"].settings_model.model_fields)
    with pytest.raises(pydantic.ValidationError, match=f"optim.populaton: unknown setting of cem \\(known: {known}\\)"):
        TrialConfig(target_class="obs_align", optimiser="cem", optim={"populaton": 10})
    with pytest.raises(SpecError, match=r"fixed.optim \(line 2\): optim.populaton: unknown setting of cem \(known: "
                                        "population"):
        parse_spec("name: o\nfixed: {target_class: obs_align, optimiser: cem, optim: {populaton: 10}}\n")
    code = main(["adapt", "--target-class", "obs_align", "--optimiser", "sgd", "--optim", "lrr=0.1"])
    assert code == 2


@pytest.mark.exact
def test_adapt_optim_typo_is_one_line(tmp_path):
    proc = _cli(["adapt", "--target-class", "obs_align", "--optimiser", "cem", "--optim", "populaton=10"], tmp_path)
    _one_line(proc, "optim.populaton: unknown setting of cem (known: population, ")


# -- report ----------------------------------------------------------------------------------------------------------
@pytest.mark.smoke
def test_report_of_a_missing_store_or_experiment_creates_nothing_and_lists_what_exists(tmp_path, new_mlflow_store,
                                                                                      cli_in_process):
    def cli(args):
        return cli_in_process(args, cwd=tmp_path)

    proc = cli(["report", "--experiment", "nosuch"])  # the default store ./mlflow.db is not there
    _one_line(proc, f"tracking uri sqlite:///{tmp_path.resolve()}/mlflow.db: no MLflow store at")
    proc = cli(["report", "--experiment", "nosuch", "--tracking-uri", f"sqlite:///{tmp_path}/other.db"])
    _one_line(proc, "--tracking-uri")
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no store, no report directory
    from mlflow.tracking import MlflowClient

    uri = new_mlflow_store(tmp_path / "mlflow.db")
    MlflowClient(uri).create_experiment("there")
    proc = cli(["report", "--experiment", "nosuch", "--tracking-uri", uri])
    _one_line(proc, "no MLflow experiment named 'nosuch' at")
    assert "(experiments: there)" in proc.stderr and "INFO" not in proc.stderr
    assert not (tmp_path / "report").exists()


# -- diff ------------------------------------------------------------------------------------------------------------
def _recorded_sweep(root: Path, name: str, spec: str, packages: dict[str, str]) -> Path:
    path = root / name
    path.mkdir(parents=True)
    (path / SWEEP_FILE).write_text(json.dumps({"name": name, "spec_text": spec, "spec_path": "",
                                               "tracking_uri": "sqlite:///x.db",
                                               "provenance": {"git_commit": name, "packages": packages}}))
    return path


@pytest.mark.exact
def test_diff_skips_keys_empty_on_one_side_and_absent_on_the_other(tmp_path):
    assert _changes({"a": None, "b": 1, "c": "{}", "d": 2}, {"b": 1, "e": None, "f": 3, "d": 4}) == {
        "d": [2, 4], "f": ["<absent>", 3]}
    a = _recorded_sweep(tmp_path, "a", NOOP, {})
    b = _recorded_sweep(tmp_path, "b", NOOP + "metric: train/loss\nmode: min\nearly_stopping: {metric: train/loss}\n",
                        {})
    from geoadapt.sweep.records import format_diff, sweep_diff

    text = format_diff(sweep_diff(a, b))
    assert "-> None" not in text and "None ->" not in text
    assert "early_stopping.metric: <absent> -> train/loss" in text and "mode: max -> min" in text


@pytest.mark.smoke
def test_diff_into_a_closed_pipe_exits_quietly(tmp_path):
    a = _recorded_sweep(tmp_path, "a", NOOP, {f"pkg{i}": "1.0" for i in range(5000)})
    b = _recorded_sweep(tmp_path, "b", NOOP, {f"pkg{i}": "2.0" for i in range(5000)})
    proc = subprocess.run(f"{sys.executable} -m geoadapt.cli sweep diff {a} {b} | head -n 2", shell=True, cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.stdout.splitlines() == [f"--- {a}", f"+++ {b}"]
    assert proc.stderr == "", proc.stderr

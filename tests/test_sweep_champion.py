"""``sweep best --register MODEL``: each sweep's winner becomes a version of MODEL, and ``@champion`` moves to it
only when its config beats the current champion's on the sweep's metric (strictly, in the spec's mode); otherwise
the command says so and ``--force`` moves it anyway. Sweeps are directories as a driver leaves them, their trial
runs real runs of a real MLflow store (sqlite) with READY LoggedModels, registered through the command."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from geoadapt.sweep.tracking.directory import DONE_DIR, SWEEP_FILE
from geoadapt.sweep.tracking.journal import RUN_JOURNAL
from geoadapt.sweep.tracking.registry import champion_decision

pytestmark = pytest.mark.smoke

METRIC = "eval/success_rate"


def _sweep(root: Path, uri: str, name: str, values: dict[str, float], mode: str = "max") -> Path:
    """A finished sweep of one trial per value, each with its own config (learning rate), run and READY model."""
    from mlflow.entities import LoggedModelOutput, LoggedModelStatus
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    experiment = client.create_experiment(name)
    sweep_dir = root / name
    (sweep_dir / DONE_DIR).mkdir(parents=True)
    spec = f"name: {name}\nfixed: {{target_class: obs_align, optimiser: sgd}}\nmode: {mode}\n"
    (sweep_dir / SWEEP_FILE).write_text(json.dumps({"name": name, "spec_text": spec, "spec_path": "",
                                                    "tracking_uri": uri, "metric": METRIC, "mode": mode,
                                                    "trials": len(values)}))
    journal = [{"tracking_uri": uri, "experiment": name, "experiment_id": experiment, "parent_run_id": None}]
    for i, (key, value) in enumerate(values.items()):
        run = client.create_run(experiment, run_name=key).info.run_id
        model = client.create_logged_model(experiment, "adapter", source_run_id=run).model_id
        client.finalize_logged_model(model, LoggedModelStatus.READY)
        client.log_outputs(run, [LoggedModelOutput(model, 0)])
        client.set_terminated(run)
        journal.append({"trial": key, "run_id": run, "name": key, "status": "FINISHED", "last_step": 0})
        config = {"target_class": "obs_align", "optimiser": "sgd", "goal": [21.2, 21.2], "seed": 0,
                  "optim": {"lr": 0.01 * (i + 1)}}
        (sweep_dir / DONE_DIR / f"{key}.json").write_text(json.dumps({"metrics": {METRIC: value}, "config": config,
                                                                       "name": key, "step": 0}))
    (sweep_dir / RUN_JOURNAL).write_text("".join(json.dumps(x) + "\n" for x in journal))
    return sweep_dir


def _register(cli, sweep_dir: Path, *extra: str):
    done = cli(["sweep", "best", str(sweep_dir), "--register", "car", *extra])
    assert done.returncode == 0, done.stderr
    row = json.loads(done.stdout)["registered"][0]
    return row, done.stderr.strip().splitlines()[-1]


def _champion(uri: str) -> str:
    from mlflow.tracking import MlflowClient

    return str(MlflowClient(uri, registry_uri=uri).get_model_version_by_alias("car", "champion").version)


def test_the_champion_moves_only_to_a_better_winner(tmp_path, new_mlflow_store, cli_in_process):
    uri = new_mlflow_store(tmp_path / "mlflow.db")
    first = _sweep(tmp_path, uri, "first", {"a": 0.8, "b": 0.6})
    row, said = _register(cli_in_process, first)
    assert row["version"] == 1 and row["champion"]["moved"] and _champion(uri) == "1"
    assert said == "geoadapt sweep: models:/car@champion -> version 1 (no champion yet)"

    worse = _sweep(tmp_path, uri, "worse", {"c": 0.7})
    row, said = _register(cli_in_process, worse)
    assert row["version"] == 2 and row["new"] and not row["champion"]["moved"] and _champion(uri) == "1"
    assert row["champion"]["previous"] == {"version": "1", "value": 0.8}
    assert said == ("geoadapt sweep: models:/car@champion stays at version 1: version 1's eval/success_rate 0.8 is "
                    "not beaten by 0.7 (max); this sweep's best is version 2 (models:/car/2); --force moves the "
                    "alias to it")
    row, said = _register(cli_in_process, worse, "--force")  # registered already: no new version, the alias moves
    assert row["version"] == 2 and not row["new"] and row["champion"]["moved"] and _champion(uri) == "2"
    assert said == ("geoadapt sweep: models:/car@champion -> version 2 (--force (version 1's eval/success_rate 0.8 "
                    "is not beaten by 0.7 (max)))")

    better = _sweep(tmp_path, uri, "better", {"d": 0.9})
    row, said = _register(cli_in_process, better)
    assert row["version"] == 3 and _champion(uri) == "3"
    assert said == ("geoadapt sweep: models:/car@champion -> version 3 (eval/success_rate 0.9 beats version 2's 0.7 "
                    "(max))")
    tie = _sweep(tmp_path, uri, "tie", {"e": 0.9})
    row, _ = _register(cli_in_process, tie)
    assert row["version"] == 4 and not row["champion"]["moved"] and _champion(uri) == "3"  # a tie keeps it
    row, said = _register(cli_in_process, better)  # the champion's own sweep again
    assert not row["champion"]["moved"] and said.endswith("stays at version 3 (already the champion)")


def test_force_needs_register(tmp_path, cli_in_process):
    done = cli_in_process(["sweep", "best", str(tmp_path), "--force"])
    assert done.returncode == 2 and done.stderr.strip() == (
        "geoadapt sweep: error: --force: moves the alias of --register MODEL; give --register")


def _version(version: str, tags: dict[str, str]):
    return SimpleNamespace(version=version, tags=tags)


@pytest.mark.parametrize(("mode", "held", "value", "moved"), [
    ("max", "0.5", 0.6, True), ("max", "0.5", 0.5, False), ("max", "0.5", 0.4, False),
    ("min", "0.5", 0.4, True), ("min", "0.5", 0.5, False), ("min", "0.5", 0.6, False)])
def test_strictly_better_in_the_spec_mode(mode, held, value, moved):
    current = _version("1", {"geoadapt.metric": METRIC, "geoadapt.config_mean": held})
    assert champion_decision(current, "2", value, METRIC, mode)["moved"] is moved
    assert champion_decision(current, "2", value, METRIC, mode, force=True)["moved"] is True


def test_a_champion_with_nothing_to_compare_stays_unless_forced():
    for tags in ({}, {"geoadapt.metric": "eval/mean_return", "geoadapt.config_mean": "10.0"},
                 {"geoadapt.metric": METRIC, "geoadapt.config_mean": "nan"}):
        decision = champion_decision(_version("4", tags), "5", 0.9, METRIC, "max")
        assert not decision["moved"] and decision["version"] == "4"
        assert decision["reason"] == "version 4 has no eval/success_rate recorded to compare with"
        assert champion_decision(_version("4", tags), "5", 0.9, METRIC, "max", force=True)["version"] == "5"

"""The core runs with no MLflow, and MLflow's own things are assembled from a trial's plain files by the seam
(:mod:`geoadapt.mlflow`): ``geoadapt adapt`` and ``load_adapter(DIR)`` with MLflow blocked; no MLflow import outside
the seam and the sweep service; a LoggedModel on each trial run with the trial's metrics linked; the model predicts
executed actions (raw means on request) from float32, float64 and DataFrames, and ``mlflow models predict`` runs it
with ``--env-manager local``."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import geoadapt

BLOCKED = """
import json, sys
sys.modules["mlflow"] = None  # any import of mlflow now raises ImportError
from geoadapt.cli import main
code = main(["adapt", "--target-class", "obs_align", "--optimiser", "sgd", "--demo-timesteps", "300",
             "--iterations", "5", "--eval-episodes", "4", "--artifacts", sys.argv[1], "--json"])
import geoadapt
actions = geoadapt.load_adapter(sys.argv[1]).act([[0.0] * 8]).tolist()
loaded = sorted(m for m in sys.modules if m.startswith("mlflow"))
print(json.dumps({"code": code, "actions": actions, "mlflow": loaded}))
"""


@pytest.fixture(scope="module")
def trial_dir(tmp_path_factory):
    """A ``geoadapt adapt`` trial's artifacts directory, written in an interpreter where MLflow cannot be
    imported; the fixture returns it with what that interpreter printed last."""
    out = tmp_path_factory.mktemp("blocked") / "artifacts"
    proc = subprocess.run([sys.executable, "-c", BLOCKED, str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.smoke
def test_adapt_and_load_adapter_run_with_mlflow_blocked(trial_dir):
    out, doc = trial_dir
    assert doc["code"] == 0 and doc["mlflow"] == ["mlflow"]  # only the block itself: nothing under it was loaded
    assert len(doc["actions"][0]) == 3
    assert {"adapter.npz", "config.json", "model.json", "dataset.json", "trajectory.json"} <= {
        p.name for p in out.iterdir()}
    assert not (out / "model").exists()
    model = json.loads((out / "model.json").read_text())
    assert (model["obs_dim"], model["act_dim"]) == (8, 3) and Path(model["store"]).is_dir()
    assert (model["action_low"], model["action_high"]) == ([-1.0, 0.0, 0.0], [1.0, 1.0, 1.0])


@pytest.mark.exact
def test_no_mlflow_import_outside_the_seam_and_the_sweep_service():
    root = Path(geoadapt.__file__).parent
    pattern = re.compile(r"^\s*(import mlflow|from mlflow)\b")
    found = [f"{p.relative_to(root)}:{i}" for p in sorted(root.rglob("*.py"))
             if p.relative_to(root).parts[0] not in ("sweep", "mlflow")
             for i, line in enumerate(p.read_text().splitlines(), 1) if pattern.match(line)]
    assert found == []


def _tracked_trial(store_uri: str, sweep_dir: Path, trial: Path) -> tuple[str, dict]:
    """One trial tracked as a sweep's driver tracks it: its run, final metrics, artifacts and model."""
    from geoadapt.sweep.tracking.mlflow_runs import SweepTracker

    tracker = SweepTracker(sweep_dir, store_uri, "seam")
    tracker.start_sweep("seam", "name: seam\n", "0" * 8, {})
    doc = json.loads((trial / "config.json").read_text())
    tracker.start_trial("t0", "obs_align-sgd", doc["config"])
    tracker.log_steps("t0", [("train/loss", 1.0, 0), ("train/loss", 0.5, 1)])
    tracker.end_trial("t0", "FINISHED", doc["metrics"], artifacts_dir=trial)
    tracker.end_sweep("FINISHED")
    assert tracker.pump(force=True)
    return tracker.trial("t0")["run_id"], doc


@pytest.mark.smoke
def test_each_trial_run_has_a_logged_model_with_its_metrics(trial_dir, tmp_path, new_mlflow_store):
    import mlflow
    import pandas as pd
    from mlflow.tracking import MlflowClient

    from geoadapt.mlflow.model import MODEL_NAME, log_trial_model

    trial = trial_dir[0]
    uri = new_mlflow_store(tmp_path / "mlflow.db")
    run_id, doc = _tracked_trial(uri, tmp_path / "sweep", trial)
    client = MlflowClient(uri)
    run = client.get_run(run_id)
    (model,) = client.search_logged_models([run.info.experiment_id])
    assert model.name == MODEL_NAME and model.source_run_id == run_id and str(model.status) == "READY"
    linked = {m.key: m.value for m in model.metrics}
    assert linked["eval/success_rate"] == doc["metrics"]["eval/success_rate"] and "train/loss" in linked
    assert model.params["target_class"] == "obs_align"
    assert [o.model_id for o in run.outputs.model_outputs] == [model.model_id]
    assert {"adapter.npz", "config.json", "model.json"} <= {a.path for a in client.list_artifacts(run_id)}
    (demo_input,) = run.inputs.dataset_inputs
    assert json.loads(demo_input.dataset.profile)["features_shape"] == [300, 8]
    assert log_trial_model(uri, run_id, trial) == model.model_id  # sent again (a resumed driver): no second model
    assert len(client.search_logged_models([run.info.experiment_id])) == 1
    other = client.create_run(run.info.experiment_id).info.run_id  # a model half logged when the server went away
    half = client.create_logged_model(run.info.experiment_id, MODEL_NAME, source_run_id=other).model_id
    again = log_trial_model(uri, other, trial)
    found = client.search_logged_models([run.info.experiment_id], filter_string=f"source_run_id = '{other}'")
    assert again != half and [(m.model_id, str(m.status)) for m in found] == [(again, "READY")]

    mlflow.set_tracking_uri(uri)
    try:
        pyfunc = mlflow.pyfunc.load_model(f"models:/{model.model_id}")
    finally:
        mlflow.set_tracking_uri(None)
    obs = np.random.default_rng(1).normal(size=(32, 8)) * 20.0
    loaded = geoadapt.load_adapter(trial)
    low, high = loaded.config.task_spec.action_bounds
    raw = pyfunc.predict(obs, params={"raw": True})
    assert ((raw < low) | (raw > high)).any()
    for given in (obs, obs.astype(np.float32), pd.DataFrame(obs)):
        actions = pyfunc.predict(given)
        assert actions.dtype == np.float32 and ((actions >= low) & (actions <= high)).all()
        np.testing.assert_array_equal(actions, loaded.act(obs))


@pytest.mark.smoke
def test_mlflow_models_predict_runs_the_model_with_the_local_env_manager(trial_dir, tmp_path):
    from geoadapt.mlflow.model import save_trial_model

    trial = trial_dir[0]
    path = save_trial_model(trial, tmp_path / "model")
    obs = np.random.default_rng(2).normal(size=(6, 8)) * 20.0
    expected = geoadapt.load_adapter(trial).act(obs)
    for name, body in (("split", {"dataframe_split": {"data": obs.tolist()}}), ("inputs", {"inputs": obs.tolist()})):
        (tmp_path / f"{name}.json").write_text(json.dumps(body))
        proc = subprocess.run([sys.executable, "-m", "mlflow", "models", "predict", "-m", str(path), "-i",
                               str(tmp_path / f"{name}.json"), "-t", "json", "-o", str(tmp_path / f"{name}.out"),
                               "--env-manager", "local"], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
        predicted = np.asarray(json.loads((tmp_path / f"{name}.out").read_text())["predictions"], dtype=np.float32)
        np.testing.assert_allclose(predicted, expected, rtol=0, atol=1e-6)


@pytest.mark.exact
@pytest.mark.parametrize("alias", ["latest", "v3", "two words", ""])
def test_a_bad_alias_is_one_line_and_exit_2(alias, cli_in_process, tmp_path):
    done = cli_in_process(["sweep", "best", str(tmp_path), "--register", "m", "--alias", alias])
    assert done.returncode == 2 and "--alias" in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert done.stdout == ""

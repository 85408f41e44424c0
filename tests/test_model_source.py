"""A registered model's version as a source: ``models:/NAME@ALIAS`` and ``models:/NAME/VERSION`` through
``load_adapter``, ``geoadapt rollout``, ``geoadapt evaluate`` and ``geoadapt export``. The version is a trial's
LoggedModel registered as ``sweep best --register`` registers it, in a sqlite store; the trial's own base-policy store
is removed before any test runs, so each load proves the model brings its own copy of the bases."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from adapt_fixtures import one_thread  # noqa: F401 (autouse fixture)

import geoadapt
from geoadapt.errors import UsageError
from geoadapt.export import FORMATS
from geoadapt.trial import run_trial

pytestmark = pytest.mark.smoke

NAME = "cargoal-adapter"
OBS = (np.random.default_rng(3).normal(size=(32, 8)) * 10.0).astype(np.float32)


def _register(uri: str, trial: Path, artifacts: Path) -> None:
    """The trial's run, its LoggedModel, and that model as version 1 of :data:`NAME` with the alias ``champion``, as
    :func:`geoadapt.sweep.tracking.registry.register_winners` makes them."""
    import mlflow
    from mlflow.tracking import MlflowClient

    from geoadapt.mlflow.model import log_trial_model

    client = MlflowClient(uri, registry_uri=uri)
    run_id = client.create_run(client.create_experiment("export", artifact_location=artifacts.as_uri())).info.run_id
    client.log_artifacts(run_id, str(trial))
    model_id = log_trial_model(uri, run_id, trial)
    client.create_registered_model(NAME)
    before = os.environ.get("MLFLOW_TRACKING_URI")
    mlflow.set_tracking_uri(uri)  # the sqlite registry looks a LoggedModel source up through the global tracking URI
    try:
        version = client.create_model_version(NAME, f"models:/{model_id}", run_id=run_id, model_id=model_id)
    finally:
        mlflow.set_tracking_uri(before)
        if before is None:
            os.environ.pop("MLFLOW_TRACKING_URI", None)
    client.set_registered_model_alias(NAME, "champion", version.version)


@pytest.fixture(scope="module")
def registered(tmp_path_factory, sweep_store, new_mlflow_store, cli_module):
    """(tracking URI, the trial's actions on :data:`OBS`, its ``rollout --json``): the trial's store gone."""
    root = tmp_path_factory.mktemp("registered")
    store = shutil.copytree(sweep_store, root / "bases")
    trial = root / "trial"
    run_trial({"target_class": "hard_switch", "optimiser": "sgd", "demo_timesteps": 128, "iterations": 5,
               "epsilon": 0.2, "eval_episodes": 3, "env": {"max_episode_steps": 40}, "base_policies": str(store)},
              artifacts_dir=trial)
    loaded = geoadapt.load_adapter(trial)
    actions = loaded.act(OBS)
    done = cli_module(["rollout", "--artifacts", str(trial), "--episodes", "3", "--json"])
    assert done.returncode == 0, done.stderr
    uri = new_mlflow_store(root / "mlflow.db")
    _register(uri, trial, root / "artifacts")
    shutil.rmtree(store)
    with pytest.raises(UsageError, match="bases"):
        geoadapt.load_adapter(trial)  # the trial's own files now name a store that is gone
    return uri, actions, json.loads(done.stdout)


@pytest.mark.parametrize("source", [f"models:/{NAME}@champion", f"models:/{NAME}/1"])
def test_load_adapter_takes_a_registered_version(source, registered):
    uri, actions, _ = registered
    loaded = geoadapt.load_adapter(source, uri)
    assert loaded.source == source and loaded.config.target_class == "hard_switch"
    np.testing.assert_array_equal(loaded.act(OBS), actions)


def test_rollout_and_evaluate_take_a_registered_version(registered, cli_module):
    uri, _, by_artifacts = registered
    keys = ("eval/success_rate", "eval/mean_return", "eval/switch_rate", "eval/episodes")
    for argv in (["rollout", f"models:/{NAME}@champion"], ["rollout", "--run-id", f"models:/{NAME}/1"],
                 ["evaluate", f"models:/{NAME}@champion"]):
        done = cli_module([*argv, "--tracking-uri", uri, "--episodes", "3", "--json"])
        assert done.returncode == 0, done.stderr
        doc = json.loads(done.stdout)
        assert {k: doc[k] for k in keys} == pytest.approx({k: by_artifacts[k] for k in keys}), argv
        assert doc["source"].startswith(f"models:/{NAME}") and doc["target_class"] == "hard_switch"
    text = cli_module(["evaluate", f"models:/{NAME}@champion", "--tracking-uri", uri, "--episodes", "3"])
    assert text.returncode == 0 and text.stdout.startswith(f"models:/{NAME}@champion (hard_switch) goal (")


def test_export_takes_a_registered_version(registered, cli_module, tmp_path):
    uri, actions, _ = registered
    for fmt in FORMATS.values():
        out = tmp_path / f"champion{fmt.suffix}"
        done = cli_module(["export", f"models:/{NAME}@champion", "--tracking-uri", uri, "--format", fmt.name,
                           "--out", str(out), "--json"])
        assert done.returncode == 0, done.stderr
        assert json.loads(done.stdout)["signature"]["source"] == f"models:/{NAME}@champion"
        got, _ = fmt.runner(out)(OBS, np.full(len(OBS), -1, dtype=np.int64))
        np.testing.assert_allclose(got, actions, rtol=0, atol=1e-5)


def test_a_missing_version_alias_or_a_bad_uri_is_one_line_exit_2(registered, cli_module, tmp_path):
    uri = registered[0]
    cases = [(["rollout", f"models:/{NAME}@nobody"], "not readable from the model registry"),
             (["evaluate", f"models:/{NAME}/7"], "not readable from the model registry"),
             (["export", f"models:/{NAME}", "--format", "onnx", "--out", str(tmp_path / "p.onnx")],
              "not a registered model version"),
             (["evaluate", f"models:/{NAME}@champion", "--base-policies", str(tmp_path)], "--base-policies")]
    for argv, message in cases:
        done = cli_module([*argv, "--tracking-uri", uri])
        err = done.stderr.strip()
        assert done.returncode == 2 and message in err and len(err.splitlines()) == 1 and "Traceback" not in err, argv
    assert list(tmp_path.iterdir()) == []


def test_a_model_whose_mlmodel_points_outside_it_is_no_adapter_model(tmp_path):
    from geoadapt.mlflow.model import model_files

    model = tmp_path / "model"
    (model / "artifacts" / "bases").mkdir(parents=True)
    for name in ("config.json", "adapter.npz"):
        (model / "artifacts" / name).write_text("{}")
    (tmp_path / "elsewhere.json").write_text("{}")
    layout = {"config": "artifacts/config.json", "adapter": "artifacts/adapter.npz", "bases": "artifacts/bases"}

    def mlmodel(paths: dict[str, str]) -> None:
        artifacts = "".join(f"      {k}:\n        path: {v}\n" for k, v in paths.items())
        (model / "MLmodel").write_text(f"flavors:\n  python_function:\n    artifacts:\n{artifacts}")

    mlmodel(layout)
    assert model_files(model) == tuple((model / layout[k]).resolve() for k in ("config", "adapter", "bases"))
    mlmodel({**layout, "config": "../elsewhere.json"})
    assert model_files(model) is None

"""A trained adapter loads back: ``geoadapt rollout`` from a trial's artifacts reproduces its evaluation and
renders it; ``geoadapt.load_adapter`` acts on observations; a corrupt or missing adapter file is one line, exit 2."""

from __future__ import annotations

import json

import numpy as np
import pytest
from adapt_fixtures import one_thread  # noqa: F401 (autouse fixture)

import geoadapt
from geoadapt.cli import main

pytestmark = pytest.mark.smoke


def _adapted(tmp_path_factory, target_class: str, iterations: int, episodes: int):
    """The artifacts directory of one ``geoadapt adapt`` trial (SGD, 300 demo timesteps)."""
    out = tmp_path_factory.mktemp(target_class) / "artifacts"
    assert main(["adapt", "--target-class", target_class, "--optimiser", "sgd", "--demo-timesteps", "300",
                 "--iterations", str(iterations), "--eval-episodes", str(episodes), "--artifacts", str(out),
                 "--json"]) == 0
    return out


@pytest.fixture(scope="module")
def trial_dir(tmp_path_factory):
    return _adapted(tmp_path_factory, "obs_align", iterations=30, episodes=20)


def test_rollout_reproduces_the_trial_and_renders_it(trial_dir, tmp_path, capsys):
    capsys.readouterr()
    trial = json.loads((trial_dir / "config.json").read_text())
    gif = tmp_path / "episode.gif"
    assert main(["rollout", "--artifacts", str(trial_dir), "--episodes", "20", "--gif", str(gif), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["eval/success_rate"] == trial["metrics"]["eval/success_rate"]  # same seed and episodes: exact
    assert doc["eval/mean_return"] == pytest.approx(trial["metrics"]["eval/mean_return"])
    assert gif.is_file() and gif.read_bytes()[:3] == b"GIF"


def test_load_adapter_acts_on_observations(trial_dir):
    loaded = geoadapt.load_adapter(trial_dir)
    actions = loaded.act(np.zeros((4, 8), dtype=np.float32))
    assert actions.shape == (4, 3) and np.isfinite(actions).all()
    # far from the goal the raw means leave the action box; act gives what the env executes, inside it
    obs = np.random.default_rng(0).normal(size=(64, 8)) * 20.0
    raw, executed = loaded.act(obs, raw=True), loaded.act(obs)
    low, high = loaded.config.task_spec.action_bounds
    assert ((raw < low) | (raw > high)).any() and ((executed >= low) & (executed <= high)).all()
    np.testing.assert_array_equal(executed, np.clip(raw, low, high))
    assert loaded.config.target_class == "obs_align" and loaded.evaluate(episodes=3)["eval/episodes"] == 3


def test_a_corrupt_or_missing_adapter_is_one_line_and_exit_2(trial_dir, tmp_path, capsys):
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "config.json").write_text((trial_dir / "config.json").read_text())
    (broken / "adapter.npz").write_bytes(b"not an npz file")
    for argv, message in ((["rollout", "--artifacts", str(broken)], "not a readable adapter file"),
                          (["rollout", "--artifacts", str(tmp_path / "nowhere")], "no such artifacts directory"),
                          (["rollout", "--artifacts", str(trial_dir), "--env", "frction=1"], "unknown parameter")):
        capsys.readouterr()
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_rollout_from_an_mlflow_run(trial_dir, tmp_path, capsys):
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri)
    exp = client.create_experiment("loaded", artifact_location=(tmp_path / "artifacts").as_uri())
    run_id = client.create_run(exp).info.run_id
    client.log_artifacts(run_id, str(trial_dir))
    capsys.readouterr()
    assert main(["rollout", "--run-id", run_id, "--tracking-uri", uri, "--episodes", "20", "--json"]) == 0
    out = capsys.readouterr()
    doc = json.loads(out.out)
    assert "Downloading" not in out.err and "%|" not in out.err  # no MLflow progress bars
    assert doc["eval/success_rate"] == json.loads((trial_dir / "config.json").read_text())["metrics"][
        "eval/success_rate"]
    assert main(["rollout", "--run-id", "0" * 32, "--tracking-uri", uri]) == 2
    err = capsys.readouterr().err.strip()
    assert "--run-id" in err and len(err.splitlines()) == 1


def test_load_adapter_of_a_run_prints_no_progress_bars(trial_dir, tmp_path, capfd, monkeypatch):
    from mlflow.tracking import MlflowClient

    monkeypatch.delenv("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", raising=False)  # as a user's Python has it
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri)
    run_id = client.create_run(client.create_experiment("bars", artifact_location=(tmp_path / "a").as_uri())
                               ).info.run_id
    client.log_artifacts(run_id, str(trial_dir))
    capfd.readouterr()
    loaded = geoadapt.load_adapter(run_id, uri)
    obs = np.zeros((2, 8), dtype=np.float32)
    np.testing.assert_array_equal(loaded.act(obs), geoadapt.load_adapter(trial_dir).act(obs))
    out = capfd.readouterr()
    assert "Downloading" not in out.err and "%|" not in out.err and out.out == ""


class PyfuncActor:
    """Drives an env with an MLflow pyfunc model: the evaluation's actor interface over ``model.predict``."""

    def __init__(self, model):
        self.model, self.fresh = model, None

    def act(self, obs):
        import torch

        params = {"reset": self.fresh.tolist()} if self.fresh is not None else None
        self.fresh = None
        return torch.as_tensor(self.model.predict(obs.numpy(), params=params))

    def reset(self, mask):  # the rows whose episodes begin: passed with the next step's observations
        self.fresh = np.asarray(mask, dtype=bool) if self.fresh is None else self.fresh | mask


@pytest.fixture(scope="module")
def switch_dir(tmp_path_factory):
    return _adapted(tmp_path_factory, "hard_switch", iterations=20, episodes=10)


def _saved_model(trial_dir, tmp_path):
    """The trial's adapter model, assembled by the MLflow seam from the trial's own files."""
    from geoadapt.mlflow.model import save_trial_model

    return save_trial_model(trial_dir, tmp_path / "model")


def test_a_hard_switch_model_keeps_its_hysteresis_per_episode(switch_dir, tmp_path):
    import mlflow.pyfunc

    from geoadapt.evaluation import evaluate

    model = mlflow.pyfunc.load_model(str(_saved_model(switch_dir, tmp_path)))
    trial = json.loads((switch_dir / "config.json").read_text())
    scores = evaluate(PyfuncActor(model), tuple(trial["config"]["goal"]), episodes=10, seed=10_000)
    for key in ("eval/success_rate", "eval/mean_return", "eval/mean_episode_length"):  # the same actions, step by step
        assert scores[key] == pytest.approx(trial["metrics"][key]), key


def test_the_adapter_is_an_mlflow_pyfunc_model_that_drives(trial_dir, tmp_path):
    import mlflow.pyfunc
    import pandas as pd
    import yaml

    from geoadapt.evaluation import evaluate

    assert not (trial_dir / "model").exists()  # the trial wrote plain files only
    path = _saved_model(trial_dir, tmp_path)
    spec = yaml.safe_load((path / "MLmodel").read_text())
    flavor = spec["flavors"]["python_function"]
    assert flavor["loader_module"] == "mlflow.pyfunc.loaders.code_model"  # models from code: nothing pickled
    assert not list(path.rglob("*.pkl"))
    model = mlflow.pyfunc.load_model(str(path))
    inputs, outputs = model.metadata.get_input_schema(), model.metadata.get_output_schema()
    assert len(inputs.inputs) == 8 and outputs.inputs[0].shape == (-1, 3)
    obs = np.random.default_rng(0).normal(size=(5, 8)) * 20.0
    loaded = geoadapt.load_adapter(trial_dir)
    executed = loaded.act(obs)
    for given in (obs, obs.astype(np.float32), pd.DataFrame(obs)):  # float64, float32 and a DataFrame
        np.testing.assert_array_equal(model.predict(given), executed)
    np.testing.assert_array_equal(model.predict(obs, params={"raw": True}), loaded.act(obs, raw=True))
    trial = json.loads((trial_dir / "config.json").read_text())
    goal = tuple(trial["config"]["goal"])
    scores = evaluate(PyfuncActor(model), goal, episodes=20, seed=10_000)
    assert scores["eval/success_rate"] == trial["metrics"]["eval/success_rate"]
    assert scores["eval/mean_return"] == pytest.approx(trial["metrics"]["eval/mean_return"])
    dataset = json.loads((trial_dir / "dataset.json").read_text())  # plain JSON, no MLflow format
    assert dataset["name"] == "demos" and dataset["features"]["shape"] == [300, 8]
    assert dataset["source"]["timesteps"] == "300"

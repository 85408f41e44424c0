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


@pytest.fixture(scope="module")
def trial_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("trial") / "artifacts"
    assert main(["adapt", "--target-class", "obs_align", "--optimiser", "sgd", "--demo-timesteps", "300",
                 "--iterations", "30", "--eval-episodes", "20", "--artifacts", str(out), "--json"]) == 0
    return out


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
    doc = json.loads(capsys.readouterr().out)
    assert doc["eval/success_rate"] == json.loads((trial_dir / "config.json").read_text())["metrics"][
        "eval/success_rate"]
    assert main(["rollout", "--run-id", "0" * 32, "--tracking-uri", uri]) == 2
    err = capsys.readouterr().err.strip()
    assert "--run-id" in err and len(err.splitlines()) == 1

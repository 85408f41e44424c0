"""``geoadapt bench tracking`` on a small store: it writes the trial-shaped runs it says it timed (params, every
metric row batched and, on its first runs, one by one, the artifact), reports each write's rate, and keeps its
artifacts out of the working directory."""

import json

import pytest

from geoadapt.bench.tracking import METRICS_PER_ROW, _redacted

pytestmark = pytest.mark.smoke


def test_the_store_holds_what_the_bench_timed(cli_in_process, tmp_path):
    uri = f"sqlite:///{tmp_path / 'bench.db'}"
    proc = cli_in_process(["bench", "tracking", "--uri", uri, "--runs", "5", "--params", "7", "--rows", "12",
                           "--artifact-kb", "4", "--json"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    (store,) = json.loads(proc.stdout.strip().splitlines()[-1])["stores"]
    assert store["uri"] == uri and store["runs"]["count"] == 5
    assert store["metrics_batched"]["values"] == 5 * 12 * len(METRICS_PER_ROW)
    assert store["metrics_one_by_one"]["values"] == 1 * 12 * len(METRICS_PER_ROW)  # runs // 5 of them
    for rate in (store["runs"]["runs_per_s"], store["metrics_batched"]["values_per_s"],
                 store["metrics_one_by_one"]["values_per_s"], store["artifacts"]["mib_per_s"]):
        assert rate > 0
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    (experiment,) = [e for e in client.search_experiments() if e.name.startswith("bench-tracking-")]
    runs = client.search_runs([experiment.experiment_id])
    assert len(runs) == 5 and all(r.info.status == "FINISHED" and len(r.data.params) == 7 for r in runs)
    for r in runs:
        history = client.get_metric_history(r.info.run_id, "train/loss")
        assert [m.step for m in history] == list(range(12))
        assert "geoadapt-bench-tracking-" in r.info.artifact_uri  # the scratch directory, removed after the bench
    assert sum("train/loss_single" in r.data.metrics for r in runs) == 1
    assert not (tmp_path / "mlruns").exists()  # artifacts went to the bench's scratch directory


def test_a_database_uri_is_reported_without_its_credentials():
    assert _redacted("postgresql+psycopg://user:secret@127.0.0.1:5432/db") == "postgresql+psycopg://127.0.0.1:5432/db"
    assert _redacted("sqlite:////tmp/a@b/mlflow.db") == "sqlite:////tmp/a@b/mlflow.db"
    assert _redacted("http://127.0.0.1:5000") == "http://127.0.0.1:5000"

"""MLflow on PostgreSQL, as the compose stack runs it: a real server in a temporary directory on 127.0.0.1."""

from __future__ import annotations

import glob
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

INITDB = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_http(url: str, timeout: float, process: subprocess.Popen, log: Path) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"server exited with {process.returncode}: {log.read_text()[-2000:]}")
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            time.sleep(0.5)
    raise TimeoutError(f"{url} did not answer within {timeout:.0f} s")


@pytest.fixture(scope="module")
def postgres():
    if not INITDB:
        if os.environ.get("CI"):
            pytest.fail("PostgreSQL is required in CI (.ci/run installs Debian's postgresql)")
        pytest.skip("Debian's postgresql is not installed (apt-get install postgresql)")
    try:
        import psycopg  # noqa: F401
    except ImportError:
        pytest.fail("psycopg is required (it is in the test extra)")
    bindir = Path(INITDB[-1]).parent
    # Under /tmp itself: pytest's own temporary tree is private to root, and the server runs as postgres.
    root = Path(tempfile.mkdtemp(prefix="geoadapt-pg-"))
    data = root / "data"
    as_user: list[str] = []
    if os.geteuid() == 0:  # PostgreSQL refuses to run as root
        shutil.chown(root, "postgres")
        as_user = ["runuser", "-u", "postgres", "--"]
    port = free_port()
    subprocess.run([*as_user, bindir / "initdb", "-D", data, "-U", "geoadapt", "--auth=trust"],
                   check=True, capture_output=True, timeout=120)
    subprocess.run(
        [*as_user, bindir / "pg_ctl", "-D", data, "-l", root / "log", "-w", "-t", "60", "-o",
         f"-h 127.0.0.1 -p {port} -k {root}", "start"],
        check=True, capture_output=True, timeout=90,
    )
    try:
        yield f"postgresql://geoadapt@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run([*as_user, bindir / "pg_ctl", "-D", data, "-m", "fast", "stop"], capture_output=True,
                       timeout=60)
        shutil.rmtree(root, ignore_errors=True)


def test_mlflow_server_on_postgres_tracks_runs_and_proxies_artifacts(postgres, tmp_path):
    port = free_port()
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    server = subprocess.Popen(
        [sys.executable, "-m", "mlflow", "server", "--backend-store-uri", postgres, "--artifacts-destination",
         str(tmp_path / "artifacts"), "--serve-artifacts", "--host", "127.0.0.1", "--port", str(port),
         "--workers", "1"],
        env=env, stdout=subprocess.DEVNULL, stderr=open(tmp_path / "server.log", "w"),
    )
    try:
        wait_http(f"http://127.0.0.1:{port}/health", 120, server, tmp_path / "server.log")
        from mlflow.tracking import MlflowClient

        client = MlflowClient(tracking_uri=f"http://127.0.0.1:{port}")
        exp = client.create_experiment("pg-check")
        parent = client.create_run(exp, run_name="sweep")
        child = client.create_run(exp, run_name="trial", tags={"mlflow.parentRunId": parent.info.run_id})
        client.log_param(child.info.run_id, "target_class", "obs_align")
        client.log_metric(child.info.run_id, "eval/success_rate", 0.93, step=3)
        note = tmp_path / "config.json"
        note.write_text('{"seed": 0}')
        client.log_artifact(child.info.run_id, str(note))
        client.set_terminated(child.info.run_id)
        client.set_terminated(parent.info.run_id)

        runs = client.search_runs([exp], filter_string=f"tags.mlflow.parentRunId = '{parent.info.run_id}'")
        assert [r.data.params["target_class"] for r in runs] == ["obs_align"]
        assert runs[0].data.metrics["eval/success_rate"] == pytest.approx(0.93)
        assert [a.path for a in client.list_artifacts(child.info.run_id)] == ["config.json"]
        assert (tmp_path / "artifacts").exists()  # proxied: the server wrote the artifact, not the client
        assert "postgresql" in postgres
    finally:
        server.terminate()
        server.wait(timeout=30)

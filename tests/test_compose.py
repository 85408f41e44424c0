"""The compose stack: valid for Debian's docker-compose, secrets required, ports on loopback, start order."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = shutil.which("docker-compose")

needs_compose = pytest.mark.skipif(
    COMPOSE is None and not os.environ.get("CI"), reason="Debian's docker-compose package is not installed"
)


def compose(*args: str) -> subprocess.CompletedProcess:
    assert COMPOSE, "docker-compose is required in CI (.ci/run installs Debian's package)"
    return subprocess.run([COMPOSE, *args], cwd=ROOT, capture_output=True, text=True, timeout=120)


@needs_compose
@pytest.mark.integration
def test_config_validates_with_the_example_env_file():
    proc = compose("--env-file", ".env.example", "-f", "docker-compose.yml", "config", "-q")
    assert proc.returncode == 0, proc.stderr


@needs_compose
@pytest.mark.integration
def test_secrets_are_required_not_defaulted(tmp_path):
    empty = tmp_path / "empty.env"
    empty.write_text("")
    proc = compose("--env-file", str(empty), "-f", "docker-compose.yml", "config", "-q")
    assert proc.returncode != 0 and "set it in .env" in proc.stderr


@needs_compose
@pytest.mark.integration
def test_resolved_stack_shape():
    proc = compose("--env-file", ".env.example", "-f", "docker-compose.yml", "--profile", "launch", "config")
    assert proc.returncode == 0, proc.stderr
    services = yaml.safe_load(proc.stdout)["services"]
    assert set(services) == {"postgres", "mlflow", "ray-head", "ray-worker", "launcher"}
    for name, svc in services.items():
        for port in svc.get("ports", []):
            host_ip = port.get("host_ip") if isinstance(port, dict) else str(port).split(":")[0]
            assert host_ip == "127.0.0.1", f"{name} publishes {port} beyond loopback"
    assert "ports" not in services["ray-worker"] and "ports" not in services["postgres"]
    for name in ("postgres", "mlflow", "ray-head"):
        assert "healthcheck" in services[name], name
    assert services["mlflow"]["depends_on"]["postgres"]["condition"] == "service_healthy"
    assert services["ray-worker"]["depends_on"]["ray-head"]["condition"] == "service_healthy"
    launcher = services["launcher"]
    assert {d: c["condition"] for d, c in launcher["depends_on"].items()} == {
        "ray-head": "service_healthy", "mlflow": "service_healthy"}
    env = launcher["environment"]
    assert env["RAY_ADDRESS"] == "auto" and env["MLFLOW_TRACKING_URI"] == "http://mlflow:5000"
    assert env["MLFLOW_TRACKING_USERNAME"] and env["MLFLOW_TRACKING_PASSWORD"]
    assert "geoadapt sweep run" in " ".join(launcher["command"] if isinstance(launcher["command"], list)
                                             else [launcher["command"]])
    assert "--app-name basic-auth" in (ROOT / "services/mlflow/entrypoint.sh").read_text()


@pytest.mark.exact
def test_no_secret_committed():
    assert not (ROOT / ".env").exists() or ".env" in (ROOT / ".gitignore").read_text().split()
    example = (ROOT / ".env.example").read_text()
    for line in example.splitlines():
        if "PASSWORD=" in line:
            assert "change-me" in line

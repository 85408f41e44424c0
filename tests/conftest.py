"""Session fixtures: a local two-CPU Ray bound to 127.0.0.1, a real ``mlflow server`` (sqlite backend, proxied
artifacts) started once, and a small base-policy store of seeded random policies. Each is started only when a
test asks for it."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


#: What a test may set in this process's environment (``mlflow.set_tracking_uri`` exports the URI; a command run
#: in process with ``--address`` exports Ray's) and later tests' subprocesses would inherit.
_LEAKY_ENV = ("MLFLOW_TRACKING_URI", "RAY_ADDRESS")


@pytest.fixture(autouse=True)
def _no_environment_leaks():
    """Each test leaves the variables of :data:`_LEAKY_ENV` as it found them."""
    before = {key: os.environ.get(key) for key in _LEAKY_ENV}
    yield
    for key, value in before.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


@pytest.fixture(scope="session")
def ray_local():
    """In-process Ray with 2 CPUs on loopback only; the sweep runner uses it instead of starting its own."""
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    import ray

    from geoadapt.sweep.run.actors import NAMESPACE

    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", namespace=NAMESPACE,
             log_to_driver=False, logging_level="WARNING")
    yield ray
    ray.shutdown()


@pytest.fixture
def cli_in_process(capsys, monkeypatch):
    """``cli_in_process(args, cwd=None) -> CompletedProcess``: ``geoadapt ARGS`` run in this process (its imports
    already loaded), with the exit code and the streams the console script (``sys.exit(main())``) gives: an error
    that escaped ``main`` would fail the test as it would fail the command."""
    import subprocess

    from geoadapt.cli import main

    def run(args: list[str], cwd: Path | None = None) -> subprocess.CompletedProcess:
        if cwd is not None:
            monkeypatch.chdir(cwd)
        capsys.readouterr()
        try:
            code = main(list(args))
        except SystemExit as exc:  # argparse's own exit
            code = exc.code if isinstance(exc.code, int) else 1
        out = capsys.readouterr()
        return subprocess.CompletedProcess(list(args), code, out.out, out.err)

    return run


@pytest.fixture(scope="module")
def cli_module():
    """``cli_module(args) -> CompletedProcess``: ``geoadapt ARGS`` in this process, as :func:`cli_in_process`, its
    streams captured by redirection, so that module-scoped fixtures can run commands too."""
    import contextlib
    import io
    import subprocess

    from geoadapt.cli import main

    def run(args: list[str]) -> subprocess.CompletedProcess:
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(list(args))
            except SystemExit as exc:  # argparse's own exit
                code = exc.code if isinstance(exc.code, int) else 1
        return subprocess.CompletedProcess(list(args), code, out.getvalue(), err.getvalue())

    return run


@pytest.fixture(scope="session")
def new_mlflow_store(tmp_path_factory):
    """``new_mlflow_store(path) -> uri``: an empty MLflow sqlite store at ``path``, copied from one migrated once
    per session (a fresh store's schema migration takes seconds; the copy, none)."""
    import shutil

    from mlflow.tracking import MlflowClient

    template = tmp_path_factory.mktemp("mlflow_template") / "mlflow.db"
    MlflowClient(tracking_uri=f"sqlite:///{template}").search_experiments()  # creates and migrates it

    def new(path: Path) -> str:
        shutil.copyfile(template, path)
        return f"sqlite:///{path}"

    return new


@pytest.fixture(scope="session")
def mlflow_server(tmp_path_factory):
    """``mlflow server`` on 127.0.0.1 with a sqlite backend and proxied artifacts; yields its URI."""
    from mlflow_process import Server

    server = Server(tmp_path_factory.mktemp("mlflow_server"))
    server.start()
    yield server.uri
    server.stop()


@pytest.fixture(scope="session")
def sweep_store(tmp_path_factory) -> Path:
    """A base-policy store of three seeded random policies (one per base goal), written with ``save_store``."""
    import torch

    from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig
    from geoadapt.policies.store import StoreEntry, save_store
    from geoadapt.tasks import BASE_GOALS, CarGoal

    entries = []
    for i, goal in enumerate(BASE_GOALS):
        gen = torch.Generator().manual_seed(100 + i)
        policy = GaussianMLPPolicy(PolicyConfig.of_task(CarGoal))
        with torch.no_grad():
            for p in policy.parameters():
                p.copy_(torch.randn(p.shape, generator=gen) * 0.5)
            policy.log_std.fill_(-1.0)
        policy.obs_norm.update(torch.randn((256, 8), generator=gen) * 4.0)
        entries.append(StoreEntry(name=f"base{i}", goal=goal, seed=i, policy=policy.freeze(), env={}, ppo={},
                                  env_steps=0, success_rate=0.0, eval_episodes=0, mean_return=0.0))
    return save_store(tmp_path_factory.mktemp("store") / "bases", entries)


# -- test tiers ------------------------------------------------------------------------------------------------
#: Every test carries exactly one of these markers (registered in pyproject.toml), so each tier can be run alone.
TIERS = ("exact", "smoke", "integration", "learning", "golden")


@pytest.hookimpl(tryfirst=True)  # before ``-m`` deselects anything: every collected test is checked
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    wrong = []
    for item in items:
        tiers = sorted({m.name for m in item.iter_markers() if m.name in TIERS})
        if len(tiers) != 1:
            wrong.append(f"  {item.nodeid}: {', '.join(tiers) if tiers else 'no tier'}")
    if wrong:
        raise pytest.UsageError(f"{len(wrong)} test(s) need exactly one tier marker ({', '.join(TIERS)}; "
                                "pytestmark = pytest.mark.<tier> for a whole file):\n" + "\n".join(wrong))

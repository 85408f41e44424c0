"""``geoadapt ui [--experiment NAME] [--tracking-uri URI] [--port N]``: the MLflow UI on a sweep's store.

Starts ``mlflow server`` on the store (``--tracking-uri``, else ``MLFLOW_TRACKING_URI``, else ``./mlflow.db``)
bound to 127.0.0.1, waits until it answers, prints the URL that opens the latest sweep's trials in MLflow's runs
table, and serves until Ctrl-C or SIGTERM (either stops the server; exit 0). That URL is the sweep's saved view
(:mod:`geoadapt.mlflow.view`: its trials, its swept params and metrics as columns, sorted by its metric) when the
sweep wrote one and the UI is of a version it is known to open in (:func:`geoadapt.mlflow.view.ui_supported`);
else the runs table in the "Model training" workflow filtered to the sweep's trials and sorted by its metric
(:func:`runs_url`), whose columns the browser chooses (README, "Comparing trials in MLflow").

A store that does not exist, or an experiment it does not hold, is one line and exit 2 before the server starts.
An ``http(s)`` tracking URI is a server already running: its URL is printed and nothing is started.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

from geoadapt.errors import UsageError
from geoadapt.mlflow.stores import local_store, require_store, resolve_tracking_uri
from geoadapt.mlflow.tags import PARENT_RUN_ID, VIEW_KEY, Role, role_filter, view_tag
from geoadapt.mlflow.view import ui_supported, view_url

HOST = "127.0.0.1"
DEFAULT_PORT = 5000
START_TIMEOUT_S = 240.0  # mlflow server took 44-82 s to answer on two busy cores here
VERSION_TIMEOUT_S = 5.0


def port_arg(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 1024 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"{port} is not in 1024..65535")
    return port


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--experiment", metavar="NAME", help="MLflow experiment of the sweep (default: the store's only "
                   "one)")
    p.add_argument("--tracking-uri", metavar="URI", help="MLflow store (default: MLFLOW_TRACKING_URI, else "
                   "sqlite:///./mlflow.db)")
    p.add_argument("--port", type=port_arg, metavar="N", help=f"port on {HOST} (default {DEFAULT_PORT}, else a free "
                   "one)")


def runs_url(base: str, experiment_id: str, parent_run_id: str | None = None, metric: str | None = None,
             mode: str = "max") -> str:
    """The URL of an experiment's runs table in the ML workflow (``workflowType=machine_learning``): with
    ``parent_run_id`` only that sweep's trials (flat rows: MLflow nests children only with browser-side state),
    sorted by ``metric`` (best first for ``mode``). The runs view reads ``searchFilter``, ``orderByKey`` and
    ``orderByAsc`` from the URL (MLflow 3.18)."""
    query: list[tuple[str, str]] = [("workflowType", "machine_learning")]
    if parent_run_id:
        query.append(("searchFilter", f"tags.{PARENT_RUN_ID} = '{parent_run_id}'"))
    if metric:
        query += [("orderByKey", f"metrics.`{metric}`"), ("orderByAsc", "true" if mode == "min" else "false")]
    text = urllib.parse.urlencode(query, quote_via=urllib.parse.quote, safe="'")
    return f"{base.rstrip('/')}/#/experiments/{experiment_id}/runs?{text}"


def saved_view(experiment_tags: dict[str, str], run_tags: dict[str, str], version: str | None) -> str | None:
    """The share key of a sweep's saved view: the one its parent run names, when the experiment holds it and the
    UI (MLflow ``version``) is one the view is known to open in; else None."""
    key = run_tags.get(VIEW_KEY)
    return key if key and view_tag(key) in experiment_tags and ui_supported(version) else None


def ui_version(uri: str) -> str | None:
    """The MLflow version a tracking server says it runs (its ``/version``); None if it does not answer."""
    try:
        with urllib.request.urlopen(uri.rstrip("/") + "/version", timeout=VERSION_TIMEOUT_S) as r:
            return r.read(64).decode(errors="replace").strip() or None
    except (urllib.error.URLError, OSError, ValueError):
        return None


def _server_url(uri: str, experiment_id: str, parent_run_id: str | None, metric: str | None, mode: str) -> str:
    """The URL a finished sweep on a tracking server is compared at: its saved view if it has one the server's UI
    opens, else its filtered runs table."""
    fallback = runs_url(uri, experiment_id, parent_run_id, metric, mode)
    version = ui_version(uri) if parent_run_id else None
    if not ui_supported(version):
        return fallback
    from geoadapt.mlflow.runs import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    try:
        key = saved_view(client.get_experiment(experiment_id).tags, client.get_run(parent_run_id).data.tags, version)
    except Exception:  # the server went away or refuses: a closing hint never fails a sweep that ran
        return fallback
    return view_url(uri, experiment_id, key) if key else fallback


def open_hint(tracking_uri: str, experiment: str, experiment_id: str | None, parent_run_id: str | None,
              metric: str | None = None, mode: str = "max", cwd: Path | None = None) -> str:
    """The line ``sweep run`` ends with: for a tracking server, the URL of the sweep's saved view, else of its runs
    table; for a local store, the ``geoadapt ui`` command that serves it (``--tracking-uri`` only where the default
    would not find it)."""
    if _is_server(tracking_uri) and experiment_id is not None:
        url = _server_url(tracking_uri, experiment_id, parent_run_id, metric, mode)
        return f"geoadapt sweep: compare the trials in MLflow: {url}"

    default = f"sqlite:///{(cwd or Path.cwd()).resolve() / 'mlflow.db'}"
    where = "" if tracking_uri in (default, resolve_tracking_uri(cwd=cwd)) else f" --tracking-uri {tracking_uri}"
    return f"geoadapt sweep: compare the trials in MLflow: geoadapt ui --experiment {experiment}{where}"


def _is_server(uri: str) -> bool:
    return uri.startswith(("http://", "https://"))


def _experiment(client, name: str | None, uri: str):
    """The experiment ``name`` (default: the store's only one besides Default), or one line naming the known ones."""
    found = [e for e in client.search_experiments(max_results=1000) if e.name != "Default"]
    names = sorted(e.name for e in found)
    known = f"known experiments: {', '.join(names)}" if names else "the store has no experiment"
    if name is None:
        if len(found) == 1:
            return found[0]
        raise UsageError(f"--experiment NAME is required ({known})")
    for exp in found:
        if exp.name == name:
            return exp
    raise UsageError(f"--experiment: no MLflow experiment named {name!r} at {uri} ({known})")


def latest_sweep_run(client, experiment_id: str):
    """The newest sweep parent run of the experiment (None: it holds no sweep)."""
    runs = client.search_runs([experiment_id], role_filter(Role.SWEEP), max_results=1,
                              order_by=["attributes.start_time DESC"])
    return runs[0] if runs else None


def experiment_url(client, base: str, experiment, version: str | None) -> str:
    """The URL that opens the experiment's latest sweep in the UI of MLflow ``version`` at ``base``: its saved view
    (:func:`saved_view`), else its trials filtered and sorted (:func:`runs_url`)."""
    run = latest_sweep_run(client, experiment.experiment_id)
    key = saved_view(experiment.tags, run.data.tags, version) if run is not None else None
    if key is not None:
        return view_url(base, experiment.experiment_id, key)
    params = run.data.params if run is not None else {}
    return runs_url(base, experiment.experiment_id, run.info.run_id if run is not None else None,
                    params.get("metric"), params.get("mode", "max"))


def port_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind((HOST, port))
        except OSError:
            return False
        return True


def _free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def choose_port(port: int | None) -> int:
    if port is not None:
        if not port_free(port):
            raise UsageError(f"--port: {port} is already in use on {HOST}")
        return port
    return DEFAULT_PORT if port_free(DEFAULT_PORT) else _free_port()


class Server:
    """``mlflow server`` on ``HOST`` in a session of its own, so that :meth:`stop` ends it (and its workers) by its
    pid; its output goes to a log file beside the store."""

    def __init__(self, uri: str, port: int, artifacts: Path, log_path: Path) -> None:
        self.url = f"http://{HOST}:{port}"
        self.log_path = log_path
        env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false", "MLFLOW_DISABLE_TELEMETRY": "true",
               "DO_NOT_TRACK": "true"}
        cmd = [sys.executable, "-m", "mlflow", "server", "--backend-store-uri", uri, "--artifacts-destination",
               str(artifacts), "--serve-artifacts", "--host", HOST, "--port", str(port), "--workers", "1"]
        with open(log_path, "ab") as log:
            self.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                         env=env, start_new_session=True)

    def _last_line(self) -> str:
        try:
            lines = [ln.strip() for ln in self.log_path.read_text(errors="replace").splitlines() if ln.strip()]
        except OSError:
            return ""
        return (lines or [""])[-1][:300]

    def wait_healthy(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise UsageError(f"mlflow server exited ({self.proc.returncode}): {self._last_line()} "
                                 f"(log: {self.log_path})")
            try:
                with urllib.request.urlopen(self.url + "/health", timeout=2) as r:
                    if r.status == 200:
                        return
            except (urllib.error.URLError, OSError):
                pass
            time.sleep(0.5)
        raise UsageError(f"mlflow server did not answer at {self.url} within {timeout:.0f} s (log: {self.log_path})")

    def stop(self) -> None:
        """SIGTERM to the server's process group, then SIGKILL if it lingers."""
        for sig, wait in ((signal.SIGTERM, 15), (signal.SIGKILL, 5)):
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.proc.wait(wait)
                break
            except subprocess.TimeoutExpired:
                continue


def mlflow_version() -> str:
    """The installed MLflow's version: the UI that :class:`Server` serves (read from its metadata: no import)."""
    from importlib.metadata import version

    return version("mlflow")


def _local_paths(uri: str) -> tuple[Path, Path]:
    """Artifacts destination and server log beside a local store."""
    store = local_store(uri)
    root = store.parent if store is not None and store.suffix == ".db" else (store or Path.cwd())
    return root / "mlartifacts", root / "mlflow-ui.log"


def _terminate(signum, frame) -> None:
    """Ctrl-C and SIGTERM stop the server (SIGINT too when the shell started this command with it ignored, as a
    background job of a script is)."""
    raise KeyboardInterrupt


def serve(uri: str, port: int, client, experiment) -> int:
    artifacts, log_path = _local_paths(uri)
    print(f"geoadapt ui: starting mlflow server on {HOST}:{port} (log: {log_path}); this can take a minute",
          file=sys.stderr, flush=True)
    previous = {sig: signal.signal(sig, _terminate) for sig in (signal.SIGINT, signal.SIGTERM)}
    server = None
    try:
        server = Server(uri, port, artifacts, log_path)
        server.wait_healthy(START_TIMEOUT_S)
        print(f"geoadapt ui: experiment {experiment.name!r}; Ctrl-C stops the server", file=sys.stderr, flush=True)
        print(experiment_url(client, server.url, experiment, mlflow_version()), flush=True)
        while server.proc.poll() is None:
            time.sleep(0.5)
        print(f"geoadapt ui: mlflow server exited ({server.proc.returncode}) (log: {log_path})", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("geoadapt ui: stopped", file=sys.stderr)
        return 0
    finally:
        if server is not None:
            server.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def run(args: argparse.Namespace) -> int:
    from geoadapt.commands._args import quiet_mlflow

    uri = resolve_tracking_uri(args.tracking_uri)
    if _is_server(uri):
        if args.port is not None:
            raise UsageError(f"--port: {uri} is a running server; nothing to start")
    else:  # before MLflow is imported: a missing store is said at once
        require_store(uri, "--tracking-uri" if args.tracking_uri else "tracking uri")
    quiet_mlflow()
    from geoadapt.mlflow.runs import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    experiment = _experiment(client, args.experiment, uri)
    if _is_server(uri):
        print(experiment_url(client, uri, experiment, ui_version(uri)))
        return 0
    return serve(uri, choose_port(args.port), client, experiment)

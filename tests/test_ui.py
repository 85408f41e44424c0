"""``geoadapt ui``: its argument errors and URL form (no server), what a sweep writes for the UI's landing (the
experiment's kind, the parent run's note), and, end to end in headless Chromium with a new profile (no scripted UI
state): a no-op sweep's store served by ``geoadapt ui``, and the sweep's saved view of a quickstart-sized store
on the session's tracking server, its columns and their values (the path docs/mlflow_ui.png is taken by)."""

from __future__ import annotations

import contextlib
import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from geoadapt.commands import ui

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEWPORT = {"width": 2400, "height": 1400}  # a wide screen: the assistant panel a new profile opens, and every column
NOOP = """\
name: uisweep
description: four no-op trials for the UI
trial_fn: noop
fixed: {target_class: hard_switch, iterations: 2}
space:
  optimiser: {grid: [cem, sgd]}
  epsilon: {grid: [0.1, 0.3]}
"""


def quickstart_noop() -> str:
    """The shipped quickstart's space (its 26 trials) run by no-op trials, under the experiment ``uisweep``."""
    import yaml

    from geoadapt.sweep.spec.load import spec_path

    spec = yaml.safe_load(spec_path("quickstart").read_text())
    spec.update(name="uisweep", description="the quickstart's trials, no-op, for the UI", trial_fn="noop",
                tracking={"experiment": "uisweep"})
    spec["fixed"] = {**spec.get("fixed", {}), "iterations": 2}
    return yaml.safe_dump(spec, sort_keys=False)


QUICKSTART_TRIALS = 26


def _one_line(proc: subprocess.CompletedProcess, *words: str) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


@pytest.mark.exact
def test_the_url_opens_the_runs_table_of_the_sweeps_trials_in_the_ml_workflow():
    # the form measured on MLflow 3.18: ML workflow, the parent's children as flat rows, sorted by the metric
    assert ui.runs_url("http://127.0.0.1:5000", "3", "abc", "eval/success_rate") == (
        "http://127.0.0.1:5000/#/experiments/3/runs?workflowType=machine_learning&searchFilter=tags.mlflow."
        "parentRunId%20%3D%20'abc'&orderByKey=metrics.%60eval%2Fsuccess_rate%60&orderByAsc=false")
    assert ui.runs_url("http://h:1/", "7", None, "train/loss", "min").endswith(
        "/#/experiments/7/runs?workflowType=machine_learning&orderByKey=metrics.%60train%2Floss%60&orderByAsc=true")
    assert ui.runs_url("http://h:1", "7") == "http://h:1/#/experiments/7/runs?workflowType=machine_learning"


@pytest.mark.exact
def test_after_a_sweep_the_hint_is_the_url_or_the_ui_command(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    # a server that does not say its version (here: none listens) gets the filtered URL, never a view's
    away = f"http://127.0.0.1:{ui._free_port()}"
    hint = ui.open_hint(away, "qs", "4", "p1", "eval/success_rate", "max", cwd=tmp_path)
    assert hint == "geoadapt sweep: compare the trials in MLflow: " + ui.runs_url(away, "4", "p1", "eval/success_rate")
    default = f"sqlite:///{tmp_path.resolve() / 'mlflow.db'}"
    assert ui.open_hint(default, "qs", "4", "p1", cwd=tmp_path) == (
        "geoadapt sweep: compare the trials in MLflow: geoadapt ui --experiment qs")
    assert ui.open_hint("sqlite:////elsewhere/m.db", "qs", "4", "p1", cwd=tmp_path) == (
        "geoadapt sweep: compare the trials in MLflow: geoadapt ui --experiment qs --tracking-uri "
        "sqlite:////elsewhere/m.db")


@pytest.mark.exact
def test_argument_errors_are_one_line_before_any_server(cli_in_process, new_mlflow_store, tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    started = []
    monkeypatch.setattr(ui, "Server", lambda *a, **k: started.append(a) or pytest.fail("a server was started"))
    _one_line(cli_in_process(["ui", "--experiment", "x"], cwd=tmp_path), "no MLflow store", "mlflow.db")
    _one_line(cli_in_process(["ui", "--port", "80"], cwd=tmp_path), "--port", "1024..65535")
    _one_line(cli_in_process(["ui", "--port", "abc"], cwd=tmp_path), "--port", "not an integer")
    _one_line(cli_in_process(["ui", "--experimnt", "x"], cwd=tmp_path), "--experiment")  # did you mean
    uri = new_mlflow_store(tmp_path / "mlflow.db")
    _one_line(cli_in_process(["ui"], cwd=tmp_path), "--experiment NAME is required", "the store has no experiment")
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    for name in ("quickstart", "sawyer"):
        client.create_experiment(name)
    line = _one_line(cli_in_process(["ui", "--experiment", "quickstrat"], cwd=tmp_path), "'quickstrat'",
                     "known experiments: quickstart, sawyer")
    assert "Default" not in line
    _one_line(cli_in_process(["ui"], cwd=tmp_path), "--experiment NAME is required", "quickstart, sawyer")
    _one_line(cli_in_process(["ui", "--tracking-uri", f"sqlite:///{tmp_path / 'no.db'}", "--experiment", "x"],
                             cwd=tmp_path), "--tracking-uri", "no.db")
    with socket.socket() as busy:
        busy.bind((ui.HOST, 0))
        busy.listen()
        port = busy.getsockname()[1]
        _one_line(cli_in_process(["ui", "--experiment", "sawyer", "--port", str(port)], cwd=tmp_path), "--port",
                  "already in use")
    assert started == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mlflow.db"]  # no log, no artifacts directory


@pytest.mark.exact
def test_a_sweep_tags_its_experiment_as_model_training_and_describes_itself(tmp_path, new_mlflow_store):
    from mlflow.tracking import MlflowClient

    from geoadapt.sweep.run.runner import sweep_note
    from geoadapt.sweep.spec import load_spec, parse_spec
    from geoadapt.sweep.tracking.mlflow_runs import SweepTracker

    loaded = parse_spec(NOOP)
    note = sweep_note(loaded)
    assert note.splitlines()[0] == "**Sweep uisweep**: four no-op trials for the UI"
    assert "4 trials (grid search)" in note and "`eval/success_rate` (max)" in note
    assert note.splitlines()[-1] == "Reproduce: `geoadapt sweep run SPEC.yaml`"
    (tmp_path / "mine.yaml").write_text(NOOP)
    mine = sweep_note(load_spec(tmp_path / "mine.yaml"))
    assert mine.endswith(f"`geoadapt sweep run {tmp_path.resolve()}/mine.yaml`")
    assert sweep_note(load_spec("quickstart")).endswith("`geoadapt sweep run quickstart`")
    uri = new_mlflow_store(tmp_path / "mlflow.db")
    client = MlflowClient(tracking_uri=uri)
    client.create_experiment("old")  # made before the tag: it is tagged when a sweep tracks to it
    for experiment in ("uisweep", "old"):
        tracker = SweepTracker(tmp_path / experiment, uri, experiment)
        parent = tracker.start_sweep("uisweep", NOOP, loaded.hash, {"trials": 4}, note=note)
        assert tracker.pump(force=True)
        parent = tracker.parent_run_id
        run = client.get_run(parent)
        assert run.info.run_name == "uisweep" and run.data.tags["mlflow.note.content"] == note
        exp = client.get_experiment_by_name(experiment)
        assert exp.tags["mlflow.experimentKind"] == "custom_model_development"


# -- end to end ----------------------------------------------------------------------------------------------------
def _env() -> dict[str, str]:
    root = str(Path(__file__).resolve().parents[1])
    inherited = {k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "RAY_ADDRESS")}  # ./mlflow.db
    return {**inherited, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep),
            "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}


def _read_url(proc: subprocess.Popen, timeout: float) -> str:
    """The first stdout line of ``geoadapt ui`` (its URL), within ``timeout`` seconds."""
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if sel.select(timeout=1.0):
            line = proc.stdout.readline()
            if line:
                return line.strip()
        if proc.poll() is not None:
            break
    pytest.fail(f"geoadapt ui printed no URL in {timeout:.0f} s (rc {proc.poll()})")


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(1)
        return s.connect_ex((ui.HOST, port)) == 0


@contextlib.contextmanager
def _new_browser(url: str, timeout_s: float):
    """A page of headless Chromium with a new profile (no local storage, no clicks) on ``url``; nothing but the
    server behind ``url`` is reached."""
    from playwright.sync_api import sync_playwright

    origin = url.split("/#", 1)[0]
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=FLAGS)
        try:
            context = browser.new_context(viewport=VIEWPORT, service_workers="block")
            context.route("**/*", lambda route: route.continue_() if route.request.url.startswith(origin + "/")
                          else route.abort())
            page = context.new_page()
            page.set_default_timeout(timeout_s * 1000)
            page.goto(url, wait_until="domcontentloaded")
            yield page
        finally:
            browser.close()


def _page_text(url: str, names: list[str], timeout_s: float, shot: Path) -> str:
    """The runs page at ``url`` as a user opens it, once the trials' names show (and a screenshot of it at
    ``shot``, to look at when this fails)."""
    with _new_browser(url, timeout_s) as page:
        for name in names:
            page.get_by_text(name, exact=True).first.wait_for(state="visible")
        page.get_by_text("eval/success_rate").first.wait_for(state="visible")
        page.screenshot(path=str(shot))
        return page.inner_text("body")


_GRID_JS = """() => ({
    headers: [...document.querySelectorAll('.ag-header-cell[col-id]')].map(h => [h.getAttribute('col-id'),
        h.innerText.trim(), h.getBoundingClientRect().left]),
    cells: [...document.querySelectorAll('.ag-row[row-id]')].flatMap(r => [...r.querySelectorAll('.ag-cell[col-id]')]
        .map(c => [r.getAttribute('row-id'), Number(r.getAttribute('row-index')), c.getAttribute('col-id'),
                   c.innerText.trim()])),
})"""


def _grid(url: str, columns: list[str], rows: int, timeout_s: float, shot: Path) -> tuple[list[str], dict, str]:
    """The runs table at ``url`` in a new browser, once the ``columns`` (header texts) and ``rows`` rows show: the
    column ids left to right, {run id: {"index": row index, column id: cell text}} and the page's text."""
    with _new_browser(url, timeout_s) as page:
        for name in columns:
            page.locator(".ag-header-cell", has_text=name).first.wait_for(state="visible")
        page.wait_for_function(f"() => document.querySelectorAll('.ag-center-cols-container .ag-row[row-id]')"
                               f".length >= {rows}")
        page.wait_for_timeout(1000)  # the cells of the last rows
        page.screenshot(path=str(shot))
        grid, text = page.evaluate(_GRID_JS), page.inner_text("body")
    order = [col for col, _, _ in sorted(grid["headers"], key=lambda h: h[2])]
    table: dict[str, dict] = {}
    for run_id, index, col, cell in grid["cells"]:
        table.setdefault(run_id, {"index": index})[col] = cell
    return order, table, text


def _rows(table: dict) -> list[dict]:
    return sorted(table.values(), key=lambda row: row["index"])


def _need_browser() -> None:
    if not CHROMIUM.exists():
        if os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM} is missing: CI must install Debian's chromium (apt-get install chromium)")
        pytest.skip(f"{CHROMIUM} is missing (Debian's chromium package)")
    pytest.importorskip("playwright.sync_api", reason="playwright (pip package) is not installed")


def _noop_sweep(tmp_path: Path) -> list[str]:
    """Run the quickstart's 26 trials as no-op trials into ./mlflow.db; the trials' run names, best
    ``eval/success_rate`` first."""
    (tmp_path / "uisweep.yaml").write_text(quickstart_noop())
    proc = subprocess.run([sys.executable, "-m", "geoadapt.cli", "sweep", "run", "uisweep.yaml", "--quiet"],
                          cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stderr.strip().splitlines()[-1] == (
        "geoadapt sweep: compare the trials in MLflow: geoadapt ui --experiment uisweep"), proc.stderr[-2000:]
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp = client.get_experiment_by_name("uisweep")
    assert exp.tags["mlflow.experimentKind"] == "custom_model_development"
    parent = client.search_runs([exp.experiment_id], "tags.`geoadapt.role` = 'sweep'")[0]
    note = parent.data.tags["mlflow.note.content"]
    assert parent.info.run_name == "uisweep" and note.startswith("**Sweep uisweep**: the quickstart's trials, no-op")
    assert note.endswith(f"Reproduce: `geoadapt sweep run {tmp_path.resolve()}/uisweep.yaml`")
    assert f"{QUICKSTART_TRIALS} trials" in note
    runs = client.search_runs([exp.experiment_id], "tags.`geoadapt.role` = 'trial'")
    assert len(runs) == QUICKSTART_TRIALS and len({r.info.run_name for r in runs}) == QUICKSTART_TRIALS
    assert all("eval/success_rate" in r.data.metrics for r in runs)
    assert {r.data.tags["mlflow.parentRunId"] for r in runs} == {parent.info.run_id}
    return [r.info.run_name for r in sorted(runs, key=lambda r: -r.data.metrics["eval/success_rate"])]


@pytest.mark.integration
def test_a_users_browser_on_the_printed_url_shows_the_trials_and_their_success(tmp_path):
    """A real sweep (no-op trials over the quickstart's space) wrote its view at start: ``geoadapt ui`` prints its
    URL, and a new browser sees the trials ranked by success with the swept params and the success as columns."""
    _need_browser()
    names = _noop_sweep(tmp_path)
    port = ui._free_port()
    proc = subprocess.Popen([sys.executable, "-m", "geoadapt.cli", "ui", "--experiment", "uisweep", "--port",
                             str(port)], cwd=tmp_path, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        url = _read_url(proc, timeout=ui.START_TIMEOUT_S + 30)
        assert url.startswith(f"http://127.0.0.1:{port}/#/experiments/") and "viewStateShareKey=" in url
        columns = ["eval/success_rate", "target_class", "optimiser", "demo_timesteps", "epsilon"]
        order, table, text = _grid(url, columns, QUICKSTART_TRIALS, timeout_s=120, shot=tmp_path / "ui.png")
        assert "Sort: eval/success_rate" in text
        keys = ["metrics.`eval/success_rate`"] + [f"params.`{c}`" for c in columns[1:]]
        assert [c for c in order if c.startswith(("metrics.", "params."))] == keys
        # every trial, ranked by its success, each with its values
        rows = _rows(table)
        assert [row["attributes.`Run Name`"].splitlines()[-1] for row in rows] == names
        assert all(row[k] for row in rows for k in keys)
        success = [float(row["metrics.`eval/success_rate`"]) for row in rows]
        assert success == sorted(success, reverse=True)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)  # Ctrl-C: it stops its server
        try:
            rc = proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            rc = proc.wait(timeout=30)
    err = proc.stderr.read()
    assert rc == 0, err[-3000:]
    assert "geoadapt ui: stopped" in err and "Traceback" not in err
    assert not _listening(port)  # the server went with it


@pytest.mark.integration
def test_a_new_browser_on_the_sweeps_view_sees_its_columns_with_their_values(tmp_path, mlflow_server,
                                                                             cli_in_process):
    """The published quickstart's 26 trial runs as its sweep's tracker writes them (tests/quickstart_runs.py), on
    the session's tracking server: ``geoadapt ui`` and the sweep's closing hint print the view's URL, and a browser
    that never saw the experiment sees its trials ranked by success, the metrics and the swept params as columns in
    that order, every cell the run's value; the screenshot script takes its picture from the same URL."""
    _need_browser()
    from mlflow.tracking import MlflowClient
    from quickstart_runs import TRIALS, log_quickstart

    from geoadapt.mlflow.tags import VIEW_KEY
    from geoadapt.mlflow.view import view_url

    experiment, parent = log_quickstart(mlflow_server, tmp_path / "sweep")
    proc = cli_in_process(["ui", "--tracking-uri", mlflow_server, "--experiment", experiment], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    url = proc.stdout.strip()
    client = MlflowClient(tracking_uri=mlflow_server)
    exp = client.get_experiment_by_name(experiment)
    assert url == view_url(mlflow_server, exp.experiment_id, client.get_run(parent).data.tags[VIEW_KEY])
    assert ui.open_hint(mlflow_server, experiment, exp.experiment_id, parent, "eval/success_rate") == (
        f"geoadapt sweep: compare the trials in MLflow: {url}")
    trials = client.search_runs([exp.experiment_id], f"tags.`mlflow.parentRunId` = '{parent}'", max_results=100)
    assert len(trials) == TRIALS

    metrics = ["eval/success_rate", "eval/switch_rate"]
    params = ["target_class", "optimiser", "demo_timesteps", "epsilon", "prior"]
    order, table, text = _grid(url, metrics + params, TRIALS, timeout_s=120, shot=tmp_path / "view.png")
    assert "Sort: eval/success_rate" in text and "Sweep quickstart_rigid" in text  # the view, by its name
    keys = [f"metrics.`{m}`" for m in metrics] + [f"params.`{p}`" for p in params]
    assert [c for c in order if c.startswith(("metrics.", "params."))] == keys
    assert set(table) == {r.info.run_id for r in trials}
    for run in trials:
        row = table[run.info.run_id]
        assert row["attributes.`Run Name`"].splitlines()[-1] == run.info.run_name
        assert [row[f"params.`{p}`"] for p in params] == [run.data.params[p] for p in params]
        assert [float(row[f"metrics.`{m}`"]) for m in metrics] == [run.data.metrics[m] for m in metrics]
    success = [float(row["metrics.`eval/success_rate`"]) for row in _rows(table)]
    assert success == sorted(success, reverse=True) and len(set(success)) > 10

    # docs/mlflow_ui.png's path: the script opens the same URL (on this server) and says what it shows
    script = Path(__file__).resolve().parents[1] / "scripts" / "mlflow_ui_screenshot.py"
    out = tmp_path / "mlflow_ui.png"
    shot = subprocess.run([sys.executable, str(script), "--server", mlflow_server, "--experiment", experiment,
                           "--out", str(out)], env=_env(), capture_output=True, text=True, timeout=400)
    assert shot.returncode == 0, shot.stderr[-2000:]
    assert out.stat().st_size > 30_000
    shown = json.loads(out.with_suffix(".json").read_text())
    assert shown["experiment"] == experiment and shown["view"] == "Sweep quickstart_rigid"
    by_name = {r.info.run_name: r for r in trials}
    assert sorted(r["run_name"] for r in shown["runs"]) == sorted(by_name)
    for row in shown["runs"]:
        run = by_name[row["run_name"]]
        assert row["params"] == {p: run.data.params[p] for p in params}
        assert row["metrics"] == {m: run.data.metrics[m] for m in metrics}

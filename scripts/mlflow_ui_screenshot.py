"""Screenshot of the MLflow UI comparing a sweep's trials, for the README.

Starts its own ``mlflow server`` on 127.0.0.1 over the given backend store (or uses a running one, ``--server``),
opens in headless Chromium (Debian's ``/usr/bin/chromium`` driven by Playwright) the URL ``geoadapt ui`` prints
for the experiment, and writes a PNG of the runs table. Optionally also the compare-runs view of the trials
(``--compare-out``). A server it started is stopped (by its pid) in all cases.

When the latest sweep wrote its saved view (:mod:`geoadapt.mlflow.view`) and the server's UI opens it, that URL is
the view's: the page shows what a browser that never saw the experiment shows (the view's rows, sort and columns);
only the UI's own chrome is set in local storage first (below, less the runs page's state). Otherwise (a store
written before the views, another MLflow) the table only nests children and shows param/metric columns when the
UI's persisted state says so; that state lives in the browser's local storage under keys that are internals of
the UI (read from the JS bundle of MLflow 3.18, ``mlflow/server/js/build/static/js``), so the script writes them
before the page loads, with ``--params`` and ``--metrics`` as the columns:

- ``MLflowLocalStorage-1.1-ExperimentPage-["<experiment id>"]-ReactComponentState`` (``LocalStorageUtils``,
  scope ``ExperimentPage`` + ``JSON.stringify(experimentIds.sort())``): the runs page state, i.e.
  ``selectedColumns`` (column keys ``params.`seed``` / ``metrics.`eval/success_rate```), ``columnOrder`` and
  ``columnWidths`` (by ag-grid column id; widths apply only to columns listed in the order), ``runsExpanded``
  {parent run id: true}, ... merged with the search facets (``orderByKey`` = start time, which nests children);
- ``useLocalStorage`` keys (``<key>_v<version>``, JSON values): ``mlflow.assistant.panelOpen_v1`` (false) and
  ``mlflow.assistant.fab.autoOpenedOnFirstLoad_v1`` (true) keep the assistant panel closed (the navigation
  sidebar's state is not persisted: its toggle button is clicked); ``mlflow.workflowType_v1``
  ("machine_learning"), ``mlflow.settings.telemetry.enabled_v1`` (false),
  ``mlflow.telemetry.info.alert.dismissed_v1`` (true).

Every request the page makes to anything but the server on 127.0.0.1 is aborted.

Usage::

    .venv/bin/python scripts/mlflow_ui_screenshot.py --backend-store-uri sqlite:///PATH/mlflow.db \\
        --experiment NAME --out docs/mlflow_ui.png [--compare-out docs/mlflow_compare.png] [--port P]
    .venv/bin/python scripts/mlflow_ui_screenshot.py --server http://127.0.0.1:PORT --experiment NAME --out ...

Beside the PNG it writes ``docs/mlflow_ui.json`` (``--manifest``): the runs shown, with the params and metrics of
the columns shown, which ``tests/test_mlflow_ui_screenshot.py`` holds against the committed results table of the
same sweep.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from geoadapt.files import atomic_build
from geoadapt.mlflow.view import FIXED_COLUMNS, column_key, column_width

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]
DEFAULT_PARAMS = ["target_class", "optimiser", "demo_timesteps", "epsilon", "seed"]
DEFAULT_METRICS = ["eval/success_rate", "eval/switch_rate", "data/demo_timesteps", "time/wall_s"]
HOST = "127.0.0.1"
LOCAL_STORAGE_VERSION = "1.1"  # the UI's LocalStorageUtils.version


class UsageError(Exception):
    """Bad input: reported on one line, exit 2."""


# -- arguments --------------------------------------------------------------------------------------------------
def _name_list(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError("expected a comma-separated list of names")
    return names


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 1024 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"{port} is not in 1024..65535")
    return port


def _png_path(text: str) -> Path:
    path = Path(text)
    if path.suffix.lower() != ".png":
        raise argparse.ArgumentTypeError(f"{text}: must end in .png")
    if not path.parent.resolve().is_dir():
        raise argparse.ArgumentTypeError(f"{text}: directory {path.parent} does not exist")
    return path


def _server_url(text: str) -> str:
    if not re.fullmatch(r"http://127\.0\.0\.1:\d{2,5}/?", text):
        raise argparse.ArgumentTypeError(f"{text}: expected http://127.0.0.1:PORT (loopback only)")
    return text.rstrip("/")


class _Parser(argparse.ArgumentParser):
    """Argument errors on one line (no usage block), exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(description=__doc__.split("\n\n")[0])
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--backend-store-uri", help="MLflow backend store to serve, e.g. sqlite:///runs/mlflow.db")
    where.add_argument("--server", type=_server_url, help="a running MLflow server on 127.0.0.1 to use instead, "
                       "e.g. http://127.0.0.1:5000")
    p.add_argument("--experiment", required=True, help="experiment name")
    p.add_argument("--out", required=True, type=_png_path, help="PNG of the runs table")
    p.add_argument("--compare-out", type=_png_path, help="also a PNG of the compare-runs view of the trials")
    p.add_argument("--manifest", type=Path, help="JSON of the runs the PNG shows, their params and metrics "
                   "(default: beside --out, .json)")
    p.add_argument("--port", type=_port, help="server port on 127.0.0.1 (default: a free one)")
    p.add_argument("--params", type=_name_list, default=DEFAULT_PARAMS, help="comma-separated param columns")
    p.add_argument("--metrics", type=_name_list, default=DEFAULT_METRICS, help="comma-separated metric columns")
    p.add_argument("--width", type=int, default=1800, help="viewport width in CSS pixels (default 1800)")
    p.add_argument("--scale", type=float, default=1.0, help="device pixels per CSS pixel (default 1)")
    p.add_argument("--timeout", type=float, default=90.0, help="seconds to wait for the server and the page")
    return p


def check_store(uri: str) -> None:
    """A sqlite store must exist (the server would otherwise create an empty one)."""
    if uri.startswith("sqlite:///"):
        path = Path(urllib.parse.unquote(uri[len("sqlite:///"):].split("?")[0]))
        if not path.is_absolute():
            path = Path.cwd() / path
        if not path.is_file():
            raise UsageError(f"--backend-store-uri: no such database file {path}")
    elif "://" not in uri:
        raise UsageError(f"--backend-store-uri: not a URI: {uri!r} (e.g. sqlite:///PATH/mlflow.db)")


def port_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind((HOST, port))
        except OSError:
            return False
        return True


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


# -- the server ---------------------------------------------------------------------------------------------
class Server:
    """``mlflow server`` on 127.0.0.1 in its own process group; ``stop`` ends that group by the server's pid."""

    def __init__(self, store_uri: str | None, port: int, workdir: Path) -> None:
        """``store_uri`` None: the server already runs at ``port`` (``--server``); nothing is started or stopped."""
        self.url = f"http://{HOST}:{port}"
        self.proc: subprocess.Popen | None = None
        self.log_path = workdir / "server.log"
        if store_uri is None:
            return
        env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false", "MLFLOW_DISABLE_TELEMETRY": "true",
               "DO_NOT_TRACK": "true"}
        cmd = [sys.executable, "-m", "mlflow", "server", "--backend-store-uri", store_uri,
               "--artifacts-destination", str(workdir / "artifacts"), "--serve-artifacts",
               "--host", HOST, "--port", str(port), "--workers", "1"]
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                         env=env, start_new_session=True)

    def log_tail(self) -> str:
        """The server log's last exception line (or its last line)."""
        try:
            lines = [ln.strip() for ln in self.log_path.read_text(errors="replace").splitlines() if ln.strip()]
        except OSError:
            return ""
        errors = [ln for ln in lines if re.match(r"^[\w.]+(Error|Exception)\b", ln)]
        return (errors or lines or [""])[-1][:300]

    def wait_healthy(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc is not None and self.proc.poll() is not None:
                raise UsageError(f"--backend-store-uri: mlflow server exited ({self.proc.returncode}): "
                                 f"{self.log_tail()}")
            try:
                with urllib.request.urlopen(self.url + "/health", timeout=2) as r:
                    if r.status == 200:
                        return
            except (urllib.error.URLError, OSError):
                pass
            time.sleep(0.5)
        raise RuntimeError(f"mlflow server not healthy at {self.url} after {timeout:.0f} s: {self.log_tail()}")

    def api(self, path: str, body: dict[str, Any] | None = None) -> dict[str, Any]:
        url = f"{self.url}/api/2.0/mlflow/{path}"
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(url, data=data, headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(req, timeout=30) as r:
            return json.loads(r.read())

    def stop(self) -> None:
        if self.proc is None:
            return
        if self.proc.poll() is None:
            for sig, wait in ((signal.SIGTERM, 10), (signal.SIGKILL, 5)):
                try:
                    os.killpg(self.proc.pid, sig)
                except ProcessLookupError:
                    break
                try:
                    self.proc.wait(wait)
                    break
                except subprocess.TimeoutExpired:
                    continue
        else:  # the server itself is gone; make sure no worker of its group lingers
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


# -- what to show ---------------------------------------------------------------------------------------------
def find_runs(server: Server, experiment: str) -> tuple[str, list[dict[str, Any]]]:
    """The experiment's id and its active runs (info + tags), newest first."""
    try:
        exp = server.api("experiments/get-by-name?" + urllib.parse.urlencode({"experiment_name": experiment}))
    except urllib.error.HTTPError as e:
        if e.code == 404:
            raise UsageError(f"--experiment: no experiment named {experiment!r} in the store") from None
        raise
    if exp["experiment"].get("lifecycle_stage") == "deleted":
        raise UsageError(f"--experiment: experiment {experiment!r} is deleted")
    exp_id = exp["experiment"]["experiment_id"]
    runs: list[dict[str, Any]] = []
    token = None
    while True:
        body: dict[str, Any] = {"experiment_ids": [exp_id], "max_results": 1000, "run_view_type": "ACTIVE_ONLY",
                                "order_by": ["attributes.start_time DESC"]}
        if token:
            body["page_token"] = token
        page = server.api("runs/search", body)
        runs.extend(page.get("runs", []))
        token = page.get("next_page_token")
        if not token:
            break
    if not runs:
        raise UsageError(f"--experiment: experiment {experiment!r} has no runs")
    return exp_id, runs


def _tags(run: dict[str, Any]) -> dict[str, str]:
    return {t["key"]: t.get("value", "") for t in run.get("data", {}).get("tags", [])}


def parents_and_trials(runs: list[dict[str, Any]]) -> tuple[list[str], list[str]]:
    """Run ids of the parents (runs other runs name as ``mlflow.parentRunId``) and of their children."""
    ids = {r["info"]["run_id"] for r in runs}
    children = [(r["info"]["run_id"], _tags(r).get("mlflow.parentRunId")) for r in runs]
    parents = sorted({p for _, p in children if p in ids})
    trials = [c for c, p in children if p in ids]
    return parents, trials


def runs_page_state(params: list[str], metrics: list[str], parents: list[str]) -> dict[str, Any]:
    """The runs page's persisted state: chosen columns in the given order and wide enough for their headers,
    parents expanded, default search facets (ordering by start time is what nests children)."""
    columns = {column_key("params", p): column_width(p) for p in params}
    columns.update({column_key("metrics", m): column_width(m) for m in metrics})
    widths = {**FIXED_COLUMNS, **columns}
    return {
        "searchFilter": "", "orderByKey": "attributes.start_time", "orderByAsc": False, "startTime": "ALL",
        "lifecycleFilter": "Active", "datasetsFilter": [], "modelVersionFilter": "All Runs",
        "selectedColumns": list(columns), "columnOrder": list(widths), "columnWidths": widths,
        "runsExpanded": {p: True for p in parents}, "runsPinned": [], "runsHidden": [], "runsVisibilityMap": {},
        "runsHiddenMode": "SHOW_ALL", "compareRunCharts": None, "compareRunSections": None,
        "viewMaximized": False, "runListHidden": False, "isAccordionReordered": False,
        "useGroupedValuesInCharts": True, "hideEmptyCharts": True, "groupBy": None, "groupsExpanded": {},
        "autoRefreshEnabled": False,
        "globalLineChartConfig": {"xAxisKey": "step", "lineSmoothness": 0, "selectedXAxisMetricKey": ""},
    }


def local_storage(exp_id: str, page_state: dict[str, Any] | None) -> dict[str, str]:
    """Local-storage entries (key -> JSON text) written before the app loads: the UI's chrome, and the runs page's
    state unless it is None (a saved view gives it)."""
    page_key = "-".join(["MLflowLocalStorage", LOCAL_STORAGE_VERSION, "ExperimentPage", json.dumps([exp_id]),
                         "ReactComponentState"])
    return {
        **({page_key: json.dumps(page_state)} if page_state is not None else {}),
        "mlflow.assistant.panelOpen_v1": "false",
        "mlflow.assistant.fab.autoOpenedOnFirstLoad_v1": "true",
        "mlflow.workflowType_v1": json.dumps("machine_learning"),
        "mlflow.settings.telemetry.enabled_v1": "false",
        "mlflow.telemetry.info.alert.dismissed_v1": "true",
    }


@dataclass(frozen=True)
class Shot:
    """What to open and what the table then shows: ``url``, the local storage set before, the param and metric
    columns, their total width (CSS px), the run ids of the rows (the trials) and the saved view's name if any."""

    url: str
    storage: dict[str, str]
    params: list[str]
    metrics: list[str]
    width: int
    rows: list[str]
    view: str | None = None


def _columns(state: dict[str, Any], kind: str) -> list[str]:
    prefix = f"{kind}.`"
    return [c[len(prefix):-1] for c in state.get("selectedColumns", []) if c.startswith(prefix) and c.endswith("`")]


def saved_view_shot(server: Server, exp_id: str, runs: list[dict[str, Any]]) -> Shot | None:
    """The latest sweep's saved view, as ``geoadapt ui`` opens it (None: the sweep has none the UI opens)."""
    from mlflow.tracking import MlflowClient

    from geoadapt.commands import ui
    from geoadapt.mlflow.tags import PARENT_RUN_ID, view_tag
    from geoadapt.mlflow.view import read_envelope, view_url

    client = MlflowClient(tracking_uri=server.url)
    experiment = client.get_experiment(exp_id)
    sweep = ui.latest_sweep_run(client, exp_id)
    key = ui.saved_view(experiment.tags, sweep.data.tags, ui.ui_version(server.url)) if sweep is not None else None
    if key is None:
        return None
    name, state = read_envelope(experiment.tags[view_tag(key)])
    rows = [r["info"]["run_id"] for r in runs if _tags(r).get(PARENT_RUN_ID) == sweep.info.run_id]
    return Shot(view_url(server.url, exp_id, key), local_storage(exp_id, None), _columns(state, "params"),
                _columns(state, "metrics"), sum(state.get("columnWidths", {}).values()), rows, name)


def stored_state_shot(server: Server, exp_id: str, runs: list[dict[str, Any]], args: argparse.Namespace) -> Shot:
    """The runs table with its state written to local storage: every parent expanded, ``--params`` and
    ``--metrics`` as columns."""
    parents, trials = parents_and_trials(runs)
    state = runs_page_state(args.params, args.metrics, parents)
    return Shot(f"{server.url}/#/experiments/{exp_id}/runs?workflowType=machine_learning",
                local_storage(exp_id, state), args.params, args.metrics, sum(state["columnWidths"].values()),
                trials or [r["info"]["run_id"] for r in runs])


def manifest(experiment: str, store: str, runs: list[dict[str, Any]], shot: Shot) -> dict[str, Any]:
    """What the screenshot shows, as data: the rows' runs (by name) with the params and metrics of its columns, so
    that a test can hold the picture against the results tables made from the same runs."""
    by_id = {r["info"]["run_id"]: r for r in runs}
    rows = []
    for run_id in shot.rows:
        data = by_id[run_id].get("data", {})
        p = {x["key"]: x.get("value") for x in data.get("params", [])}
        m = {x["key"]: x.get("value") for x in data.get("metrics", [])}
        rows.append({"run_name": by_id[run_id]["info"].get("run_name"),
                     "params": {k: p.get(k) for k in shot.params}, "metrics": {k: m.get(k) for k in shot.metrics}})
    rows.sort(key=lambda r: str(r["run_name"]))
    return {"experiment": experiment, "store": store, **({"view": shot.view} if shot.view else {}), "runs": rows}


# -- the browser ----------------------------------------------------------------------------------------------
def _atomic_png(page: Any, out: Path, **kwargs: Any) -> None:
    atomic_build(out, lambda tmp: page.screenshot(path=tmp, **kwargs), suffix=".png")


def shoot(server: Server, exp_id: str, runs: list[dict[str, Any]], shot: Shot, args: argparse.Namespace) -> None:
    # playwright is optional (the test extra): imported here so that argument errors are reported without it
    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import sync_playwright

    # wide enough for every column next to the collapsed sidebar (about 70 px) and the page's margins
    width = max(args.width, shot.width + 140)
    init = (f"(() => {{ if (location.origin !== {json.dumps(server.url)}) return; "
            f"const items = {json.dumps(shot.storage)};"
            " for (const [k, v] of Object.entries(items)) localStorage.setItem(k, v); })();")
    timeout_ms = args.timeout * 1000
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS)
        try:
            context = browser.new_context(viewport={"width": width, "height": 900}, device_scale_factor=args.scale,
                                          service_workers="block")
            context.route("**/*", lambda route: route.continue_() if route.request.url.startswith(server.url + "/")
                          else route.abort())
            context.add_init_script(init)
            page = context.new_page()
            page.set_default_timeout(timeout_ms)
            view = "runs table"
            page.goto(shot.url, wait_until="domcontentloaded")
            _wait_runs_table(page, runs, shot)
            _atomic_png(page, args.out, clip=_table_clip(page, width))
            if args.compare_out is not None:
                view = "compare-runs view"
                query = urllib.parse.urlencode({"runs": json.dumps(shot.rows), "experiments": json.dumps([exp_id])})
                page.goto(f"{server.url}/#/compare-runs?{query}", wait_until="domcontentloaded")
                _wait_compare(page, shot.metrics, width)
                _atomic_png(page, args.compare_out, full_page=True)
        except PlaywrightError as e:
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise RuntimeError(f"the {view} did not show as expected: {first}") from None
        finally:
            browser.close()


def _run_names(runs: list[dict[str, Any]], ids: list[str]) -> list[str]:
    by_id = {r["info"]["run_id"]: r["info"].get("run_name") or r["info"]["run_id"] for r in runs}
    return [by_id[i] for i in ids]


def _wait_runs_table(page: Any, runs: list[dict[str, Any]], shot: Shot) -> None:
    """The table is drawn when the headers of the chosen columns and the rows of the (expanded) trials are."""
    for name in shot.params + shot.metrics:
        page.locator(".ag-header-cell", has_text=name).first.wait_for(state="visible")
    shown = _run_names(runs, shot.rows[:1])  # a trial row: its parent is expanded (or the view filters on it)
    page.locator(".ag-row", has_text=shown[0]).first.wait_for(state="visible")
    close_sidebar(page)
    page.wait_for_timeout(1000)  # let the column layout settle


def close_sidebar(page: Any) -> None:
    """Collapse the navigation sidebar (its open state is not persisted: the header's toggle button)."""
    toggle = page.get_by_role("button", name="Toggle sidebar")
    nav_link = page.get_by_role("link", name="Model registry")
    if toggle.count() and nav_link.count() and nav_link.first.is_visible():
        toggle.first.click()
        nav_link.first.wait_for(state="hidden")


def _table_clip(page: Any, width: int) -> dict[str, float]:
    """Grow the viewport until every row is drawn and return the clip from the page top to below the rows."""
    bottom_js = """() => {
        const rows = [...document.querySelectorAll('.ag-center-cols-container .ag-row')];
        return Math.ceil(Math.max(0, ...rows.map(r => r.getBoundingClientRect().bottom)));
    }"""
    height = 900
    for _ in range(5):
        bottom = int(page.evaluate(bottom_js))
        if bottom + 80 <= height:
            break
        height = bottom + 400  # the grid draws only rows inside the viewport: leave room and measure again
        page.set_viewport_size({"width": width, "height": height})
        page.wait_for_timeout(700)
    clip_height = max(400, bottom + 70)
    page.set_viewport_size({"width": width, "height": clip_height})
    page.wait_for_timeout(700)
    return {"x": 0, "y": 0, "width": width, "height": clip_height}


def _wait_compare(page: Any, metrics: list[str], width: int) -> None:
    """The compare view is drawn when a metric's name is. Its tables scroll sideways when the runs do not fit and
    the page scrolls inside ``<main>``: widen the viewport to the tables (up to 4000 px), heighten it to ``<main>``."""
    for name in metrics[:1]:
        page.get_by_text(name, exact=True).first.wait_for(state="visible")
    page.wait_for_timeout(1500)
    overflow_js = ("() => Math.max(0, ...[...document.querySelectorAll('main table')]"
                   ".map(t => t.scrollWidth - t.clientWidth))")
    for _ in range(3):
        overflow = int(page.evaluate(overflow_js))
        if overflow <= 0 or width >= 4000:
            break
        width = min(4000, width + overflow + 16)
        page.set_viewport_size({"width": width, "height": 900})
        page.wait_for_timeout(700)
    height = page.evaluate("() => Math.max(document.body.scrollHeight,"
                           " ...[...document.querySelectorAll('main')].map(m => m.scrollHeight))")
    page.set_viewport_size({"width": width, "height": int(height) + 40})
    page.wait_for_timeout(1000)


# -- main -----------------------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.backend_store_uri is not None:
            check_store(args.backend_store_uri)
        if importlib.util.find_spec("playwright") is None:
            raise UsageError("the playwright package is not installed (.venv/bin/pip install playwright; "
                             "no `playwright install`: the script uses /usr/bin/chromium)")
        if not os.access(CHROMIUM, os.X_OK):
            raise UsageError(f"{CHROMIUM} not found: install Debian's chromium (apt-get install chromium)")
        if not 800 <= args.width <= 4000:
            raise UsageError(f"--width: {args.width} is not in 800..4000")
        if not 0.5 <= args.scale <= 3:
            raise UsageError(f"--scale: {args.scale} is not in 0.5..3")
        if not 5 <= args.timeout <= 600:
            raise UsageError(f"--timeout: {args.timeout} is not in 5..600")
        if args.manifest is not None and not args.manifest.parent.is_dir():
            raise UsageError(f"--manifest: directory {args.manifest.parent} does not exist")
        if args.port is not None and args.server is not None:
            raise UsageError("--port: the --server given already runs; nothing to start")
        if args.port is not None and not port_free(args.port):
            raise UsageError(f"--port: {args.port} is already in use on {HOST}")
        t0 = time.monotonic()
        with tempfile.TemporaryDirectory(prefix="mlflow-ui-shot-") as tmp:
            port = int(args.server.rsplit(":", 1)[1]) if args.server else args.port or free_port()
            server = Server(args.backend_store_uri, port, Path(tmp))
            try:
                server.wait_healthy(args.timeout)
                exp_id, runs = find_runs(server, args.experiment)
                shot = saved_view_shot(server, exp_id, runs) or stored_state_shot(server, exp_id, runs, args)
                shoot(server, exp_id, runs, shot, args)
                doc = manifest(args.experiment, args.backend_store_uri or args.server, runs, shot)
                manifest_path = args.manifest or args.out.with_suffix(".json")
                atomic_build(manifest_path, lambda tmp: Path(tmp).write_text(json.dumps(doc, indent=1) + "\n"),
                             suffix=".json")
            finally:
                server.stop()
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (RuntimeError, OSError, urllib.error.URLError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    outs = [str(args.out)] + ([str(args.compare_out)] if args.compare_out else []) + [str(manifest_path)]
    print(f"wrote {', '.join(outs)} in {time.monotonic() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

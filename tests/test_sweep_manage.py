"""``sweep list`` / ``status`` / ``cancel`` read a sweep's directory alone (no Ray, no MLflow); the live driver holds
``driver.lock``; ``resume`` of a finished sweep says so before Ray starts; ``--tracking-uri`` on resume moves the
sweep's server; the example specs ship in the package."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from geoadapt.errors import UsageError
from geoadapt.sweep.manage import cancel_sweep, format_list, format_status, list_sweeps, sweep_status
from geoadapt.sweep.tracking.directory import DONE_DIR, SWEEP_FILE
from geoadapt.sweep.tracking.driver import DRIVER_FILE, LOCK_FILE, DriverLock, live_driver
from geoadapt.sweep.tracking.journal import RUN_JOURNAL

HEAVY = ("ray", "mlflow", "torch", "optuna")

# Runs the CLI in a fresh interpreter, then prints which heavy packages it imported (the last line of stdout).
_PROBE = f"""\
import json, sys
from geoadapt.cli import main
code = main(sys.argv[1:])
print(json.dumps({{"code": code, "imported": sorted(m for m in {HEAVY!r} if m in sys.modules)}}))
"""


def _probe(args: list[str], cwd: Path) -> tuple[int, list[str], str, str, float]:
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _PROBE, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=60)
    wall = time.perf_counter() - start
    lines = proc.stdout.strip().splitlines()
    if proc.returncode == 0 and lines:
        probe = json.loads(lines[-1])
        return probe["code"], probe["imported"], "\n".join(lines[:-1]), proc.stderr, wall
    return proc.returncode, [], proc.stdout, proc.stderr, wall


def _fake_sweep(root: Path, name: str, total: int, statuses: dict[str, str], values: dict[str, float] | None = None,
                mode: str = "max") -> Path:
    """A sweep directory as a driver leaves it: sweep.json, the journal, done/ records."""
    sweep_dir = root / name
    (sweep_dir / DONE_DIR).mkdir(parents=True)
    meta = {"name": name, "spec_text": f"name: {name}\n", "spec_path": "", "tracking_uri": "sqlite:///nowhere.db",
            "metric": "eval/success_rate", "mode": mode, "trials": total}
    (sweep_dir / SWEEP_FILE).write_text(json.dumps(meta))
    lines = [{"tracking_uri": "sqlite:///nowhere.db", "experiment": name, "experiment_id": "1", "parent_run_id": "p"}]
    for key, status in statuses.items():
        lines.append({"trial": key, "run_id": f"r-{key}", "name": f"n-{key}", "status": "RUNNING", "last_step": 3})
        if status != "RUNNING":
            lines.append({"trial": key, "status": status})
    (sweep_dir / RUN_JOURNAL).write_text("".join(json.dumps(x) + "\n" for x in lines))
    (sweep_dir / LOCK_FILE).touch()  # run by a driver of this code, now gone
    for key, value in (values or {}).items():
        (sweep_dir / DONE_DIR / f"{key}.json").write_text(json.dumps({"metrics": {"eval/success_rate": value},
                                                                       "name": f"n-{key}", "step": 3}))
    return sweep_dir


_HOLDER = """\
import sys, time
from geoadapt.sweep.tracking.driver import DriverLock
with DriverLock(sys.argv[1], "run") as lock:
    print("locked", flush=True)
    try:
        time.sleep(60)
        lock.finish("finished")
    except KeyboardInterrupt:
        lock.finish("interrupted")
"""


def _hold(sweep_dir: Path, ignore_sigint: bool = False) -> subprocess.Popen:
    """A stand-in driver: holds the sweep's lock until signalled (SIGINT: an interrupted driver, as Tune's); with
    ``ignore_sigint``, started as a shell starts a background job (SIGINT ignored)."""
    prefix = "import signal; signal.signal(signal.SIGINT, signal.SIG_IGN)\n" if ignore_sigint else ""
    proc = subprocess.Popen([sys.executable, "-c", prefix + _HOLDER, str(sweep_dir)], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


@pytest.mark.exact
def test_status_of_finished_interrupted_and_failed_sweeps_from_the_directory(tmp_path):
    _fake_sweep(tmp_path, "done", 3, {"a": "FINISHED", "b": "FINISHED", "c": "FAILED"}, {"a": 0.25, "b": 0.75})
    _fake_sweep(tmp_path, "half", 4, {"a": "FINISHED", "b": "KILLED", "c": "RUNNING"}, {"a": 0.5})
    broken = _fake_sweep(tmp_path, "broken", 4, {"a": "FINISHED"}, {"a": 0.1}, mode="min")
    (broken / DRIVER_FILE).write_text(json.dumps({"outcome": "failed", "error": "RuntimeError: boom", "pid": 1}))
    rows = {r["name"]: r for r in list_sweeps(tmp_path)}
    assert [r["name"] for r in list_sweeps(tmp_path)] == ["broken", "done", "half"]
    assert rows["done"]["status"] == "finished" and (rows["done"]["done"], rows["done"]["failed"]) == (2, 1)
    assert rows["done"]["best"] == {"metric": "eval/success_rate", "value": 0.75, "trial": "b", "name": "n-b"}
    assert rows["half"]["status"] == "interrupted" and rows["half"]["done"] == 1 and rows["half"]["total"] == 4
    assert rows["broken"]["status"] == "failed" and rows["broken"]["best"]["value"] == 0.1
    status = sweep_status(tmp_path / "half", trials=True)
    assert status["running_trials"] == []  # no live driver: a RUNNING entry in the journal is stale
    table = format_list(list_sweeps(tmp_path))
    assert table.splitlines()[0].split() == ["NAME", "STATUS", "DONE/TOTAL", "FAILED", "BEST"]
    assert "half    interrupted  1/4" in table
    assert "error: RuntimeError: boom" in format_status(sweep_status(broken))
    assert list_sweeps(tmp_path / "none") == []


@pytest.mark.exact
def test_a_sweep_started_without_the_lock_is_running_while_its_journal_changes(tmp_path):
    sweep_dir = _fake_sweep(tmp_path, "old", 4, {"a": "RUNNING"})
    (sweep_dir / LOCK_FILE).unlink()
    status = sweep_status(sweep_dir)
    assert status["status"] == "running" and status["pid"] is None and "driver lock" in status["note"]
    with pytest.raises(UsageError, match="pid is not recorded"):
        cancel_sweep(sweep_dir)
    past = time.time() - 3600
    os.utime(sweep_dir / RUN_JOURNAL, (past, past))
    assert sweep_status(sweep_dir)["status"] == "interrupted"


@pytest.mark.exact
def test_a_live_driver_reads_as_running_and_a_killed_one_as_interrupted(tmp_path):
    sweep_dir = _fake_sweep(tmp_path, "live", 4, {"a": "FINISHED", "b": "RUNNING"}, {"a": 0.5})
    proc = _hold(sweep_dir)
    try:
        status = sweep_status(sweep_dir, trials=True)
        assert status["status"] == "running" and status["pid"] == proc.pid
        assert [t["trial"] for t in status["running_trials"]] == ["b"]
        with pytest.raises(UsageError, match="is running"):  # a second driver of the same sweep
            with DriverLock(sweep_dir, "resume"):
                pass
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    assert live_driver(sweep_dir) is None  # the kernel released the dead driver's lock
    assert sweep_status(sweep_dir)["status"] == "interrupted"


@pytest.mark.exact
@pytest.mark.parametrize("ignore_sigint", [False, True])
def test_cancel_signals_the_driver_and_refuses_a_sweep_that_is_not_running(tmp_path, ignore_sigint):
    sweep_dir = _fake_sweep(tmp_path, "c", 4, {"a": "FINISHED", "b": "RUNNING"})
    proc = _hold(sweep_dir, ignore_sigint)
    try:
        result = cancel_sweep("c", tmp_path, wait_s=30)  # returns once the driver has gone
        assert result["pid"] == proc.pid and result["stopped"] and result["signal"] == "SIGINT"
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert json.loads((sweep_dir / DRIVER_FILE).read_text())["outcome"] == "interrupted"
    assert sweep_status(sweep_dir)["status"] == "interrupted"
    code, imported, out, err, _ = _probe(["sweep", "cancel", "c", "--storage", str(tmp_path)], tmp_path)
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1 and "not running (interrupted" in err


@pytest.mark.exact
def test_list_status_cancel_import_no_ray_and_resume_of_a_finished_sweep_says_so(tmp_path):
    _fake_sweep(tmp_path, "fin", 2, {"a": "FINISHED", "b": "FINISHED"}, {"a": 0.5, "b": 0.9})
    live = _fake_sweep(tmp_path, "live", 2, {"a": "RUNNING"})
    proc = _hold(live)
    try:
        times = {}
        for args in (["sweep", "list", "--storage", str(tmp_path)], ["sweep", "list", "--json", "--storage",
                                                                       str(tmp_path)],
                     ["sweep", "status", "fin", "--storage", str(tmp_path)],
                     ["sweep", "status", str(live), "--json"],
                     ["sweep", "resume", "live", "--storage", str(tmp_path)],
                     ["sweep", "cancel", "live", "--storage", str(tmp_path)]):
            code, imported, out, err, wall = _probe(args, tmp_path)
            times[" ".join(args[:2])] = wall
            assert imported == [], (args, imported)  # not Ray, nor MLflow, nor torch
            if args[1] == "resume":  # a live driver: refused before anything starts
                assert code == 2 and "is running" in err and "Traceback" not in err
            else:
                assert code == 0, err
        proc.wait(timeout=10)  # cancelled
    finally:
        if proc.poll() is None:
            proc.kill()
    code, imported, out, err, _ = _probe(["sweep", "resume", "fin", "--storage", str(tmp_path)], tmp_path)
    assert code == 0 and imported == [] and "is finished (2/2 trials done, 0 failed); nothing to resume" in err
    assert json.loads(out)["status"] == "finished"
    code, imported, out, err, _ = _probe(["sweep", "list", "--json", "--storage", str(tmp_path)], tmp_path)
    assert {r["name"]: r["status"] for r in json.loads(out)} == {"fin": "finished", "live": "interrupted"}


@pytest.mark.exact
def test_example_specs_ship_in_the_package_and_run_by_name(tmp_path, monkeypatch):
    from geoadapt.sweep.spec.load import SHIPPED_SPECS, shipped_specs, spec_path

    repo = Path(__file__).resolve().parents[1]
    assert SHIPPED_SPECS == repo / "geoadapt" / "sweeps" and "quickstart" in shipped_specs()
    assert (repo / "sweeps" / "quickstart.yaml").resolve() == SHIPPED_SPECS / "quickstart.yaml"  # README paths
    monkeypatch.chdir(tmp_path)
    assert spec_path("quickstart") == SHIPPED_SPECS / "quickstart.yaml"
    assert spec_path("quickstart.yaml") == SHIPPED_SPECS / "quickstart.yaml"
    (tmp_path / "quickstart.yaml").write_text("name: mine\n")
    assert spec_path("quickstart.yaml") == Path("quickstart.yaml")  # a file here wins
    assert spec_path("other/quickstart.yaml") == Path("other/quickstart.yaml")  # a path is never looked up


@pytest.mark.smoke
def test_sweep_run_takes_a_shipped_spec_by_name(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "geoadapt.cli", "sweep", "run", "quickstart", "--dry-run", "--show",
                           "1"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["sweep"] == "quickstart" and not (tmp_path / "sweep_runs").exists()
    proc = subprocess.run([sys.executable, "-m", "geoadapt.cli", "sweep", "run", "nosuch", "--dry-run"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "spec file not found (shipped specs: " in proc.stderr
    assert "quickstart" in proc.stderr


@pytest.mark.smoke
def test_resume_tracking_uri_moves_the_server_and_the_journal_records_it(tmp_path):
    from geoadapt.sweep.tracking.mlflow_runs import SweepTracker, read_run_map

    db = tmp_path / "mlflow.db"
    old, new = f"sqlite:///{db}", f"sqlite:///{tmp_path}/./mlflow.db"  # the same store under another URI
    tracker = SweepTracker(tmp_path / "s", old, "moved")
    parent = tracker.start_sweep("moved", "name: moved\n", "h", {})
    with pytest.raises(UsageError, match="is not tracked|no MLflow store"):  # a store that is not there: refused
        tracker.move_to(f"sqlite:///{tmp_path}/elsewhere.db")
    assert not (tmp_path / "elsewhere.db").exists()
    with pytest.raises(UsageError, match="tracks to"):  # another URI is never taken silently
        SweepTracker(tmp_path / "s", new)
    tracker.move_to(new)
    state = read_run_map(tmp_path / "s")
    assert state["tracking_uri"] == new and state["parent_run_id"] == parent
    assert state["tracking_moved"]["from"] == old and state["tracking_moved"]["to"] == new
    assert SweepTracker(tmp_path / "s", new).tracking_uri == new


@pytest.mark.integration
def test_cancel_a_real_sweep_then_resume_finishes_it(tmp_path):
    """A real driver (its own in-process Ray on 127.0.0.1, no-op trials): cancel stops it as Ctrl-C does, status
    reads interrupted, resume finishes every trial."""
    spec = tmp_path / "cancelme.yaml"
    spec.write_text("name: cancelme\ntrial_fn: noop\nfixed: {iterations: 2}\nspace:\n"
                    "  target_class: {grid: [obs_align, hard_switch]}\n  optimiser: {grid: [cem, sgd]}\n"
                    "  seed: {randint: [0, 1000]}\nsearch: {algorithm: random, num_samples: 15}\n"
                    "max_concurrent_trials: 1\n")
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    cli = [sys.executable, "-m", "geoadapt.cli", "sweep"]
    proc = subprocess.Popen([*cli, "run", str(spec), "--quiet"], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    sweep_dir = tmp_path / "sweep_runs" / "cancelme"
    deadline = time.monotonic() + 120
    while not list((sweep_dir / DONE_DIR).glob("*.json")) if (sweep_dir / DONE_DIR).is_dir() else True:
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.poll() else "timeout"
        time.sleep(0.2)
    status = sweep_status(sweep_dir, trials=True)
    assert status["status"] == "running" and status["pid"] == proc.pid and status["total"] == 60
    start = time.perf_counter()
    assert cancel_sweep(sweep_dir)["pid"] == proc.pid
    assert time.perf_counter() - start < 3
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err, err[-2000:]
    status = sweep_status(sweep_dir)
    assert status["status"] == "cancelled" and status["done"] < 60  # asked for: the driver read the request
    assert "cancelled with" in err.strip().splitlines()[-1]
    resumed = subprocess.run([*cli, "resume", "cancelme", "--quiet"], cwd=tmp_path, env=env, capture_output=True,
                             text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert json.loads(resumed.stdout.strip().splitlines()[-1])["finished"] == 60
    status = sweep_status(sweep_dir)
    assert status["status"] == "finished" and status["done"] == 60 and status["best"] is not None
    # no-op trials log no adapter model: registering their winner is refused in one line, and nothing is registered
    for name, message in (("m", "holds no adapter model"), ("a/b", "--register")):
        reg = subprocess.run([*cli, "best", "cancelme", "--register", name], cwd=tmp_path, env=env,
                             capture_output=True, text=True, timeout=120)
        assert reg.returncode == 2 and message in reg.stderr and len(reg.stderr.strip().splitlines()) == 1, reg.stderr
    from mlflow.tracking import MlflowClient

    assert MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}").search_registered_models() == []


@pytest.mark.exact
def test_graceful_stop_writes_the_request_and_sends_no_signal_and_a_cancelled_sweep_reads_so(tmp_path):
    from geoadapt.sweep.manage import stop_sweep
    from geoadapt.sweep.run.scheduler import Gate
    from geoadapt.sweep.tracking.driver import STOP_FILE, stop_request

    sweep_dir = _fake_sweep(tmp_path, "g", 4, {"a": "FINISHED", "b": "RUNNING"})
    gate = Gate(str(sweep_dir))
    assert not gate.closed()
    proc = _hold(sweep_dir)
    try:
        result = stop_sweep("g", tmp_path, graceful=True, by="sweep stop --graceful")
        assert result["mode"] == "graceful" and result["signal"] is None and not result["stopped"]
        time.sleep(0.3)
        assert proc.poll() is None  # no signal: the driver goes on (its running trials finish)
        assert stop_request(sweep_dir)["mode"] == "graceful" and gate.closed()  # no new trial starts
        now = stop_sweep("g", tmp_path, wait_s=10)  # then an immediate stop on top of it
        assert now["stopped"] and stop_request(sweep_dir)["mode"] == "now"
        stop_sweep_later = stop_request(sweep_dir)
        assert stop_sweep_later["by"] == "sweep cancel"
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
    record = json.loads((sweep_dir / DRIVER_FILE).read_text())
    for outcome in ("stopped", "cancelled"):  # as a real driver writes them: a graceful stop, an immediate one
        (sweep_dir / DRIVER_FILE).write_text(json.dumps({**record, "outcome": outcome}))
        assert sweep_status(sweep_dir)["status"] == outcome
        assert format_list(list_sweeps(tmp_path)).splitlines()[1].split()[1] == outcome
    assert (sweep_dir / STOP_FILE).is_file()
    with DriverLock(sweep_dir, "resume"):
        pass
    from geoadapt.sweep.run.stops import StopControl

    with StopControl(sweep_dir, announce=False):  # a driver that starts drops an earlier driver's request
        assert not (sweep_dir / STOP_FILE).exists()


@pytest.mark.exact
def test_the_driver_records_a_signal_and_stops_where_it_checks(tmp_path, monkeypatch):
    from geoadapt.sweep.run.stops import StopControl, StopRequested
    from geoadapt.sweep.tracking.driver import CANCEL_SIGNAL_ENV, request_stop

    monkeypatch.delenv(CANCEL_SIGNAL_ENV, raising=False)
    before = signal.getsignal(signal.SIGTERM)
    with StopControl(tmp_path, announce=False) as stops:
        stops.check()  # nothing asked
        os.kill(os.getpid(), signal.SIGTERM)  # recorded, not raised
        assert stops.signal_name == "SIGTERM" and stops.outcome() == "interrupted"
        with pytest.raises(StopRequested):
            stops.check()
        with stops.held():
            os.kill(os.getpid(), signal.SIGINT)  # a second one while the books close: recorded only
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)  # a third outside: at once
        request_stop(tmp_path, "now", "sweep cancel")
        assert stops.outcome() == "cancelled"
    assert signal.getsignal(signal.SIGTERM) == before
    with StopControl(tmp_path, announce=False) as stops:
        request_stop(tmp_path, "graceful", "sweep stop --graceful")
        stops.check(trials_running=True)  # trials run: a graceful stop waits for them
        with pytest.raises(StopRequested):
            stops.check()
        assert stops.outcome() == "stopped"  # not cancelled: no trial was cut short
        request_stop(tmp_path, "now", "sweep cancel")  # an immediate stop on top of it
        assert stops.outcome() == "cancelled"
    monkeypatch.setenv(CANCEL_SIGNAL_ENV, "SIGINT")  # a submitted sweep's job is cancelled with SIGINT
    with StopControl(tmp_path, announce=False) as stops:
        os.kill(os.getpid(), signal.SIGINT)
        assert stops.outcome() == "cancelled"


@pytest.mark.exact
@pytest.mark.parametrize(("state", "sig", "code", "said"), [
    ("finished", None, 0, None), ("finished", "SIGINT", 0, "came after the last trial ended"),
    ("stopped", None, 130, "stopped (gracefully: its running trials finished, no new one started) with 1/3"),
    ("cancelled", None, 130, "cancelled with 1/3"), ("interrupted", "SIGINT", 130, "interrupted (SIGINT) with"),
    ("interrupted", "SIGTERM", 143, "interrupted (SIGTERM) with"), ("failed", None, 1, "failed (RuntimeError: x)")])
def test_each_outcome_has_its_exit_code_and_its_last_line(state, sig, code, said, tmp_path, capsys):
    from geoadapt.commands._sweep_run import report_outcome
    from geoadapt.sweep.run.runner import SweepOutcome

    outcome = SweepOutcome(sweep_dir=tmp_path, tracking_uri="sqlite:///x.db", parent_run_id="p", total=3,
                           finished=1 if state != "finished" else 3, failed=0, stopped=0, state=state, best=None,
                           wall_s=1.0, signal=sig, error="RuntimeError: x" if state == "failed" else None)
    assert report_outcome(outcome) == code
    out, err = capsys.readouterr()
    assert json.loads(out)["state"] == state
    if said is not None:
        assert said in err and f"geoadapt sweep resume {tmp_path}" in err.strip().splitlines()[-1]

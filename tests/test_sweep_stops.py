"""Sweeps that stop at any moment, and sweeps side by side.

Each phase of a driver's life (MLflow's store being made, Ray starting, the first trial, mid-sweep, the last
trial's result, the books' closing) is hit by a stop (Ctrl-C, SIGTERM, ``sweep cancel``, ``sweep stop
--graceful``): the driver exits with the outcome's code, the parent run is not left RUNNING and carries the
outcome, stderr ends with the resume command and shows none of Ray's or Tune's own lines, and ``resume_sweep``
then finishes the sweep with one FINISHED run per trial. The drivers are subprocesses of no-op trials made slow
(a ``slow`` fault, pickled to the session's Ray workers); all but the Ray-start phase join the session's Ray, so
only that one starts a Ray of its own. Stops that cannot be timed from outside (inside the store's creation, at
the last result, at the books' closing) are sent by the driver to itself from a wrapped step.

Two sweeps started at the same moment on a store that does not exist yet both finish, each in its own
experiment, each within its own ``max_concurrent_trials``, their trials running side by side on one cluster."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from faults import TESTS_DIR
from mlflow.tracking import MlflowClient

from geoadapt.sweep.run.runner import resume_sweep
from geoadapt.sweep.tracking.directory import DONE_DIR
from geoadapt.sweep.tracking.journal import RUN_JOURNAL, replay

pytestmark = pytest.mark.integration

TRIALS = 3
SLOW_S = 0.5  # per report: a trial of 3 iterations lasts ~1.5 s
RAY_LINES = ("Tuner.restore", "Stop signal received", "Failed to fetch metrics", "logging.cc", "Traceback")

#: A driver with slow trials; ``PHASE`` (an environment variable) wraps one of its steps to send it a stop itself.
DRIVER = f"import sys; sys.path.insert(0, {TESTS_DIR!r})\n" + """\
import functools, os, signal, sys
from geoadapt import cli
from faults import FaultPlan
from geoadapt.sweep.run import runner
from geoadapt.sweep.tracking import callback, schema

faults = (FaultPlan({"target_class": "hard_switch"}, sys.argv[1], mode="slow", seconds=float(sys.argv[2])),)
runner.run_sweep = functools.partial(runner.run_sweep, faults=faults)
phase = os.environ.get("PHASE")


def stop_first(fn, sig, when=lambda *a: True):
    def wrapped(*args, **kwargs):
        if when(*args) and not getattr(wrapped, "sent", False):
            wrapped.sent = True
            os.kill(os.getpid(), sig)
        return fn(*args, **kwargs)
    return wrapped


def last_trial(cb, *args):
    states = [e["status"] for e in cb.tracker.state["trials"].values()]
    return states.count("FINISHED") == int(os.environ["TRIALS"]) - 1


if phase == "tracking":
    schema._create_schema = stop_first(schema._create_schema, signal.SIGINT)
elif phase == "last_result":
    callback.TrackingCallback.on_trial_result = stop_first(callback.TrackingCallback.on_trial_result,
                                                           signal.SIGTERM, last_trial)
elif phase == "end":
    runner._close_books = stop_first(runner._close_books, signal.SIGINT)
sys.exit(cli.main(sys.argv[3:]))
"""


def _spec(tmp_path: Path, name: str, concurrent: int = 1, trials: int = TRIALS) -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(f"""\
name: {name}
trial_fn: noop
fixed: {{target_class: hard_switch, optimiser: sgd, iterations: 3}}
space:
  seed: {{grid: {list(range(trials))}}}
max_concurrent_trials: {concurrent}
tracking: {{experiment: {name}}}
""")
    return path


def _driver(tmp_path: Path, args: list[str], phase: str | None = None, slow_s: float = SLOW_S) -> subprocess.Popen:
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "TRIALS": str(TRIALS)}
    for key in ("PHASE", "RAY_ADDRESS"):  # a driver without --address starts its own Ray
        env.pop(key, None)
    if phase is not None:
        env["PHASE"] = phase
    return subprocess.Popen([sys.executable, "-c", DRIVER, str(tmp_path / "markers"), str(slow_s), "sweep", *args],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(proc: subprocess.Popen, ready, what: str, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not ready():
        if proc.poll() is not None:
            pytest.fail(f"the driver exited before {what}: {proc.stderr.read()[-3000:]}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"no {what} in {timeout:.0f} s")
        time.sleep(0.1)


def _journal(sweep_dir: Path) -> dict:
    return replay(sweep_dir / RUN_JOURNAL) if (sweep_dir / RUN_JOURNAL).is_file() else {"trials": {}}


def _running(sweep_dir: Path) -> bool:
    return any(e["status"] == "RUNNING" for e in _journal(sweep_dir)["trials"].values())


def _done(sweep_dir: Path) -> int:
    return len(list((sweep_dir / DONE_DIR).glob("*.json"))) if (sweep_dir / DONE_DIR).is_dir() else 0


def _cli(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    return subprocess.run([sys.executable, "-m", "geoadapt.cli", "sweep", *args], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=60)


def _runs(uri: str, experiment: str) -> tuple[object, list]:
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name(experiment)
    runs = client.search_runs([exp.experiment_id], max_results=100)
    parents = [r for r in runs if r.data.tags.get("geoadapt.role") == "sweep"]
    assert len(parents) == 1
    return parents[0], [r for r in runs if r.data.tags.get("geoadapt.role") != "sweep"]


# phase -> (how the stop is sent, the outcome, the exit code, the trials left)
PHASES = {
    "tracking": ("self SIGINT", "interrupted", 130),
    "ray_start": ("SIGINT", "interrupted", 130),
    "first_trial": ("sweep cancel", "cancelled", 130),
    "graceful": ("sweep stop --graceful", "stopped", 130),
    "mid_sweep": ("SIGTERM", "interrupted", 143),
    "last_result": ("self SIGTERM", "interrupted", 143),
    "end": ("self SIGINT", "finished", 0),
}


@pytest.mark.parametrize("phase", list(PHASES))
def test_a_stop_at_any_phase_leaves_the_sweep_resumable(phase, tmp_path, ray_local, new_mlflow_store):
    how, state, code = PHASES[phase]
    name = f"stop-{phase.replace('_', '-')}"
    uri = f"sqlite:///{tmp_path / 'fresh.db'}" if phase == "tracking" else new_mlflow_store(tmp_path / "m.db")
    sweep_dir = tmp_path / "runs" / name
    args = ["run", str(_spec(tmp_path, name)), "--tracking-uri", uri, "--storage", str(tmp_path / "runs")]
    if phase != "ray_start":  # the others join the session's Ray
        args += ["--address", ray_local.get_runtime_context().gcs_address]
    if phase == "graceful":  # a value of the spec changed on the command line: the resume keeps it
        args += ["--set", "fixed.iterations=4"]
    proc = _driver(tmp_path, args, phase if how.startswith("self") else None)
    err_path = None
    if phase == "ray_start":
        lines = []
        while not any("starting Ray" in x for x in lines):  # the driver says so before Ray starts
            line = proc.stderr.readline()
            assert line, f"the driver exited before Ray started: {''.join(lines)}"
            lines.append(line)
        proc.send_signal(signal.SIGINT)
        err_path = "".join(lines)
    elif phase in ("first_trial", "graceful"):
        _wait_for(proc, lambda: _running(sweep_dir), "first trial")
        asked = _cli(tmp_path, "cancel" if phase == "first_trial" else "stop", name, "--storage",
                     str(tmp_path / "runs"), *(["--graceful"] if phase == "graceful" else []))
        assert asked.returncode == 0 and f"geoadapt sweep resume {sweep_dir}" in asked.stdout, asked.stderr
    elif phase == "mid_sweep":
        _wait_for(proc, lambda: _done(sweep_dir) >= 1, "finished trial")
        proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=180)
    err = (err_path or "") + err
    assert proc.returncode == code, err[-3000:]
    assert not [x for x in RAY_LINES if x in err], err[-3000:]
    last = err.strip().splitlines()[-1]
    if state == "finished":
        assert "came after the last trial ended" in err and f"geoadapt sweep resume {sweep_dir}" in err, err
    else:
        assert last.endswith(f"resume with: geoadapt sweep resume {sweep_dir}") and state in last, err[-2000:]
    outcome = json.loads(out.strip().splitlines()[-1])
    assert outcome["state"] == state
    progress = [x for x in err.splitlines() if x.startswith("sweep: ")]
    if progress:  # the last progress line agrees with the outcome
        assert progress[-1].startswith(f"sweep: {outcome['finished']}/{TRIALS} done, 0 running"), progress
    assert json.loads((sweep_dir / "driver.json").read_text())["outcome"] == state
    parent, children = _runs(uri, name)
    assert parent.info.status != "RUNNING" and parent.data.tags["geoadapt.outcome"] == state
    assert all(c.info.status != "RUNNING" for c in children)
    if phase == "graceful":  # the running trial finished; none was killed, none started after the request
        assert all(c.info.status == "FINISHED" for c in children) and 1 <= outcome["finished"] < TRIALS

    resumed = resume_sweep(sweep_dir, progress=False)
    assert resumed.state == "finished" and resumed.finished == TRIALS
    parent, children = _runs(uri, name)
    assert parent.info.status == "FINISHED" and parent.data.tags["geoadapt.outcome"] == "finished"
    assert len(children) == TRIALS and all(c.info.status == "FINISHED" for c in children)
    assert len({c.data.tags["geoadapt.trial_key"] for c in children}) == TRIALS
    if phase == "graceful":  # the trials before and after the resume ran with the --set value; the note reruns it
        assert {c.data.params["iterations"] for c in children} == {"4"}
        assert parent.data.tags["mlflow.note.content"].endswith("--set fixed.iterations=4`")
        assert json.loads((sweep_dir / "sweep.json").read_text())["overrides"] == ["fixed.iterations=4"]


def test_two_sweeps_started_at_once_on_a_fresh_store_both_finish(tmp_path, ray_local):
    uri = f"sqlite:///{tmp_path / 'shared.db'}"  # does not exist yet: both drivers would make its schema
    address = ray_local.get_runtime_context().gcs_address
    # six trials of ~3 s each a sweep: one driver's head start (the store's schema, made once under the lock, its
    # experiment, Tune's start) is a small part of either sweep's span, however loaded the machine
    trials = 6
    procs = {name: _driver(tmp_path, ["run", str(_spec(tmp_path, name, trials=trials)), "--tracking-uri", uri,
                                      "--storage", str(tmp_path / "runs"), "--address", address, "--quiet"],
                           slow_s=1.0)
             for name in ("left", "right")}
    for name, proc in procs.items():
        out, err = proc.communicate(timeout=240)
        assert proc.returncode == 0, f"{name}: {err[-3000:]}"
        assert "already exists" not in err and "Traceback" not in err
    spans = {}
    for name in procs:
        parent, children = _runs(uri, name)
        assert parent.info.status == "FINISHED"
        assert len(children) == trials and all(c.info.status == "FINISHED" for c in children)
        assert len({c.info.experiment_id for c in children} | {parent.info.experiment_id}) == 1
        intervals = sorted((c.info.start_time, c.info.end_time) for c in children)
        for (_, end), (start, _) in zip(intervals, intervals[1:], strict=False):
            assert start >= end - 50, f"{name} ran more trials at once than its max_concurrent_trials (1)"
        spans[name] = (intervals[0][0], intervals[-1][1])
    experiments = {_runs(uri, n)[0].info.experiment_id for n in procs}
    assert len(experiments) == 2  # each in its own experiment
    (a0, a1), (b0, b1) = spans.values()
    assert a0 < b1 and b0 < a1, f"one sweep waited for the other: {spans}"  # neither starved

"""A tracking server that goes away mid-sweep: a real ``mlflow server`` of this test's own (sqlite store in tmp, a
free 127.0.0.1 port) is killed by its pid while a sweep of slow no-op trials runs, then started again on the same
port and store. The sweep rides through a 25 s outage and finishes with every trial's one run FINISHED with its
metrics; an outage past ``tracking.outage_limit_s`` stops the sweep as an interruption does (one line, the resume
hint, exit 130) with its writes kept, and ``resume_sweep`` then finishes it, still one run per trial."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from faults import TESTS_DIR, FaultPlan
from mlflow.entities import ViewType
from mlflow.tracking import MlflowClient
from mlflow_process import Server

from geoadapt.sweep.run.runner import resume_sweep, run_sweep
from geoadapt.sweep.spec import load_spec
from geoadapt.sweep.tracking.directory import DONE_DIR
from geoadapt.sweep.tracking.outbox import OUTBOX_FILE

pytestmark = pytest.mark.integration

ITERATIONS = 6


@pytest.fixture
def server(tmp_path):
    root = tmp_path / "server"
    root.mkdir()
    srv = Server(root)
    srv.start()
    yield srv
    srv.kill()


def _spec(tmp_path: Path, name: str, trials: int, tracking: str) -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(f"""\
name: {name}
trial_fn: noop
fixed: {{target_class: obs_align, optimiser: sgd, iterations: {ITERATIONS}}}
space:
  seed: {{grid: {list(range(trials))}}}
failure: {{max_retries: 1}}
tracking: {{experiment: {name}, {tracking}}}
""")
    return path


def _slow(tmp_path: Path, seconds: float) -> tuple[FaultPlan, ...]:
    return (FaultPlan({"target_class": "obs_align"}, str(tmp_path / "markers"), mode="slow", seconds=seconds),)


def _done(sweep_dir: Path) -> int:
    return len(list((sweep_dir / DONE_DIR).glob("*.json"))) if (sweep_dir / DONE_DIR).is_dir() else 0


def _check_runs(uri: str, experiment: str, total: int) -> None:
    """One sweep run and exactly one FINISHED run per trial, each with its params, final metrics and every
    iteration's loss."""
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name(experiment)
    runs = client.search_runs([exp.experiment_id], run_view_type=ViewType.ALL, max_results=1000)
    parents = [r for r in runs if r.data.tags.get("geoadapt.role") == "sweep"]
    trials = [r for r in runs if r.data.tags.get("geoadapt.role") == "trial"]
    assert len(parents) == 1 and parents[0].info.status == "FINISHED"
    assert len(trials) == total and len(runs) == total + 1  # no stray or duplicated run
    assert len({r.data.tags["geoadapt.trial_key"] for r in trials}) == total
    assert {r.data.params["seed"] for r in trials} == {str(s) for s in range(total)}
    for run in trials:
        assert run.info.status == "FINISHED", run.data.tags["geoadapt.trial_key"]
        assert run.data.tags["mlflow.parentRunId"] == parents[0].info.run_id
        assert {"eval/success_rate", "train/loss", "time/wall_s"} <= set(run.data.metrics)
        steps = sorted(m.step for m in client.get_metric_history(run.info.run_id, "train/loss"))
        assert sorted(set(steps)) == list(range(ITERATIONS)), steps  # every iteration arrived


def test_a_25_s_outage_mid_sweep_loses_nothing(tmp_path, ray_local, server):
    total, outage_s = 30, 25.0
    spec_path = _spec(tmp_path, "outage", total, "outage_limit_s: 120, retry_max_s: 4")
    sweep_dir = tmp_path / "runs" / "outage"
    seen: dict[str, float] = {}

    def outage() -> None:
        while _done(sweep_dir) < 3:
            time.sleep(0.1)
        server.kill()
        seen.update(killed=time.monotonic(), done_at_kill=_done(sweep_dir))
        time.sleep(outage_s)
        seen.update(done_before_restart=_done(sweep_dir))
        server.start()
        seen.update(up=time.monotonic(), done_at_up=_done(sweep_dir))

    thread = threading.Thread(target=outage, daemon=True)
    thread.start()
    t0 = time.monotonic()
    outcome = run_sweep(load_spec(spec_path), tracking_uri=server.uri, storage=tmp_path / "runs",
                        faults=_slow(tmp_path, 0.6), progress=False)
    wall = time.monotonic() - t0
    thread.join(timeout=120)
    assert "up" in seen, "the outage never ended"
    down = seen["up"] - seen["killed"]
    sys.stderr.write(f"\noutage: server down {down:.1f} s (killed at {seen['killed'] - t0:.1f} s, "
                     f"{seen['done_at_kill']} trials done; {seen['done_at_up']} done when it was back), sweep "
                     f"{wall:.1f} s, restart {server.starts[-1]:.1f} s\n")
    assert outcome.total == total and outcome.finished == total and outcome.failed == 0
    assert not outcome.interrupted and outcome.tracking_outage is None
    assert seen["done_before_restart"] > seen["done_at_kill"]  # trials went on while the server was away
    assert seen["done_at_up"] < total  # the outage fell mid-sweep
    assert not (sweep_dir / OUTBOX_FILE).exists()  # everything arrived
    _check_runs(server.uri, "outage", total)


DRIVER = f"import sys; sys.path.insert(0, {TESTS_DIR!r})\n" + """\
import functools, sys
from geoadapt import cli
from faults import FaultPlan
from geoadapt.sweep.run import runner
faults = (FaultPlan({"target_class": "obs_align"}, sys.argv[1], mode="slow", seconds=float(sys.argv[2])),)
runner.run_sweep = functools.partial(runner.run_sweep, faults=faults)
sys.exit(cli.main(sys.argv[3:]))
"""


def test_an_outage_past_the_limit_stops_the_sweep_and_resume_finishes_it(tmp_path, ray_local, server):
    total = 16
    spec_path = _spec(tmp_path, "away", total, "outage_limit_s: 6, retry_max_s: 2")
    sweep_dir = tmp_path / "runs" / "away"
    address = ray_local.get_runtime_context().gcs_address
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    proc = subprocess.Popen([sys.executable, "-c", DRIVER, str(tmp_path / "markers"), "0.4", "sweep", "run",
                             str(spec_path), "--address", address, "--tracking-uri", server.uri, "--storage",
                             str(tmp_path / "runs"), "--quiet"], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 150
    while _done(sweep_dir) < 2:
        assert proc.poll() is None, proc.stderr.read()[-3000:]
        assert time.monotonic() < deadline, "no trial finished in time"
        time.sleep(0.1)
    server.kill()
    killed = time.monotonic()
    out, err = proc.communicate(timeout=120)
    stopped_after = time.monotonic() - killed
    sys.stderr.write(f"\naway: driver stopped {stopped_after:.1f} s after the server was killed (limit 6 s), "
                     f"{_done(sweep_dir)}/{total} trials done, rc {proc.returncode}\n")
    assert proc.returncode == 130, err[-3000:]
    lines = [x for x in err.splitlines() if x.startswith("geoadapt sweep:")]
    sys.stderr.write("\n".join(lines) + "\n")
    assert len(lines) == 2, err[-3000:]
    assert lines[0].startswith(f"geoadapt sweep: tracking server {server.uri} away for ")
    assert "tracking.outage_limit_s 6" in lines[0] and "for `sweep resume`" in lines[0]
    assert lines[1].endswith(f"resume with: geoadapt sweep resume {sweep_dir.resolve()}")
    assert "Traceback" not in err
    assert _done(sweep_dir) < total  # stopped mid-sweep
    assert (sweep_dir / OUTBOX_FILE).is_file()  # the writes that never went out are kept

    with pytest.raises(Exception, match="tracking uri"):  # a resume needs the server back
        resume_sweep(sweep_dir, progress=False)
    server.start()
    outcome = resume_sweep(sweep_dir, faults=_slow(tmp_path, 0.0), progress=False)
    assert outcome.total == total and outcome.finished == total and not outcome.interrupted
    assert outcome.tracking_outage is None and not (sweep_dir / OUTBOX_FILE).exists()
    _check_runs(server.uri, "away", total)

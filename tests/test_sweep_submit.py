"""``geoadapt sweep submit`` against a real Ray head with its jobs API, on loopback only: a sweep submitted as a Ray
Job runs to the end after the submitting process exits, ``sweep status --address`` follows it, and MLflow holds one
run per trial; a second sweep, beside it on the cluster, cancelled mid-way from another process (``sweep cancel
--address``) is resumed by submitting it again; unknown names are one line.

The head (``ray start --head --include-dashboard=true``, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0, every port a free
127.0.0.1 one, its own temp dir and auth token) is started once for this file, from that temp dir (the jobs'
working directory), and its processes are ended by session and temp dir at the end, whatever happened."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

import geoadapt
from geoadapt.bench.local_cluster import free_ports, processes_of, start_in_session

pytestmark = pytest.mark.integration

BIN = Path(sys.executable).parent
TRIALS_B = 10  # made to last SLOW_S each in the first job (SLOW_HOOK), one at a time: the cancel lands mid-way
SLOW_S = 3.0

#: A ``sitecustomize`` put on the PYTHONPATH of the first job of the cancelled sweep (through --runtime-env-json):
#: in its processes, no-op trials sleep GEOADAPT_TEST_TRIAL_S first, so that it is still running when cancelled.
SLOW_HOOK = """\
import dataclasses, importlib.abc, importlib.util, os, sys, time

SLOW_S = float(os.environ.get("GEOADAPT_TEST_TRIAL_S", "0"))


class _SlowNoop(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name != "geoadapt.sweep.run.trainable":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        run_module = spec.loader.exec_module

        def exec_module(module):
            run_module(module)
            noop = module.TRIAL_FUNCTIONS["noop"]

            def slow(config, **kwargs):
                time.sleep(SLOW_S)
                return noop.run(config, **kwargs)

            module.TRIAL_FUNCTIONS["noop"] = dataclasses.replace(noop, run=slow)

        spec.loader.exec_module = exec_module
        return spec


if SLOW_S:
    sys.meta_path.insert(0, _SlowNoop())
"""


class Head:
    """A loopback Ray head with the dashboard (module docstring), the environment its clients need, and ``cli``."""

    def __init__(self) -> None:
        self.root = Path(tempfile.mkdtemp(prefix="gj", dir="/tmp"))  # short: Ray's unix sockets live under it
        token = self.root / "auth_token"
        token.write_text(secrets.token_hex(32))
        src = str(Path(geoadapt.__file__).resolve().parents[1])
        drop = ("MLFLOW_TRACKING_URI", "RAY_ADDRESS", "RAY_API_SERVER_ADDRESS", "GEOADAPT_CACHE_DIR")
        self.env = {k: v for k, v in os.environ.items() if k not in drop}
        self.env.update(RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0", RAY_AUTH_TOKEN_PATH=str(token), OMP_NUM_THREADS="1",
                        RAY_USAGE_STATS_ENABLED="0", PYTHONUNBUFFERED="1",
                        PYTHONPATH=os.pathsep.join([src, *filter(None, [os.environ.get("PYTHONPATH")])]),
                        PATH=os.pathsep.join([str(BIN), os.environ.get("PATH", "")]))
        self.sids: set[int] = set()
        self.address = ""
        self.seen: dict[str, list[dict]] = {}  # every status wait_for read, by sweep

    def start(self) -> None:
        gcs, dash, client, agent, agent_grpc, metrics, runtime_env = free_ports(7)
        cmd = [str(BIN / "ray"), "start", "--head", "--node-ip-address=127.0.0.1", "--dashboard-host=127.0.0.1",
               f"--dashboard-port={dash}", f"--port={gcs}", "--num-cpus=2", "--include-dashboard=true",
               f"--temp-dir={self.root / 'ray'}", f"--ray-client-server-port={client}",
               f"--dashboard-agent-listen-port={agent}", f"--dashboard-agent-grpc-port={agent_grpc}",
               f"--metrics-export-port={metrics}", f"--runtime-env-agent-port={runtime_env}",
               "--object-store-memory=200000000", "--disable-usage-stats"]
        start_in_session(cmd, self.root / "head.log", self.env, "the Ray head", self.sids, timeout=120, cwd=self.root)
        self.address = f"http://127.0.0.1:{dash}"

    def stop(self) -> None:
        """SIGTERM what the head started (its session, and anything naming its temp dir: the jobs' drivers run in
        sessions of their own), SIGKILL what is left after 5 s."""
        deadline = time.monotonic() + 20
        while pids := processes_of(self.sids, str(self.root)):
            for pid in pids:
                try:
                    os.kill(pid, signal.SIGKILL if time.monotonic() > deadline - 15 else signal.SIGTERM)
                except (ProcessLookupError, PermissionError):
                    pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"could not stop the Ray processes {pids}")
            time.sleep(0.5)
        shutil.rmtree(self.root, ignore_errors=True)

    def cli(self, *args: str, timeout: float = 90) -> subprocess.CompletedProcess:
        """``geoadapt sweep ARGS --address URL`` in a process of its own, as a user on another terminal runs it."""
        start = time.monotonic()
        proc = subprocess.run([sys.executable, "-m", "geoadapt.cli", "sweep", *args, "--address", self.address],
                              cwd=self.root, env=self.env, capture_output=True, text=True, timeout=timeout)
        print(f"[{time.strftime('%H:%M:%S')}] sweep {' '.join(args[:2])}: rc {proc.returncode}, "
              f"{time.monotonic() - start:.1f} s", file=sys.stderr)  # shown with -s: where the test's time goes
        return proc

    def status(self, name: str) -> dict:
        proc = self.cli("status", name, "--json")
        assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr[-3000:]
        return json.loads(proc.stdout)

    def wait_for(self, name: str, until, timeout: float, follow: tuple[str, ...] = ()) -> dict:
        """Poll ``sweep status NAME`` until ``until(status)``; the sweeps in ``follow`` are looked at each round
        too (their statuses kept in :attr:`seen`)."""
        deadline = time.monotonic() + timeout
        while True:
            for other in follow:
                self.seen.setdefault(other, []).append(self.status(other))
            status = self.status(name)
            self.seen.setdefault(name, []).append(status)
            if until(status):
                return status
            if time.monotonic() > deadline or status["status"] in ("failed", "interrupted"):
                logs = self.cli("logs", name, "--tail", "40").stdout
                raise AssertionError(f"sweep {name}: {status} after {timeout} s; its logs:\n{logs}")
            time.sleep(2.0)  # each look is a process of its own: a few CPU seconds taken from the sweeps


@pytest.fixture(scope="module")
def head():
    h = Head()
    try:
        h.start()
        yield h
    finally:
        h.stop()


def _spec(head: Head, name: str, trials: int) -> Path:
    path = head.root / f"{name}.yaml"
    path.write_text(f"name: {name}\ntrial_fn: noop\nfixed: {{target_class: obs_align, optimiser: cem, iterations: 2}}\n"
                    f"space:\n  seed: {{grid: {list(range(trials))}}}\nmax_concurrent_trials: 1\n")
    return path


def _submit(head: Head, spec: Path, uri: str, *extra: str) -> dict:
    proc = head.cli("submit", str(spec), "--tracking-uri", uri, "--storage", str(head.root / "sweeps"), *extra)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr[-3000:]
    return json.loads(proc.stdout)


def _trial_runs(uri: str, experiment: str) -> list:
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    exp = client.get_experiment_by_name(experiment)
    runs = client.search_runs([exp.experiment_id], "tags.`geoadapt.role` = 'trial'", max_results=1000)
    parents = client.search_runs([exp.experiment_id], "tags.`geoadapt.role` = 'sweep'")
    assert len(parents) == 1 and parents[0].info.status == "FINISHED", [p.info for p in parents]
    return runs


def _check_finished(head: Head, name: str, trials: int, uri: str, job_id: str) -> None:
    """The sweep's job finished with every trial done, its status followed it forward, and MLflow holds one
    FINISHED run per trial under one FINISHED parent."""
    final = head.seen[name][-1]
    assert final["status"] == "finished" and final["job_id"] == job_id, final
    assert final["done"] == trials and final["total"] == trials and final["failed"] == 0, final
    assert final["tracking_uri"] == uri and final["sweep_dir"] == str(head.root / "sweeps" / name)
    done = [s["done"] for s in head.seen[name] if s["done"] is not None]
    assert done == sorted(done), done  # progress only goes forward
    runs = _trial_runs(uri, name)
    assert len(runs) == trials and {r.info.status for r in runs} == {"FINISHED"}
    assert len({r.data.tags["geoadapt.trial_key"] for r in runs}) == trials


def test_submitted_sweeps_finish_and_a_cancelled_one_resumes_when_submitted_again(head, new_mlflow_store):
    """Sweep A (4 trials) runs to the end after its submitter exits, followed by `sweep status --address`. Beside
    it on the cluster (its own store), sweep B's trials last (SLOW_HOOK): B is cancelled mid-way from another
    process, then submitted again without the hook, and it resumes to one run per trial across its two jobs."""
    uri_a, uri_b = new_mlflow_store(head.root / "a.db"), new_mlflow_store(head.root / "b.db")
    start = time.monotonic()
    a = _submit(head, _spec(head, "joba", 4), uri_a)  # the submitting process has exited here
    assert a["sweep"] == "joba" and a["job_id"].startswith("geoadapt-joba-") and a["tracking_uri"] == uri_a
    assert not a["resubmitted"] and time.monotonic() - start < 60
    head.seen["joba"] = [head.status("joba")]  # at once: its driver is still starting (or already at work)
    spec_b, hook = _spec(head, "jobb", TRIALS_B), head.root / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(SLOW_HOOK)
    slow = json.dumps({"env_vars": {"GEOADAPT_TEST_TRIAL_S": str(SLOW_S),
                                    "PYTHONPATH": os.pathsep.join([str(hook), head.env["PYTHONPATH"]])}})
    first = _submit(head, spec_b, uri_b, "--runtime-env-json", slow)
    again = head.cli("submit", str(spec_b), "--tracking-uri", uri_b, "--storage", str(head.root / "sweeps"))
    assert again.returncode == 2 and "is running as job" in again.stderr, again.stderr  # one driver per sweep
    head.wait_for("jobb", lambda s: s["status"] == "running" and (s["done"] or 0) >= 1, timeout=150,
                  follow=("joba",))
    cancel = head.cli("cancel", "jobb", "--wait", "90", timeout=120)  # from a process of its own
    assert cancel.returncode == 0, cancel.stderr[-3000:]
    assert json.loads(cancel.stdout)["stopped"] is True and json.loads(cancel.stdout)["job_id"] == first["job_id"]
    stopped = head.status("jobb")
    assert stopped["status"] == "cancelled" and 1 <= stopped["done"] < TRIALS_B, stopped
    assert stopped["resume"].startswith(f"geoadapt sweep submit {spec_b}")
    refused = head.cli("cancel", "jobb")
    assert refused.returncode == 2 and "not running" in refused.stderr and len(refused.stderr.splitlines()) == 1
    second = _submit(head, spec_b, uri_b)  # without the hook: the trials left run at once
    assert second["resubmitted"] and second["job_id"] != first["job_id"]
    head.wait_for("joba", lambda s: s["status"] == "finished", timeout=150)
    assert any(s["status"] in ("pending", "running") for s in head.seen["joba"]), head.seen["joba"]  # followed
    _check_finished(head, "joba", 4, uri_a, a["job_id"])
    head.wait_for("jobb", lambda s: s["status"] == "finished", timeout=150)
    _check_finished(head, "jobb", TRIALS_B, uri_b, second["job_id"])  # one run per trial across both jobs
    assert head.seen["jobb"][-1]["other_jobs"] == [first["job_id"]]
    assert head.status(first["job_id"])["status"] == "cancelled"  # by job id: that job, not the sweep's latest
    text = head.cli("status", "joba")
    assert text.returncode == 0 and "sweep joba: finished" in text.stdout and "4/4 done" in text.stdout
    follow = head.cli("logs", "joba", "--follow", timeout=60)  # the job has ended: the stream ends with it
    assert follow.returncode == 0 and '"finished": 4' in follow.stdout, follow.stderr[-2000:]
    assert "geoadapt job: geoadapt sweep resume" in head.cli("logs", "jobb").stdout  # the latest job's
    # SIGINT from the jobs API: the driver stopped cleanly, and says it was cancelled (not merely interrupted)
    assert "geoadapt sweep: cancelled with" in head.cli("logs", first["job_id"]).stdout


def test_unknown_jobs_and_sweeps_are_one_line(head):
    for args in (["status", "nosuch"], ["cancel", "geoadapt-nosuch-1"]):  # logs finds its job as these do
        proc = head.cli(*args)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and "no job or sweep of that name" in proc.stderr

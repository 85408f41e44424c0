"""``sweep submit`` and ``sweep status | logs | cancel --address`` without a cluster: bad addresses and no head
there are one line and exit 2 (no traceback); the job's logs read back as states and counts; the entrypoint picks
``sweep run`` or ``sweep resume`` and refuses another spec under an existing name. The cluster itself:
tests/test_sweep_submit.py."""

from __future__ import annotations

import hashlib
import json

import pytest

from geoadapt.errors import UsageError
from geoadapt.sweep import jobs
from geoadapt.sweep.tracking.directory import SWEEP_FILE
from geoadapt.sweep.tracking.driver import CANCEL_SIGNAL_ENV

pytestmark = pytest.mark.exact

NOOP = "name: sub\ntrial_fn: noop\nfixed: {target_class: obs_align, optimiser: cem, iterations: 2}\n"


def _one_line(proc, needle: str) -> None:
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert needle in proc.stderr, proc.stderr


@pytest.fixture
def no_head(tmp_path, monkeypatch):
    """The URL of a closed loopback port, with a token file for Ray's client (so that it gets as far as asking)."""
    from geoadapt.bench.local_cluster import free_ports

    token = tmp_path / "auth_token"
    token.write_text("0" * 64)
    monkeypatch.setenv("RAY_AUTH_TOKEN_PATH", str(token))
    monkeypatch.delenv("RAY_API_SERVER_ADDRESS", raising=False)
    return f"http://127.0.0.1:{free_ports(1)[0]}"


def test_no_head_at_the_address_is_one_line(cli_in_process, tmp_path, no_head):
    (tmp_path / "s.yaml").write_text(NOOP)
    for args in (["submit", str(tmp_path / "s.yaml")], ["status", "sub"], ["logs", "sub"], ["cancel", "sub"]):
        proc = cli_in_process(["sweep", *args, "--address", no_head], cwd=tmp_path)
        _one_line(proc, f"--address {no_head}: ")
    assert not (tmp_path / "sweep_runs").exists()


def test_an_address_that_is_not_a_jobs_url_is_refused_before_ray_is_asked(cli_in_process, tmp_path, no_head):
    (tmp_path / "s.yaml").write_text(NOOP)
    for address in ("127.0.0.1:8265", "ray://127.0.0.1:10001", "auto"):
        _one_line(cli_in_process(["sweep", "submit", str(tmp_path / "s.yaml"), "--address", address]),
                  "not a jobs API URL")
    _one_line(cli_in_process(["sweep", "submit", str(tmp_path / "s.yaml")]), "RAY_API_SERVER_ADDRESS")
    _one_line(cli_in_process(["sweep", "logs", "sub"]), "--address: give the cluster's jobs API")


def test_a_bad_spec_stops_before_anything_is_submitted(cli_in_process, tmp_path, no_head):
    (tmp_path / "bad.yaml").write_text(NOOP.replace("iterations: 2", "iterations: two"))
    _one_line(cli_in_process(["sweep", "submit", str(tmp_path / "bad.yaml"), "--address", no_head]), "iterations")
    bad_env = cli_in_process(["sweep", "submit", str(tmp_path / "bad.yaml").replace("bad", "none"), "--address",
                              no_head])
    _one_line(bad_env, "spec file not found")
    (tmp_path / "s.yaml").write_text(NOOP)
    bad_set = cli_in_process(["sweep", "submit", str(tmp_path / "s.yaml"), "--set", "fixed.iteratoins=3",
                              "--address", no_head])
    _one_line(bad_set, "--set fixed.iteratoins=3: unknown trial field")


def test_a_resubmission_carries_the_set_the_sweep_was_submitted_with():
    meta = {jobs.META_SPEC: "/s/my spec.yaml", jobs.META_SET: json.dumps(["fixed.iterations=3", "name=a b"])}
    assert jobs._resubmission(meta, "http://h:8265") == ("geoadapt sweep submit '/s/my spec.yaml' --set "
                                                         "fixed.iterations=3 --set 'name=a b' --address http://h:8265")
    assert jobs._resubmission({}, "http://h:8265") == "geoadapt sweep submit SPEC --address http://h:8265"


def test_the_runtime_env_carries_the_spec_and_the_stop_signal():
    env = jobs._runtime_env("name: x\n", '{"pip": ["geoadapt"], "env_vars": {"A": "1"}}')
    assert env["pip"] == ["geoadapt"]
    assert env["env_vars"] == {"A": "1", jobs.SPEC_ENV: "name: x\n", "RAY_JOB_STOP_SIGNAL": "SIGINT",
                               "RAY_JOB_STOP_WAIT_TIME_S": str(jobs.STOP_WAIT_S), CANCEL_SIGNAL_ENV: "SIGINT"}
    for text, needle in (("{", "not JSON"), ("[1]", "JSON object"), ('{"env_vars": {"MLFLOW_TRACKING_URI": "x"}}',
                                                                      "--tracking-uri")):
        with pytest.raises(UsageError, match=needle):
            jobs._runtime_env("name: x\n", text)


LOGS = """\
Running entrypoint for job geoadapt-sub-1: exec python -m geoadapt.sweep.jobs --name sub
geoadapt job: geoadapt sweep run /s/.submitted/sub.yaml --storage /s --tracking-uri sqlite:///m.db
sweep: 0/4 done, 1 running, 0 failed, best eval/success_rate -, ETA -
sweep: 2/4 done, 2 running, 0 failed, best eval/success_rate 0.8123, ETA 0m04s
"""


def test_the_logs_read_back_as_progress_outcome_and_state():
    running = jobs.parse_logs(LOGS)
    assert running["progress"] == {"done": 2, "total": 4, "running": 2, "failed": 0,
                                   "best": {"metric": "eval/success_rate", "value": 0.8123}}
    assert jobs._counts(running)["done"] == 2 and jobs.sweep_state("RUNNING", None, running) == "running"
    outcome = {"sweep_dir": "/s/sub", "trials": 4, "finished": 3, "failed": 1, "interrupted": False,
               "best": {"metric": "eval/success_rate", "value": 0.9}}
    done = jobs.parse_logs(LOGS + "sweep: 3/4 done, 0 running, 1 failed, best eval/success_rate 0.9\n"
                           + json.dumps(outcome) + "\n")
    assert jobs._counts(done) == {"done": 3, "total": 4, "running": 0, "failed": 1, "best": outcome["best"]}
    assert jobs.sweep_state("SUCCEEDED", 0, done) == "finished"
    assert jobs.sweep_state("STOPPED", 130, done) == "cancelled"
    stopped = jobs.parse_logs(LOGS + json.dumps({**outcome, "interrupted": True}) + "\ngeoadapt sweep: interrupted "
                              "with 3/4 trials finished; resume with: geoadapt sweep resume /s/sub\n")
    assert jobs.sweep_state("FAILED", 130, stopped) == "interrupted"
    cancelled = jobs.parse_logs(LOGS + json.dumps({**outcome, "interrupted": True, "state": "cancelled"}) + "\n")
    assert jobs.sweep_state("FAILED", 130, cancelled) == "cancelled"  # the driver's own outcome
    graceful = jobs.parse_logs(LOGS + json.dumps({**outcome, "interrupted": True, "state": "stopped"}) + "\n")
    assert jobs.sweep_state("FAILED", 130, graceful) == "stopped"
    failed = jobs.parse_logs(LOGS + "geoadapt sweep: error: tracking uri http://x: connection refused\n")
    assert jobs.sweep_state("FAILED", 2, failed) == "failed" and "connection refused" in failed["error"]
    finished = jobs.parse_logs('{"name": "sub", "status": "finished", "done": 4, "failed": 0, "total": 4}\n')
    assert jobs._counts(finished)["done"] == 4 and jobs.sweep_state("SUCCEEDED", 0, finished) == "finished"
    assert jobs.sweep_state("PENDING", None, jobs.parse_logs("")) == "pending"


def test_the_entrypoint_runs_a_new_sweep_and_resumes_one_of_the_same_spec(tmp_path):
    argv = jobs.entry_argv("sub", tmp_path, "sqlite:///m.db", False, NOOP)
    spec_file = tmp_path / jobs.SUBMITTED_DIR / "sub.yaml"
    assert argv == ["sweep", "run", str(spec_file), "--storage", str(tmp_path), "--tracking-uri", "sqlite:///m.db"]
    assert spec_file.read_text() == NOOP
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / SWEEP_FILE).write_text(json.dumps({"spec_hash": hashlib.sha256(NOOP.encode()).hexdigest()
                                                           [:16]}))
    assert jobs.entry_argv("sub", tmp_path, "sqlite:///m.db", False, NOOP) == ["sweep", "resume", str(tmp_path / "sub")]
    assert jobs.entry_argv("sub", tmp_path, "http://new", True, NOOP)[-2:] == ["--tracking-uri", "http://new"]
    with pytest.raises(UsageError, match="started from another spec"):
        jobs.entry_argv("sub", tmp_path, "sqlite:///m.db", False, NOOP + "max_concurrent_trials: 1\n")


def test_the_entrypoint_refuses_another_spec_in_one_line(tmp_path, monkeypatch, capsys):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / SWEEP_FILE).write_text(json.dumps({"spec_hash": "0" * 16}))
    monkeypatch.setenv(jobs.SPEC_ENV, NOOP)
    assert jobs.job_entry(["--name", "sub", "--storage", str(tmp_path), "--tracking-uri", "sqlite:///m.db"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "another spec" in err
    monkeypatch.delenv(jobs.SPEC_ENV)
    assert jobs.job_entry(["--name", "sub", "--storage", str(tmp_path), "--tracking-uri", "x"]) == 2
    assert jobs.SPEC_ENV in capsys.readouterr().err


def test_a_job_status_reads_as_text():
    status = {"sweep": "sub", "job_id": "geoadapt-sub-2", "status": "cancelled", "job_status": "STOPPED",
              "done": 3, "total": 10, "running": 0, "failed": 0, "best": {"metric": "eval/success_rate", "value": 0.5},
              "tracking_uri": "sqlite:////s/m.db", "sweep_dir": "/s/sub", "started": "2026-12-21 17:00:00",
              "other_jobs": ["geoadapt-sub-1"], "resume": "geoadapt sweep submit /s/sub.yaml --address http://h:8265"}
    text = jobs.format_job_status(status)
    assert text.splitlines()[0] == "sweep sub: cancelled (job geoadapt-sub-2, Ray STOPPED, started 2026-12-21 17:00:00)"
    for line in ("  trials: 3/10 done, 0 running, 0 failed", "  best: eval/success_rate 0.5",
                 "  resume: geoadapt sweep submit /s/sub.yaml --address http://h:8265",
                 "  other jobs of this sweep: geoadapt-sub-1"):
        assert line in text.splitlines(), text
    pending = {**status, "status": "pending", "done": None, "total": None, "running": None, "failed": None,
               "best": None, "other_jobs": [], "resume": None}
    assert "  trials: ?/? done, 0 running, 0 failed" in jobs.format_job_status(pending)

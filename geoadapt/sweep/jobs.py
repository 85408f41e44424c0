"""A sweep as a Ray Job: ``geoadapt sweep submit SPEC --address http://HEAD:8265``, and ``sweep status | logs |
cancel --address`` against the cluster, through Ray's job submission API (the dashboard's jobs endpoint).

What travels with a job
    The spec's text (validated here first: a bad spec stops before anything is submitted) in the job's
    ``runtime_env`` (:data:`SPEC_ENV`), and the options on the entrypoint's command line: the sweep's name, its
    storage root and its MLflow tracking URI. The entrypoint, ``python -m geoadapt.sweep.jobs``, runs on the head
    with the geoadapt installed there (or the one a ``--runtime-env-json`` brings): it runs the sweep through the
    command line, ``geoadapt sweep run`` when ``STORAGE/NAME`` holds no sweep yet, else ``geoadapt sweep resume``
    (a resubmitted name resumes; a different spec under an existing name is refused, as ``sweep run`` refuses it).
    The job's stdout and stderr are its logs: the sweep's progress lines, then its outcome JSON.

Paths are the cluster's
    ``--storage`` (default: the spec's ``storage``, else ``./sweep_runs``) and a default sqlite store
    (``./mlflow.db``) are made absolute here, against the directory ``submit`` runs in: on a head on this machine
    the sweep lands where ``sweep run`` would put it; on another machine give paths and a tracking URI that the
    head can reach (an MLflow server for a cluster of several nodes).

Jobs and sweeps
    Each submission is one Ray job, ``geoadapt-NAME-DATE-TIME-XXXX``, whose metadata names the sweep
    (:data:`META_SWEEP`), so that ``status``, ``logs`` and ``cancel`` take a job id or a sweep name (its latest
    job). ``cancel`` is Ray's ``stop_job``, and the job asks Ray to stop it with SIGINT and to wait
    :data:`STOP_WAIT_S` before SIGKILL: the sweep's driver stops as it does on a local ``sweep cancel`` (its trials
    end, their runs are marked killed, the sweep ends ``cancelled``: :data:`~geoadapt.sweep.tracking.driver.
    CANCEL_SIGNAL_ENV` tells it that SIGINT is a cancellation), and submitting the same spec again resumes it.

Ray 2.61 authenticates its HTTP API: the client reads the cluster's token from ``~/.ray/auth_token`` or the file
``RAY_AUTH_TOKEN_PATH`` names (``ray get-auth-token`` on the head prints it). Nothing here imports Ray until a
command needs the cluster.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import secrets
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from geoadapt.errors import UsageError
from geoadapt.sweep.tracking.directory import DEFAULT_ROOT, SWEEP_FILE, read_meta
from geoadapt.sweep.tracking.driver import CANCEL_SIGNAL_ENV

SPEC_ENV = "GEOADAPT_SWEEP_SPEC"
META_SWEEP, META_STORAGE, META_TRACKING, META_SPEC = ("geoadapt.sweep", "geoadapt.storage", "geoadapt.tracking_uri",
                                                      "geoadapt.spec")
META_SET = "geoadapt.set"  # the --set overrides the spec was submitted with (a JSON list), for the resubmission
STOP_WAIT_S = 60  # seconds the driver has to stop after SIGINT before Ray SIGKILLs it
REQUEST_TIMEOUT_S = 30.0
MAX_SPEC_CHARS = 100_000  # an environment variable holds at most 128 KiB on Linux
SUBMITTED_DIR = ".submitted"  # under the storage root: the spec file each fresh run was started from
PROGRESS = re.compile(r"^sweep: (\d+)/(\d+) done, (\d+) running, (\d+) failed, best (\S+) (\S+?)(,|$)")


# -- the cluster ---------------------------------------------------------------------------------------------------
def api_address(address: str | None) -> str:
    address = address or os.environ.get("RAY_API_SERVER_ADDRESS")
    if not address:
        raise UsageError("--address: give the cluster's jobs API, http://HEAD:8265 (or set RAY_API_SERVER_ADDRESS)")
    if not re.match(r"^https?://[^/\s]+", address):
        raise UsageError(f"--address {address}: not a jobs API URL; give http://HEAD:8265 (the dashboard's port, "
                         "not the GCS address)")
    return address.rstrip("/")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0].rstrip(".") if text else exc.__class__.__name__


def job_client(address: str):
    """A :class:`ray.job_submission.JobSubmissionClient` for ``address``; no answer is one line (exit 2)."""
    try:
        from ray.job_submission import JobSubmissionClient  # noqa: PLC0415 (Ray, only when the cluster is asked)
    except ImportError as exc:  # pragma: no cover (ray[default] is in the cluster and test extras)
        raise UsageError(f"the jobs API needs ray[default]: pip install 'geoadapt[cluster]' ({_first_line(exc)})"
                         ) from None
    try:
        return JobSubmissionClient(address)
    except ConnectionError as exc:  # Ray's AuthenticationError is one too
        if exc.__class__.__name__ == "AuthenticationError":
            raise UsageError(f"--address {address}: {_first_line(exc)} (this machine needs the cluster's token: `ray "
                             "get-auth-token` on the head, into ~/.ray/auth_token or RAY_AUTH_TOKEN_PATH)") from None
        raise UsageError(f"--address {address}: no Ray jobs API answers there ({_first_line(exc)})") from None
    except (OSError, RuntimeError, ValueError) as exc:
        raise UsageError(f"--address {address}: {_first_line(exc)}") from None


def _call(address: str, fn, *args, **kwargs):
    """One request to the jobs API; a failure is one line naming the address."""
    try:
        return fn(*args, **kwargs)
    except (ConnectionError, OSError, RuntimeError) as exc:
        raise UsageError(f"--address {address}: {_first_line(exc)}") from None


def sweep_jobs(client, name: str, address: str) -> list:
    """The jobs submitted for sweep ``name``, oldest first."""
    jobs = [j for j in _call(address, client.list_jobs) if (j.metadata or {}).get(META_SWEEP) == name]
    return sorted(jobs, key=lambda j: (j.start_time or 0, j.submission_id or ""))


def find_job(client, job_or_name: str, address: str):
    """A job by its submission (or Ray job) id, else the latest job of the sweep of that name."""
    jobs = _call(address, client.list_jobs)
    for job in jobs:
        if job_or_name in (job.submission_id, job.job_id):
            return job
    named = sweep_jobs(client, job_or_name, address)
    if named:
        return named[-1]
    sweeps = sorted({(j.metadata or {}).get(META_SWEEP) for j in jobs} - {None})
    raise UsageError(f"{job_or_name}: no job or sweep of that name on the cluster at {address} ("
                     + (f"sweeps there: {', '.join(sweeps)}" if sweeps else "no sweep submitted there") + ")")


# -- submit --------------------------------------------------------------------------------------------------------
def _default_tracking_uri(spec_uri: str | None) -> str:
    """``--tracking-uri``'s default: the spec's, ``MLFLOW_TRACKING_URI``, else ``./mlflow.db`` made absolute."""
    return spec_uri or os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{Path.cwd().resolve() / 'mlflow.db'}"


def _runtime_env(spec_text: str, runtime_env_json: str | None) -> dict[str, Any]:
    """The user's runtime_env, with the spec and the stop settings in its env_vars."""
    env: dict[str, Any] = {}
    if runtime_env_json:
        try:
            env = json.loads(runtime_env_json)
        except ValueError as exc:
            raise UsageError(f"--runtime-env-json: not JSON ({_first_line(exc)})") from None
        if not isinstance(env, dict) or not isinstance(env.get("env_vars") or {}, dict):
            raise UsageError("--runtime-env-json: a runtime_env is a JSON object (env_vars: an object)")
    env_vars = dict(env.get("env_vars") or {})
    if "MLFLOW_TRACKING_URI" in env_vars:  # the driver gives it to every trial itself, from the sweep's record
        raise UsageError("--runtime-env-json: env_vars.MLFLOW_TRACKING_URI: give it as --tracking-uri")
    env_vars.update({SPEC_ENV: spec_text, "RAY_JOB_STOP_SIGNAL": "SIGINT", CANCEL_SIGNAL_ENV: "SIGINT",
                     "RAY_JOB_STOP_WAIT_TIME_S": str(STOP_WAIT_S)})
    return {**env, "env_vars": env_vars}


def submit(spec: str, address: str, *, tracking_uri: str | None = None, storage: str | None = None,
           runtime_env_json: str | None = None, overrides: list[str] | tuple[str, ...] = ()) -> dict[str, Any]:
    """Validate ``spec`` (with its ``--set`` ``overrides``: the job gets the spec they make) and submit its sweep as
    a Ray Job at ``address`` (module docstring); returns what was submitted. A sweep whose job is still running is
    refused."""
    from geoadapt.sweep.spec import load_spec  # noqa: PLC0415 (the spec's checks import torch)

    loaded = load_spec(spec, overrides)
    if len(loaded.text) > MAX_SPEC_CHARS:
        raise UsageError(f"{spec}: {len(loaded.text)} characters, more than a submitted spec's {MAX_SPEC_CHARS}")
    name = loaded.spec.name
    root = Path(storage or loaded.spec.storage or DEFAULT_ROOT).expanduser().resolve()
    runtime_env = _runtime_env(loaded.text, runtime_env_json)
    client = job_client(address)
    previous = sweep_jobs(client, name, address)
    live = [j for j in previous if not j.status.is_terminal()]
    if live:
        raise UsageError(f"sweep {name} is running as job {live[-1].submission_id} on {address}; stop it with "
                         f"`geoadapt sweep cancel {name} --address {address}` first")
    recorded = next((j.metadata[META_TRACKING] for j in reversed(previous) if META_TRACKING in j.metadata), None)
    uri = tracking_uri or recorded or _default_tracking_uri(loaded.spec.tracking.uri)
    job_id = f"geoadapt-{name}-{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(2)}"
    args = ["--name", name, "--storage", str(root), "--tracking-uri", uri] + (["--moved"] if tracking_uri else [])
    entrypoint = "exec python -m geoadapt.sweep.jobs " + " ".join(shlex.quote(a) for a in args)
    spec_ref = str(Path(spec).resolve()) if Path(spec).is_file() else spec
    metadata = {META_SWEEP: name, META_STORAGE: str(root), META_TRACKING: uri, META_SPEC: spec_ref,
                **({META_SET: json.dumps(list(overrides))} if overrides else {})}
    _call(address, client.submit_job, entrypoint=entrypoint, submission_id=job_id, runtime_env=runtime_env,
          metadata=metadata)
    return {"job_id": job_id, "sweep": name, "tracking_uri": uri, "sweep_dir": str(root / name),
            "address": address, "resubmitted": bool(previous)}


# -- status, logs, cancel ------------------------------------------------------------------------------------------
def parse_logs(text: str) -> dict[str, Any]:
    """What a sweep job's logs say: the last progress line's counts, the outcome JSON (or, for a sweep that was
    already finished, its status JSON) and the last geoadapt error line."""
    out: dict[str, Any] = {"progress": None, "outcome": None, "error": None}
    for line in text.splitlines():
        line = line.strip()
        m = PROGRESS.match(line)
        if m:
            best = None if m.group(6) == "-" else float(m.group(6))
            out["progress"] = {"done": int(m.group(1)), "total": int(m.group(2)), "running": int(m.group(3)),
                               "failed": int(m.group(4)), "best": {"metric": m.group(5), "value": best}}
        elif line.startswith("{"):
            try:
                doc = json.loads(line)
            except ValueError:
                continue
            if isinstance(doc, dict) and ("sweep_dir" in doc or "done" in doc):
                out["outcome"] = doc
        elif re.match(r"^geoadapt [\w-]+: ", line) and ("error" in line or "interrupted" in line):
            out["error"] = line
    return out


def _counts(parsed: dict[str, Any]) -> dict[str, Any]:
    """done / total / running / failed / best from the outcome if the driver printed one, else its progress."""
    outcome, progress = parsed["outcome"], parsed["progress"] or {}
    if outcome is not None and "sweep_dir" in outcome:  # a run's or resume's outcome
        return {"done": outcome["finished"], "total": outcome["trials"], "running": 0,
                "failed": outcome.get("failed", 0), "best": outcome.get("best")}
    if outcome is not None:  # `sweep resume` of a finished sweep prints its status
        return {"done": outcome["done"], "total": outcome["total"], "running": 0, "failed": outcome["failed"],
                "best": outcome.get("best")}
    return {k: progress.get(k) for k in ("done", "total", "running", "failed", "best")}


def sweep_state(ray_status: str, exit_code: int | None, parsed: dict[str, Any]) -> str:
    """The sweep's state from its job's: pending, running, finished, cancelled (stopped by ``cancel``),
    interrupted (its driver stopped on a signal or lost its tracking server) or failed."""
    if ray_status in ("PENDING", "RUNNING"):
        return ray_status.lower()
    if ray_status == "STOPPED":
        return "cancelled"
    outcome = parsed["outcome"] or {}
    if outcome.get("state") in ("stopped", "cancelled", "interrupted", "failed"):  # the driver's own word
        return outcome["state"]
    if exit_code == 130 or outcome.get("interrupted"):
        return "interrupted"
    return "finished" if ray_status == "SUCCEEDED" else "failed"


def job_status(client, job_or_name: str, address: str) -> dict[str, Any]:
    """A submitted sweep's state (:func:`sweep_state`), its trial counts and where it lives on the cluster."""
    job = find_job(client, job_or_name, address)
    meta = job.metadata or {}
    parsed = parse_logs(_call(address, client.get_job_logs, job.submission_id))
    state = sweep_state(str(job.status.value), getattr(job, "driver_exit_code", None), parsed)
    name = meta.get(META_SWEEP)
    jobs = [j.submission_id for j in sweep_jobs(client, name, address)] if name else []
    out: dict[str, Any] = {
        "sweep": name, "job_id": job.submission_id, "status": state, "job_status": str(job.status.value),
        **_counts(parsed), "tracking_uri": meta.get(META_TRACKING),
        "sweep_dir": str(Path(meta[META_STORAGE]) / name) if name and META_STORAGE in meta else None,
        "started": job.start_time and time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(job.start_time / 1000)),
        "other_jobs": [j for j in jobs if j != job.submission_id]}
    if state == "failed":
        out["error"] = parsed["error"] or _first_line(Exception(job.message or "")) or None
    if state in ("stopped", "cancelled", "interrupted", "failed") and META_SPEC in meta:
        out["resume"] = _resubmission(meta, address)
    return out


def format_job_status(s: dict[str, Any]) -> str:
    total = "?" if s["total"] is None else s["total"]
    done = "?" if s["done"] is None else s["done"]
    best = s.get("best") or {}
    lines = [f"sweep {s['sweep']}: {s['status']} (job {s['job_id']}, Ray {s['job_status']}, started {s['started']})",
             f"  trials: {done}/{total} done, {s['running'] or 0} running, {s['failed'] or 0} failed",
             f"  best: {best['metric']} {best['value']:.4g}" if best.get("value") is not None else "  best: -",
             f"  tracking: {s['tracking_uri']}", f"  sweep dir (on the cluster): {s['sweep_dir']}"]
    if s.get("error"):
        lines.append(f"  error: {s['error']}")
    if s.get("resume"):
        lines.append(f"  resume: {s['resume']}")
    if s["other_jobs"]:
        lines.append(f"  other jobs of this sweep: {', '.join(s['other_jobs'])}")
    return "\n".join(lines)


def print_logs(client, job_or_name: str, address: str, tail: int | None = None, follow: bool = False) -> None:
    job = find_job(client, job_or_name, address)
    if follow:
        import asyncio  # noqa: PLC0415

        async def stream() -> None:
            async for chunk in client.tail_job_logs(job.submission_id):
                print(chunk, end="", flush=True)

        _call(address, asyncio.run, stream())
        return
    text = _call(address, client.get_job_logs, job.submission_id)
    lines = text.splitlines()
    print("\n".join(lines[-tail:] if tail else lines))


def _resubmission(meta: dict[str, str], address: str) -> str:
    """The command that resumes a job's sweep: its spec submitted again, with the same ``--set`` overrides."""
    from geoadapt.sweep.spec.overrides import command_args  # noqa: PLC0415

    try:
        given = json.loads(meta.get(META_SET, "[]"))
    except ValueError:
        given = []
    return f"geoadapt sweep submit {shlex.quote(meta.get(META_SPEC, 'SPEC'))}{command_args(given)} --address {address}"


def cancel_job(client, job_or_name: str, address: str, wait_s: float = 0.0) -> dict[str, Any]:
    """Stop a submitted sweep's running job as Ctrl-C stops a local driver (SIGINT); with ``wait_s``, wait up to
    that long for the job to end. A job that is not running is a :class:`UsageError`."""
    job = find_job(client, job_or_name, address)
    meta = job.metadata or {}
    name = meta.get(META_SWEEP, job_or_name)
    if job.status.is_terminal():
        raise UsageError(f"sweep {name}: job {job.submission_id} is not running ({job.status.value}); nothing to "
                         "cancel")
    _call(address, client.stop_job, job.submission_id)
    stopped = False
    deadline = time.monotonic() + wait_s
    while wait_s > 0 and time.monotonic() < deadline:
        if _call(address, client.get_job_status, job.submission_id).is_terminal():
            stopped = True
            break
        time.sleep(0.5)
    resume = _resubmission(meta, address)
    return {"sweep": name, "job_id": job.submission_id, "signal": "SIGINT", "stopped": stopped, "resume": resume}


# -- the job's entrypoint, on the cluster --------------------------------------------------------------------------
def entry_argv(name: str, storage: Path, tracking_uri: str, moved: bool, text: str) -> list[str]:
    """The ``geoadapt`` command the job runs: ``sweep resume`` of an existing sweep of the same spec, else
    ``sweep run`` of the spec written under the storage root."""
    sweep_dir = storage / name
    if (sweep_dir / SWEEP_FILE).is_file():
        recorded = read_meta(sweep_dir).get("spec_hash")
        if recorded != hashlib.sha256(text.encode()).hexdigest()[:16]:
            raise UsageError(f"sweep {name!r} already exists at {sweep_dir}, started from another spec: submit "
                             "that spec to resume it, or give this one another name")
        return ["sweep", "resume", str(sweep_dir)] + (["--tracking-uri", tracking_uri] if moved else [])
    spec_file = storage / SUBMITTED_DIR / f"{name}.yaml"
    spec_file.parent.mkdir(parents=True, exist_ok=True)
    spec_file.write_text(text)
    return ["sweep", "run", str(spec_file), "--storage", str(storage), "--tracking-uri", tracking_uri]


def job_entry(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m geoadapt.sweep.jobs", description="a submitted sweep's entrypoint")
    p.add_argument("--name", required=True)
    p.add_argument("--storage", required=True)
    p.add_argument("--tracking-uri", required=True)
    p.add_argument("--moved", action="store_true", help="the tracking URI was given at submission")
    args = p.parse_args(argv)
    text = os.environ.get(SPEC_ENV)
    if text is None:
        print(f"geoadapt sweep submit: error: {SPEC_ENV} is not set (run this through `geoadapt sweep submit`)",
              file=sys.stderr)
        return 2
    try:
        command = entry_argv(args.name, Path(args.storage), args.tracking_uri, args.moved, text)
    except UsageError as exc:
        print(f"geoadapt sweep submit: error: {exc}", file=sys.stderr)
        return 2
    print(f"geoadapt job: geoadapt {shlex.join(command)}", file=sys.stderr, flush=True)
    from geoadapt.cli import main  # noqa: PLC0415

    return main(command)


if __name__ == "__main__":
    sys.exit(job_entry())

"""The sweep actions that talk to a cluster's jobs API (:mod:`geoadapt.sweep.jobs`): ``submit`` and ``logs``, and
``status`` / ``cancel`` given ``--address``."""

from __future__ import annotations

import argparse
import json
import socket
import sys

from geoadapt.commands._args import positive_int, set_argument
from geoadapt.sweep import jobs

ADDRESS_HELP = "the cluster's jobs API, http://HEAD:8265 (default: RAY_API_SERVER_ADDRESS)"


def add_submit(s: argparse.ArgumentParser) -> None:
    s.add_argument("spec", metavar="SPEC", help="sweep spec (YAML), or the name of a shipped one")
    set_argument(s)
    s.add_argument("--address", metavar="URL", help=ADDRESS_HELP)
    s.add_argument("--tracking-uri", metavar="URI", help="MLflow tracking URI, as the cluster reaches it (default: "
                   "the sweep's earlier job's, the spec's, MLFLOW_TRACKING_URI, else sqlite:///$PWD/mlflow.db)")
    s.add_argument("--storage", metavar="DIR", help="root of sweep directories on the cluster (default: spec, else "
                   "./sweep_runs, made absolute here)")
    s.add_argument("--runtime-env-json", metavar="JSON", help="a Ray runtime_env for the job (e.g. pip, env_vars), "
                   "merged with the one that carries the spec")


def add_logs(g: argparse.ArgumentParser) -> None:
    g.add_argument("sweep", metavar="JOB_OR_NAME", help="a job id, or a sweep name (its latest job)")
    g.add_argument("--address", metavar="URL", help=ADDRESS_HELP)
    g.add_argument("--tail", type=positive_int, metavar="N", help="the last N lines only")
    g.add_argument("--follow", action="store_true", help="stream the logs until the job ends")


def run(args: argparse.Namespace) -> int:
    """``submit``, ``logs``, and ``status`` / ``cancel`` of a submitted sweep."""
    address = jobs.api_address(args.address)
    before = socket.getdefaulttimeout()
    socket.setdefaulttimeout(jobs.REQUEST_TIMEOUT_S)  # Ray's client sets none: a silent host would hang the command
    try:
        return _run(args, address)
    finally:
        socket.setdefaulttimeout(before)


def _run(args: argparse.Namespace, address: str) -> int:
    if args.sweep_command == "submit":
        out = jobs.submit(args.spec, address, tracking_uri=args.tracking_uri, storage=args.storage,
                          runtime_env_json=args.runtime_env_json, overrides=args.overrides)
        print(json.dumps(out))
        print(f"geoadapt sweep: submitted {out['sweep']} as job {out['job_id']}"
              + (" (it resumes the sweep)" if out["resubmitted"] else "") + f"; MLflow: {out['tracking_uri']}; "
              f"follow it with: geoadapt sweep status {out['sweep']} --address {address}", file=sys.stderr)
    elif args.sweep_command == "status":
        status = jobs.job_status(jobs.job_client(address), args.sweep, address)
        print(json.dumps(status, default=str) if args.json else jobs.format_job_status(status))
    elif args.sweep_command == "logs":
        jobs.print_logs(jobs.job_client(address), args.sweep, address, tail=args.tail, follow=args.follow)
    else:
        result = jobs.cancel_job(jobs.job_client(address), args.sweep, address, wait_s=float(args.wait or 0))
        print(json.dumps(result))
        if not result["stopped"]:
            print(f"geoadapt sweep: asked job {result['job_id']} to stop (SIGINT to its driver); resume later with: "
                  f"{result['resume']}", file=sys.stderr)
    return 0

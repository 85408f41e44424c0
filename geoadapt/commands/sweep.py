"""``geoadapt sweep ACTION``: tracked sweeps. ``run SPEC`` / ``resume`` / ``list`` / ``status`` / ``cancel`` /
``stop`` / ``submit`` / ``logs`` / ``diff A B`` / ``best``.

``run`` validates the spec (any error: one line naming the field, exit 2, before Ray starts), then runs it on
an in-process Ray bound to 127.0.0.1 (or the cluster at ``--address`` / ``RAY_ADDRESS``), tracking every trial in
MLflow (``--tracking-uri``, the spec's ``tracking.uri``, ``MLFLOW_TRACKING_URI``, else ``sqlite:///./mlflow.db``).
``--dry-run`` prints the trial count and the first trials' configs and starts nothing; ``--set KEY=VALUE`` changes
a value of the spec first (:mod:`geoadapt.sweep.spec.overrides`). ``resume`` finishes a
sweep whose driver stopped; no finished trial runs again, no trial gets a second MLflow run. ``diff`` prints what
differs between two sweeps' specs and recorded versions; ``best`` writes the best configs as a runnable spec and,
with ``--reevaluate N``, re-runs them on N fresh seeds beside the sweep's estimate. ``list``, ``status``,
``cancel`` and ``stop`` read (and ``stop`` / ``cancel`` write the stop request in) the sweep directories alone
(:mod:`geoadapt.sweep.manage`): no Ray, no MLflow, no torch. ``submit``, ``logs``, and ``status`` / ``cancel``
with ``--address`` talk to a cluster's jobs API (:mod:`geoadapt.commands._sweep_jobs`).

Each action is one entry of :data:`ACTIONS` (its help, the function that adds its arguments, the one that runs
it), as :data:`geoadapt.cli.COMMANDS` registers commands. The sweep packages are imported inside the handlers: the
CLI imports every command module when it starts, a spec brings the trial model (torch) and a run brings Ray, and
a dry run or a bad spec must not import Ray or MLflow.
"""

from __future__ import annotations

import argparse
import json
import sys

from geoadapt.commands import _sweep_jobs, _sweep_run
from geoadapt.commands._actions import Action, add_actions, run_action
from geoadapt.commands._args import alias_name, model_name, positive_int, set_argument, writable_file

SWEEP_HELP = "sweep directory, or a sweep name under --storage (default ./sweep_runs)"
STORAGE_HELP = "root of sweep directories (default ./sweep_runs)"
JOB_HELP = "a submitted sweep's cluster (jobs API, http://HEAD:8265): NAME_OR_PATH is then a job id or sweep name"
RAY_HELP = "Ray cluster to join (default: RAY_ADDRESS, else in-process)"
_dry_run = _sweep_run.dry_run  # the dry run's plan (tests read it)


def _run_args(r: argparse.ArgumentParser) -> None:
    r.add_argument("spec", metavar="SPEC", help="sweep spec (YAML, e.g. sweeps/example.yaml), or the name of a "
                   "shipped one (e.g. quickstart)")
    r.add_argument("--address", metavar="ADDR", help=RAY_HELP)
    r.add_argument("--tracking-uri", metavar="URI", help="MLflow tracking URI (default: spec, MLFLOW_TRACKING_URI, "
                   "else sqlite:///./mlflow.db)")
    r.add_argument("--storage", metavar="DIR", help="root of sweep directories (default: spec, else ./sweep_runs)")
    set_argument(r)
    r.add_argument("--dry-run", action="store_true", help="validate, print the trial count and first configs (and "
                   "the spec as --set left it)")
    r.add_argument("--show", type=positive_int, default=5, metavar="N", help="configs the dry run prints")
    _output_args(r)


def _output_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true", help="no live progress on stderr")
    p.add_argument("--verbose", action="store_true", help="Ray's, Tune's and MLflow's own messages too")


def _resume_args(s: argparse.ArgumentParser) -> None:
    s.add_argument("sweep", metavar="NAME_OR_PATH", help=SWEEP_HELP)
    s.add_argument("--address", metavar="ADDR", help=RAY_HELP)
    s.add_argument("--tracking-uri", metavar="URI", help="the sweep's MLflow server at a new address (it moved): "
                   "replaces the recorded URI, and the run journal records the change")
    s.add_argument("--storage", metavar="DIR", help=STORAGE_HELP)
    _output_args(s)


def _list_args(ls: argparse.ArgumentParser) -> None:
    ls.add_argument("--storage", metavar="DIR", help=STORAGE_HELP)
    ls.add_argument("--json", action="store_true", help="print JSON")


def _status_args(st: argparse.ArgumentParser) -> None:
    st.add_argument("sweep", metavar="NAME_OR_PATH", help=SWEEP_HELP)
    st.add_argument("--storage", metavar="DIR", help=STORAGE_HELP)
    st.add_argument("--json", action="store_true", help="print JSON")
    st.add_argument("--address", metavar="URL", help=JOB_HELP)


def _cancel_args(c: argparse.ArgumentParser) -> None:
    _status_args(c)
    c.add_argument("--wait", type=positive_int, default=None, metavar="S",
                   help="wait up to S seconds for the driver to exit")


def _stop_args(c: argparse.ArgumentParser) -> None:
    c.add_argument("sweep", metavar="NAME_OR_PATH", help=SWEEP_HELP)
    c.add_argument("--graceful", action="store_true", help="let the running trials finish and start no new one")
    c.add_argument("--storage", metavar="DIR", help=STORAGE_HELP)
    c.add_argument("--json", action="store_true", help="print JSON")
    c.add_argument("--wait", type=positive_int, default=None, metavar="S",
                   help="wait up to S seconds for the driver to exit")


def _diff_args(d: argparse.ArgumentParser) -> None:
    d.add_argument("a", metavar="A", help=SWEEP_HELP)
    d.add_argument("b", metavar="B", help=SWEEP_HELP)
    d.add_argument("--storage", metavar="DIR", help=STORAGE_HELP)
    d.add_argument("--json", action="store_true", help="print JSON")


def _best_args(b: argparse.ArgumentParser) -> None:
    b.add_argument("sweep", metavar="NAME_OR_PATH", help=SWEEP_HELP)
    b.add_argument("--storage", metavar="DIR", help=STORAGE_HELP)
    b.add_argument("--top", type=positive_int, default=1, metavar="K", help="how many configs (default 1)")
    b.add_argument("--out", type=writable_file, metavar="FILE", help="write the spec here (default: print it)")
    b.add_argument("--name", metavar="NAME", help="name of the written spec (default: <sweep>-best)")
    b.add_argument("--reevaluate", type=positive_int, metavar="N", help="re-run the configs on N fresh seeds")
    b.add_argument("--address", metavar="ADDR", help="Ray cluster to join for --reevaluate")
    b.add_argument("--register", type=model_name, metavar="MODEL",
                   help="register each config's best trial (its adapter model) as a version of MODEL in the MLflow "
                   "model registry (a trial registered before keeps its version); prints JSON")
    b.add_argument("--alias", type=alias_name, default="champion", metavar="ALIAS",
                   help="with --register: the alias of the best config's version, moved only where it beats the "
                   "version the alias names on the sweep's metric (it loads as models:/MODEL@ALIAS)")
    b.add_argument("--force", action="store_true", help="with --register: move the alias to the best config's "
                   "version even where it does not beat the current one")
    b.add_argument("--tracking-uri", metavar="URI", help="MLflow tracking URI for --register (default: the sweep's)")
    b.add_argument("--quiet", action="store_true", help="no live progress on stderr")


def _list(args: argparse.Namespace) -> int:
    from geoadapt.sweep.manage import format_list, list_sweeps

    rows = list_sweeps(args.storage)
    print(json.dumps(rows, default=str) if args.json else format_list(rows))
    return 0


def _status(args: argparse.Namespace) -> int:
    if args.address is not None:
        return _sweep_jobs.run(args)
    from geoadapt.sweep.manage import format_status, sweep_status
    from geoadapt.sweep.tracking.directory import find_sweep

    status = sweep_status(find_sweep(args.sweep, args.storage), trials=True)
    print(json.dumps(status, default=str) if args.json else format_status(status))
    return 0


def _cancel(args: argparse.Namespace) -> int:
    if getattr(args, "address", None) is not None:
        return _sweep_jobs.run(args)
    from geoadapt.sweep.manage import format_cancel, stop_sweep

    graceful = getattr(args, "graceful", False)
    result = stop_sweep(args.sweep, args.storage, graceful=graceful, wait_s=float(args.wait or 0),
                        by=f"sweep {args.sweep_command}" + (" --graceful" if graceful else ""))
    print(json.dumps(result) if args.json else format_cancel(result))
    if args.json and not result["stopped"]:
        print(f"geoadapt sweep: asked the driver (pid {result['pid']}) to stop; resume later with: "
              f"{result['resume']}", file=sys.stderr)
    return 0


def _diff(args: argparse.Namespace) -> int:
    from geoadapt.sweep.records import format_diff, sweep_diff

    diff = sweep_diff(args.a, args.b, args.storage)
    print(json.dumps(diff, default=str) if args.json else format_diff(diff))
    return 0


#: action -> its help, description, arguments and handler. A new action is one function pair plus one line here.
ACTIONS: dict[str, Action] = {
    "run": Action("validate a spec and run its sweep", "validate a spec and run it", _run_args,
                  _sweep_run.run_action),
    "resume": Action("finish a stopped sweep", "finish a sweep that did not finish (stopped, cancelled, "
                     "interrupted or failed)",
                     _resume_args, _sweep_run.resume_action),
    "list": Action("every sweep under a storage root: status, done/total, best", "every sweep under --storage: its "
                   "status (running, finished, stopped, cancelled, interrupted, failed), trials done of total and "
                   "best value so far, from the sweep directories alone", _list_args, _list),
    "status": Action("one sweep's status and its running trials", "one sweep's status, trials done of total, best "
                     "so far and running trials", _status_args, _status),
    "cancel": Action("stop a running sweep now so that resume finishes it", "stop a running sweep now (SIGINT to "
                     "its driver, the stop recorded as asked for): its running trials end, their runs are marked "
                     "killed, the sweep ends cancelled, and `geoadapt sweep resume` finishes it later",
                     _cancel_args, _cancel),
    "stop": Action("stop a running sweep: now, or --graceful (running trials finish)", "stop a running sweep. "
                   "Without --graceful as `sweep cancel` does; with --graceful no new trial starts, the running "
                   "ones finish, then the driver ends the sweep as stopped (resumable)", _stop_args, _cancel),
    "submit": Action("run a sweep as a Ray Job on a cluster and return", "validate a spec and submit its sweep as "
                     "a Ray Job (the spec and options travel with it); prints the job id, the sweep name and the "
                     "MLflow tracking URI, and returns. A resubmitted name resumes its sweep",
                     _sweep_jobs.add_submit, _sweep_jobs.run),
    "logs": Action("a submitted sweep's job logs", "print the logs of a submitted sweep's job (its progress lines "
                   "and outcome), by job id or sweep name (its latest job)", _sweep_jobs.add_logs, _sweep_jobs.run),
    "diff": Action("what differs between two sweeps' specs and versions", "print what differs between two sweeps: "
                   "spec fields (defaults filled in, flattened) and recorded code and package versions", _diff_args,
                   _diff),
    "best": Action("the best configs of a sweep as a runnable spec", "write a complete, runnable spec for a sweep's "
                   "best configs; --reevaluate runs them again on fresh seeds at full budget and prints the result "
                   "beside the sweep's estimate", _best_args, _sweep_run.best_action),
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_actions(p, ACTIONS, "sweep_command")


run = run_action

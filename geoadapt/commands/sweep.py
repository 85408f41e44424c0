"""``geoadapt sweep run SPEC`` / ``resume`` / ``list`` / ``status`` / ``cancel`` / ``diff A B`` / ``best``: tracked
sweeps.

``run`` validates the spec (any error: one line naming the field, exit 2, before Ray starts), then runs it on
an in-process Ray bound to 127.0.0.1 (or the cluster at ``--address`` / ``RAY_ADDRESS``), tracking every trial in
MLflow (``--tracking-uri``, the spec's ``tracking.uri``, ``MLFLOW_TRACKING_URI``, else ``sqlite:///./mlflow.db``).
``--dry-run`` prints the trial count and the first trials' configs and starts nothing. ``resume`` finishes a
sweep whose driver stopped; no finished trial runs again, no trial gets a second MLflow run. ``diff`` prints what
differs between two sweeps' specs and recorded versions; ``best`` writes the best configs as a runnable spec and,
with ``--reevaluate N``, re-runs them on N fresh seeds beside the sweep's estimate. ``list``, ``status`` and
``cancel`` read the sweep directories alone (:mod:`geoadapt.sweep.manage`): no Ray, no MLflow, no torch.

The sweep packages are imported inside the handlers: the CLI imports every command module when it starts, a spec
brings the trial model (torch) and a run brings Ray, and a dry run or a bad spec must not import Ray or MLflow.
"""

from __future__ import annotations

import argparse
import json
import sys

from geoadapt.commands._args import alias_name, model_name, positive_int, quiet_mlflow, writable_file
from geoadapt.sweep import jobs

SWEEP_HELP = "sweep directory, or a sweep name under --storage (default ./sweep_runs)"
STORAGE_HELP = "root of sweep directories (default ./sweep_runs)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="sweep_command", required=True, metavar="ACTION", parser_class=type(p))
    r = sub.add_parser("run", help="validate a spec and run its sweep", description="validate a spec and run it")
    r.add_argument("spec", metavar="SPEC", help="sweep spec (YAML, e.g. sweeps/example.yaml), or the name of a "
                   "shipped one (e.g. quickstart)")
    r.add_argument("--address", metavar="ADDR", help="Ray cluster to join (default: RAY_ADDRESS, else in-process)")
    r.add_argument("--tracking-uri", metavar="URI", help="MLflow tracking URI (default: spec, MLFLOW_TRACKING_URI, "
                   "else sqlite:///./mlflow.db)")
    r.add_argument("--storage", metavar="DIR", help="root of sweep directories (default: spec, else ./sweep_runs)")
    r.add_argument("--dry-run", action="store_true", help="validate, print the trial count and first configs")
    r.add_argument("--show", type=positive_int, default=5, metavar="N", help="configs the dry run prints")
    r.add_argument("--quiet", action="store_true", help="no live progress on stderr")
    s = sub.add_parser("resume", help="finish a stopped sweep", description="finish a stopped sweep")
    s.add_argument("sweep", metavar="NAME_OR_PATH", help=SWEEP_HELP)
    s.add_argument("--address", metavar="ADDR", help="Ray cluster to join (default: RAY_ADDRESS, else in-process)")
    s.add_argument("--quiet", action="store_true", help="no live progress on stderr")
    s.add_argument("--tracking-uri", metavar="URI", help="the sweep's MLflow server at a new address (it moved): "
                   "replaces the recorded URI, and the run journal records the change")
    s.add_argument("--storage", metavar="DIR", help=STORAGE_HELP)
    ls = sub.add_parser("list", help="every sweep under a storage root: status, done/total, best",
                        description="every sweep under --storage: its status (running, finished, interrupted, "
                        "failed), trials done of total and best value so far, from the sweep directories alone")
    ls.add_argument("--storage", metavar="DIR", help=STORAGE_HELP)
    ls.add_argument("--json", action="store_true", help="print JSON")
    st = sub.add_parser("status", help="one sweep's status and its running trials",
                        description="one sweep's status, trials done of total, best so far and running trials")
    st.add_argument("sweep", metavar="NAME_OR_PATH", help=SWEEP_HELP)
    st.add_argument("--storage", metavar="DIR", help=STORAGE_HELP)
    st.add_argument("--json", action="store_true", help="print JSON")
    st.add_argument("--address", metavar="URL", help="a submitted sweep's cluster (jobs API, http://HEAD:8265): "
                    "NAME_OR_PATH is then a job id or sweep name")
    c = sub.add_parser("cancel", help="stop a running sweep so that resume finishes it",
                       description="stop a running sweep as Ctrl-C would (SIGINT to its driver): its trials end, "
                       "their runs are marked killed, and `geoadapt sweep resume` finishes it later")
    c.add_argument("sweep", metavar="NAME_OR_PATH", help=SWEEP_HELP)
    c.add_argument("--storage", metavar="DIR", help=STORAGE_HELP)
    c.add_argument("--wait", type=positive_int, default=None, metavar="S",
                   help="wait up to S seconds for the driver to exit")
    c.add_argument("--json", action="store_true", help="print JSON")
    c.add_argument("--address", metavar="URL", help="a submitted sweep's cluster (jobs API, http://HEAD:8265): "
                   "NAME_OR_PATH is then a job id or sweep name")
    jobs.add_parsers(sub)
    d = sub.add_parser("diff", help="what differs between two sweeps' specs and versions",
                       description="print what differs between two sweeps: spec fields (defaults filled in, "
                       "flattened) and recorded code and package versions")
    d.add_argument("a", metavar="A", help=SWEEP_HELP)
    d.add_argument("b", metavar="B", help=SWEEP_HELP)
    d.add_argument("--storage", metavar="DIR", help=STORAGE_HELP)
    d.add_argument("--json", action="store_true", help="print JSON")
    b = sub.add_parser("best", help="the best configs of a sweep as a runnable spec",
                       description="write a complete, runnable spec for a sweep's best configs; --reevaluate runs "
                       "them again on fresh seeds at full budget and prints the result beside the sweep's estimate")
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
                   help="with --register: the alias of the best config's version (default champion: it loads as "
                   "models:/MODEL@champion)")
    b.add_argument("--tracking-uri", metavar="URI", help="MLflow tracking URI for --register (default: the sweep's)")
    b.add_argument("--quiet", action="store_true", help="no live progress on stderr")


def _best(args: argparse.Namespace) -> int:
    from geoadapt.errors import UsageError
    from geoadapt.sweep.records import best_document, best_text, load_sweep, rank_configs, reevaluate, write_atomic
    from geoadapt.sweep.spec import parse_spec

    sweep = load_sweep(args.sweep, args.storage)
    ranked = rank_configs(sweep)
    if not ranked:
        raise UsageError(f"{args.sweep}: no finished trial with a value of {sweep.spec.metric}")
    best = ranked[:args.top]
    doc = best_document(sweep, best, args.name)
    text = best_text(sweep, best, doc)
    parse_spec(text, args.out)  # what is written validates as a spec
    if args.out is not None:
        write_atomic(args.out, text)
    summary = {"sweep": str(sweep.path), "out": str(args.out) if args.out else None, "metric": sweep.spec.metric,
               "configs": [{"rank": i + 1, "name": b.name, "value": b.value, "trials": b.trials, "seeds": b.seeds}
                           for i, b in enumerate(best)]}
    if args.register:
        quiet_mlflow()
        from geoadapt.sweep.tracking.registry import register_winners

        summary["registered"] = register_winners(sweep, best, args.register, args.tracking_uri, args.alias)
    if args.reevaluate:
        if args.address:
            import os

            os.environ["RAY_ADDRESS"] = args.address
        result = reevaluate(sweep, best, doc, args.reevaluate, progress=not args.quiet)
        print(json.dumps({**summary, "reevaluation": result}, default=str))
        return 130 if result["interrupted"] else 0
    if args.out is None and not args.register:
        print(text, end="")
    else:
        print(json.dumps(summary, default=str))
    return 0


def _dry_run(loaded, show: int) -> dict:
    """The plan the spec's loading made (nothing is planned again), and the first configs."""
    spec, plan = loaded.spec, loaded.plan
    out: dict = {"sweep": spec.name, "algorithm": spec.search.algorithm, "spec_hash": loaded.hash,
                 "seeds_per_trial": spec.seeds_per_trial, "seeds_aggregate": spec.aggregate,
                 "metric_reduction": spec.metric_reduction, "trials": plan.total}
    if plan.trials is None:  # model-based search: the sampler proposes configs as results arrive
        import optuna  # noqa: PLC0415 (only a dry run of model-based search draws configs)

        from geoadapt.sweep.spec.entry import TrialEntry
        from geoadapt.sweep.spec.space import DefineByRun

        space = DefineByRun(spec)
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=spec.search.seed))
        first = [TrialEntry.from_tune(space(study.ask())).config for _ in range(min(show, plan.total))]
        out.update({"note": "configs are sampled by the sampler as results arrive; shown: random draws",
                    "first": first})
    else:
        out.update({"skipped": plan.skipped,
                    "first": [{"key": t.key, "name": t.name, "config": t.config} for t in plan.trials[:show]]})
    return out


def _resume_hint(outcome) -> None:
    if outcome.tracking_outage:  # stopped (or finished its trials) with MLflow writes queued
        print(f"geoadapt sweep: {outcome.tracking_outage}", file=sys.stderr)
    print(f"geoadapt sweep: interrupted with {outcome.finished}/{outcome.total} trials finished; resume with: "
          f"geoadapt sweep resume {outcome.sweep_dir}", file=sys.stderr)


def _ui_hint(outcome) -> None:
    """Where to compare the trials: the runs table's URL on a tracking server, else the `geoadapt ui` command."""
    from geoadapt.commands.ui import open_hint
    from geoadapt.sweep.tracking.directory import read_meta
    from geoadapt.sweep.tracking.mlflow_runs import read_run_map

    try:
        runs, meta = read_run_map(outcome.sweep_dir), read_meta(outcome.sweep_dir)
    except (OSError, ValueError, KeyError):  # no record to point at: nothing to say
        return
    print(open_hint(outcome.tracking_uri, runs["experiment"], runs.get("experiment_id"), outcome.parent_run_id,
                    meta.get("metric"), meta.get("mode", "max")), file=sys.stderr)


def _manage(args: argparse.Namespace) -> int:
    """``list`` / ``status`` / ``cancel``: the sweep directories alone, never Ray or MLflow."""
    from geoadapt.sweep.manage import (
        cancel_sweep,
        format_cancel,
        format_list,
        format_status,
        list_sweeps,
        sweep_status,
    )
    from geoadapt.sweep.tracking.directory import find_sweep

    if args.sweep_command == "list":
        rows = list_sweeps(args.storage)
        print(json.dumps(rows, default=str) if args.json else format_list(rows))
    elif args.sweep_command == "status":
        status = sweep_status(find_sweep(args.sweep, args.storage), trials=True)
        print(json.dumps(status, default=str) if args.json else format_status(status))
    else:
        result = cancel_sweep(args.sweep, args.storage, wait_s=float(args.wait or 0))
        print(json.dumps(result) if args.json else format_cancel(result))
        if args.json and not result["stopped"]:
            print(f"geoadapt sweep: asked the driver (pid {result['pid']}) to stop; resume later with: "
                  f"{result['resume']}", file=sys.stderr)
    return 0


#: The changed fields an existing sweep's refusal lists (``sweep diff`` shows them all).
_SHOWN_CHANGES = 4


def _refuse_existing(loaded, storage: str | None) -> None:
    """Before Ray starts: a spec whose name is taken under the storage root is refused, saying what it changes
    from the spec that sweep was started with (``sweep diff``'s fields) and how to go on."""
    from geoadapt.errors import UsageError
    from geoadapt.sweep.records import load_sweep, spec_changes
    from geoadapt.sweep.tracking.directory import SWEEP_FILE, sweep_dir_for

    sweep_dir = sweep_dir_for(loaded.spec, storage)
    if not (sweep_dir / SWEEP_FILE).exists():
        return
    name = loaded.spec.name
    resume = f"resume it with `geoadapt sweep resume {sweep_dir}`"
    try:
        changes = spec_changes(load_sweep(sweep_dir), loaded.spec)
    except UsageError:  # an unreadable record: what differs is unknown
        changes = None
    if not changes:
        same = "" if changes is None else " with this same spec"
        raise UsageError(f"sweep {name!r} already exists at {sweep_dir}{same}: {resume}, or give the spec another "
                         "name")
    shown = "; ".join(f"{k}: {a} -> {b}" for k, (a, b) in list(changes.items())[:_SHOWN_CHANGES])
    more = f"; and {len(changes) - _SHOWN_CHANGES} more" if len(changes) > _SHOWN_CHANGES else ""
    raise UsageError(f"sweep {name!r} already exists at {sweep_dir} with another spec ({len(changes)} field"
                     f"{'s' if len(changes) > 1 else ''} differ: {shown}{more}): {resume} (its recorded spec), or "
                     "give this spec another name (its name:) to run it as a new sweep")


def _resumable(args: argparse.Namespace) -> bool:
    """Before Ray starts: a finished sweep says so (exit 0), a sweep whose driver is alive is refused."""
    from geoadapt.errors import UsageError
    from geoadapt.sweep.manage import sweep_status
    from geoadapt.sweep.tracking.directory import find_sweep

    status = sweep_status(find_sweep(args.sweep, args.storage))
    if status["status"] == "finished":
        print(json.dumps(status, default=str))
        print(f"geoadapt sweep: {status['name']} is finished ({status['done']}/{status['total']} trials done, "
              f"{status['failed']} failed); nothing to resume", file=sys.stderr)
        return False
    if status["pid"] is not None:
        raise UsageError(f"sweep {status['name']} is running (driver pid {status['pid']} on {status['host']}); "
                         f"stop it with `geoadapt sweep cancel {status['path']}` first")
    return True


def run(args: argparse.Namespace) -> int:
    if jobs.handles(args):  # submit, logs, and status / cancel of a submitted sweep (geoadapt.sweep.jobs)
        return jobs.run(args)
    if args.sweep_command in ("list", "status", "cancel"):
        return _manage(args)
    if args.sweep_command == "diff":
        from geoadapt.sweep.records import format_diff, sweep_diff

        diff = sweep_diff(args.a, args.b, args.storage)
        print(json.dumps(diff, default=str) if args.json else format_diff(diff))
        return 0
    if args.sweep_command == "best":
        return _best(args)
    if args.sweep_command == "run":
        from geoadapt.sweep.spec import load_spec

        loaded = load_spec(args.spec)
        if args.dry_run:
            print(json.dumps(_dry_run(loaded, args.show), indent=1, default=str))
            return 0
        _refuse_existing(loaded, args.storage)
        from geoadapt.sweep.run.runner import run_sweep

        outcome = run_sweep(loaded, address=args.address, tracking_uri=args.tracking_uri, storage=args.storage,
                            progress=not args.quiet)
    else:
        if not _resumable(args):
            return 0
        from geoadapt.sweep.run.runner import resume_sweep
        from geoadapt.sweep.tracking.directory import find_sweep

        outcome = resume_sweep(find_sweep(args.sweep, args.storage), address=args.address, progress=not args.quiet,
                               tracking_uri=args.tracking_uri)
    print(json.dumps(outcome.as_dict()))
    if outcome.interrupted:
        _resume_hint(outcome)
        return 130
    _ui_hint(outcome)
    return 0

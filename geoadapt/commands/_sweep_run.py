"""``sweep run`` / ``resume`` / ``best``: the actions that run sweeps, and what they say when a sweep ends.

How a sweep ended decides the last line on stderr and the exit code (:func:`report_outcome`): ``finished`` 0 (the
runs table's URL or ``geoadapt ui`` command), ``stopped`` 130 (a graceful stop: not finished, as asked),
``cancelled`` 130, ``interrupted`` 130 (143 on SIGTERM), ``failed`` 1; every outcome but ``finished`` ends with the
resume command. A stop that came before the sweep was recorded says that nothing was (and how to start it again).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
from collections.abc import Iterator

from geoadapt.commands._args import quiet_mlflow

#: The exit code of each outcome (a stop on SIGTERM: 143).
EXIT_CODES = {"finished": 0, "stopped": 130, "cancelled": 130, "interrupted": 130, "failed": 1}


@contextlib.contextmanager
def _stops_as_interrupts() -> Iterator[None]:
    """Until the driver catches stops itself (once it holds the sweep's lock), SIGINT and SIGTERM stop the command
    as Ctrl-C does, so that a stop before anything is recorded is said as well; a SIGINT that a shell's background
    job inherited as ignored counts too (``sweep cancel`` sends it)."""
    def interrupt(signum, frame):
        raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _say(line: str) -> None:
    print(f"geoadapt sweep: {line}", file=sys.stderr)


def report_outcome(outcome) -> int:
    """The outcome's JSON on stdout, then one line on stderr (module docstring); the exit code."""
    print(json.dumps(outcome.as_dict()))
    resume = f"geoadapt sweep resume {outcome.sweep_dir}"
    counts = f"{outcome.finished}/{outcome.total} trials finished" + (
        f", {outcome.failed} failed" if outcome.failed else "")
    if outcome.tracking_outage:  # stopped (or finished its trials) with MLflow writes queued
        _say(outcome.tracking_outage)
    if outcome.state == "finished":
        if outcome.signal:
            _say(f"{outcome.signal} came after the last trial ended: the sweep is finished ({counts}); `{resume}` "
                 "has nothing left to do")
        _ui_hint(outcome)
        return 0
    if outcome.state == "failed":
        _say(f"failed ({outcome.error}) with {counts}; once the cause is fixed, resume with: {resume}")
        return EXIT_CODES["failed"]
    how = {"stopped": "stopped (gracefully: its running trials finished, no new one started)",
           "cancelled": "cancelled"}.get(outcome.state)
    how = how or "interrupted" + (f" ({outcome.signal})" if outcome.signal else "")
    _say(f"{how} with {counts}; resume with: {resume}")
    return 143 if outcome.signal == "SIGTERM" and outcome.state == "interrupted" else EXIT_CODES[outcome.state]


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


def _stopped_early(sweep_dir, again: str) -> int:
    """A stop (Ctrl-C, SIGTERM, or a second one at once) that the driver did not turn into an outcome."""
    from geoadapt.sweep.tracking.directory import SWEEP_FILE

    if sweep_dir is not None and (sweep_dir / SWEEP_FILE).is_file():
        _say(f"interrupted; resume with: geoadapt sweep resume {sweep_dir}")
    else:
        _say(f"interrupted before the sweep was recorded (nothing was); start it with: {again}")
    return 130


def check_task_of(spec) -> None:
    """The spec's task checked (:func:`geoadapt.tasks.check_users_task`) before a plan is shown or Ray starts: a task
    of the user's (a dotted path, a Gymnasium env ID) that breaks a convention is one line and exit 2."""
    from geoadapt.tasks import check_users_task

    check_users_task(spec.task)


def run_action(args: argparse.Namespace) -> int:
    """``sweep run SPEC``."""
    from geoadapt.sweep.spec import load_spec
    from geoadapt.sweep.tracking.directory import sweep_dir_for

    sweep_dir = None
    with _stops_as_interrupts():
        try:
            loaded = load_spec(args.spec, args.overrides)
            check_task_of(loaded.spec)
            if args.dry_run:
                print(json.dumps(dry_run(loaded, args.show), indent=1, default=str))
                return 0
            sweep_dir = sweep_dir_for(loaded.spec, args.storage)
            refuse_existing(loaded, args.storage)
            from geoadapt.sweep.run.runner import run_sweep

            outcome = run_sweep(loaded, address=args.address, tracking_uri=args.tracking_uri, storage=args.storage,
                                progress=not args.quiet, verbose=args.verbose)
        except KeyboardInterrupt:
            from geoadapt.sweep.spec.overrides import command_args

            return _stopped_early(sweep_dir, f"geoadapt sweep run {args.spec}{command_args(args.overrides)}")
    return report_outcome(outcome)


def resume_action(args: argparse.Namespace) -> int:
    """``sweep resume NAME_OR_PATH``."""
    from geoadapt.sweep.tracking.directory import find_sweep

    sweep_dir = find_sweep(args.sweep, args.storage)
    with _stops_as_interrupts():
        try:
            if not _resumable(args):
                return 0
            from geoadapt.sweep.run.runner import resume_sweep

            outcome = resume_sweep(sweep_dir, address=args.address, progress=not args.quiet,
                                   tracking_uri=args.tracking_uri, verbose=args.verbose)
        except KeyboardInterrupt:
            return _stopped_early(sweep_dir, f"geoadapt sweep resume {sweep_dir}")
    return report_outcome(outcome)
def dry_run(loaded, show: int) -> dict:
    """The plan the spec's loading made (nothing is planned again), and the first configs."""
    spec, plan = loaded.spec, loaded.plan
    out: dict = {"sweep": spec.name, "algorithm": spec.search.algorithm, "spec_hash": loaded.hash,
                 "seeds_per_trial": spec.seeds_per_trial, "seeds_aggregate": spec.aggregate,
                 "metric_reduction": spec.metric_reduction, "trials": plan.total, "set": list(loaded.overrides)}
    if loaded.overrides:  # the spec as the overrides left it, as it is recorded
        import yaml  # noqa: PLC0415

        out["spec"] = yaml.safe_load(loaded.text)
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



#: The changed fields an existing sweep's refusal lists (``sweep diff`` shows them all).
_SHOWN_CHANGES = 4


def refuse_existing(loaded, storage: str | None) -> None:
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
                     "give this spec another name (its name:, or --set name=NEW) to run it as a new sweep")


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


def _say_champion(row: dict) -> None:
    """Where ``--register``'s alias points now, and why it moved or stayed."""
    decision, where = row["champion"], row["alias_uri"]
    if decision["moved"]:
        _say(f"{where} -> version {decision['version']} ({decision['reason']})")
    elif decision["version"] == str(row["version"]):
        _say(f"{where} stays at version {decision['version']} ({decision['reason']})")
    else:
        _say(f"{where} stays at version {decision['version']}: {decision['reason']}; this sweep's best is version "
             f"{row['version']} ({row['uri']}); --force moves the alias to it")


def best_action(args: argparse.Namespace) -> int:
    from geoadapt.errors import UsageError
    from geoadapt.sweep.records import best_document, best_text, load_sweep, rank_configs, reevaluate, write_atomic
    from geoadapt.sweep.spec import parse_spec

    if args.force and not args.register:
        raise UsageError("--force: moves the alias of --register MODEL; give --register")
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

        summary["registered"] = register_winners(sweep, best, args.register, args.tracking_uri, args.alias,
                                                 force=args.force)
        _say_champion(summary["registered"][0])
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

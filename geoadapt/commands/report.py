"""``geoadapt report``: the paper's figures and a results table from a sweep's MLflow runs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from geoadapt.commands._args import quiet_mlflow
from geoadapt.errors import UsageError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--experiment", metavar="NAME", help="MLflow experiment of the sweep")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="output directory (default report/NAME)")
    p.add_argument("--tracking-uri", default=None, metavar="URI",
                   help="MLflow tracking URI (default: MLFLOW_TRACKING_URI, else ./mlflow.db)")
    p.add_argument("--no-log", action="store_true", help="do not log the report to the sweep's parent run")
    p.add_argument("--compare", nargs=2, type=Path, default=None, metavar=("RESULTS_MD", "REFERENCE_MD"),
                   help="instead of a report: compare two results.md files (this machine's against a shipped one, "
                        "docs/results/) within --tolerance; exit 1 if they disagree")
    p.add_argument("--tolerance", type=float, default=None, metavar="X",
                   help="with --compare: the largest difference of a number that still agrees (default 0.05)")


def run(args: argparse.Namespace) -> int:
    if args.compare is not None:
        return _compare(*args.compare, args.tolerance)
    if args.tolerance is not None:
        raise UsageError("--tolerance applies to --compare only")
    if args.experiment is None:
        raise UsageError("--experiment NAME is required (or --compare RESULTS_MD REFERENCE_MD)")
    # MLflow and the modules that use it are imported here, not at module level: the CLI imports every subcommand
    # module to build its parser, and a command that needs no tracking (a bad sweep spec, too) must not import MLflow.
    # The store's path is checked first (stores needs no MLflow): a missing store is said before MLflow's seconds.
    from geoadapt.mlflow.stores import require_store, resolve_tracking_uri

    out = args.out if args.out is not None else Path("report") / args.experiment
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} exists and is not a directory")
    uri = resolve_tracking_uri(args.tracking_uri)
    require_store(uri, "--tracking-uri" if args.tracking_uri else "tracking uri")  # reading never creates a store
    quiet_mlflow()
    from geoadapt.mlflow.runs import MlflowClient
    from geoadapt.report import write_report

    client = MlflowClient(tracking_uri=uri)
    if client.get_experiment_by_name(args.experiment) is None:
        names = sorted(e.name for e in client.search_experiments(max_results=1000) if e.name != "Default")
        raise UsageError(f"--experiment: no MLflow experiment named {args.experiment!r} at {uri} (experiments: "
                         f"{', '.join(names) if names else 'none'})")
    summary = write_report(client, args.experiment, out, log_to_parent=not args.no_log)
    print(json.dumps(summary))
    return 0


def _compare(ours: Path, reference: Path, tolerance: float | None) -> int:
    """``--compare``: the disagreements of two results tables, one a line; 0 when they agree, 1 when not."""
    from geoadapt.results_compare import DEFAULT_TOLERANCE, compare_files

    tolerance = DEFAULT_TOLERANCE if tolerance is None else tolerance
    if not tolerance >= 0:
        raise UsageError(f"--tolerance must be >= 0, got {tolerance}")
    for path in (ours, reference):
        if not path.is_file():
            raise UsageError(f"--compare: {path} is not a file")
    try:
        differences = compare_files(ours, reference, tolerance)
    except UnicodeDecodeError:
        raise UsageError(f"--compare: {ours} or {reference} is not a text file") from None
    for d in differences:
        print(d)
    print(f"{ours} against {reference}: {len(differences)} difference(s) beyond {tolerance}")
    return 1 if differences else 0

"""``geoadapt store ACTION``: base-policy stores. ``import SPEC.yaml --out DIR`` turns policies trained by other
tools (the spec's sources: :mod:`geoadapt.policies.sources`) into an ordinary store, each policy evaluated on its
own goal (:mod:`geoadapt.policies.importing`).

Any bad spec, missing, hostile or unconvertible file is one line naming the file and the problem, exit 2, and
nothing is written at ``--out``. Progress goes to stderr, a JSON summary to stdout (one line with ``--json``): each
policy's measured success rate and its import time in seconds (read, convert, evaluate), the figure to hold
against the budget of 10 s per policy.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from geoadapt.errors import UsageError

# The CLI imports every subcommand to build its parser: torch and the importers are imported inside run().


@dataclass(frozen=True)
class Action:
    help: str
    description: str
    arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


def _import_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", type=Path, metavar="SPEC", help="import spec (YAML): the task and one entry per policy "
                   "(name, goal, one source); its paths are relative to it (docs/bring_your_own.md)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="store directory to write (a new or empty directory, or a store, which is replaced)")
    p.add_argument("--unpickle", action="store_true",
                   help="allow reading a file the spec names that exists only as a pickle (see docs/bring_your_own.md):"
                   " this unpickles it, each reader rebuilding only the classes its format holds")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON line")


def _check_out(out: Path) -> None:
    if out.exists():
        if not out.is_dir():
            raise UsageError(f"--out {out}: exists and is not a directory")
        if any(out.iterdir()) and not (out / "manifest.json").is_file():
            raise UsageError(f"--out {out}: directory is not empty and is not a base-policy store")
    parent = out.resolve().parent
    while not parent.exists():
        parent = parent.parent
    if not os.access(parent, os.W_OK) or (out.exists() and not os.access(out, os.W_OK)):
        raise UsageError(f"--out {out}: not writable")


def _import(args: argparse.Namespace) -> int:
    from geoadapt.policies.importing import import_store  # heavy (torch): see the note at the imports

    _check_out(args.out)

    def progress(row: dict) -> None:
        print(f"store import {row['name']}: {row['source']} {row['file']}, success {row['eval/success_rate']:.3f} on "
              f"its goal, {row['import_s']:.2f}s", file=sys.stderr, flush=True)

    summary = import_store(args.spec, args.out, unpickle=args.unpickle, on_policy=progress)
    print(json.dumps(summary) if args.json else json.dumps(summary, indent=2))
    return 0


ACTIONS: dict[str, Action] = {
    "import": Action("turn policies trained by other tools into a store", "read the policies a spec names (the "
                     "formats of geoadapt.policies.sources), evaluate each on its own goal and write them as a "
                     "base-policy store", _import_args, _import),
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="store_command", required=True, metavar="ACTION", parser_class=type(p))
    for name, action in ACTIONS.items():
        a = sub.add_parser(name, help=action.help, description=action.description)
        action.arguments(a)
        a.set_defaults(_store_run=action.run)


def run(args: argparse.Namespace) -> int:
    return args._store_run(args)

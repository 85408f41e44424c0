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
import sys
from pathlib import Path

from geoadapt.commands._actions import Action, add_actions, run_action
from geoadapt.commands._args import check_store_out

# The CLI imports every subcommand to build its parser: torch and the importers are imported inside run().


def _import_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", type=Path, metavar="SPEC", help="import spec (YAML): the task and one entry per policy "
                   "(name, goal, one source); its paths are relative to it (docs/bring_your_own.md)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="store directory to write (a new or empty directory, or a store, which is replaced)")
    p.add_argument("--unpickle", action="store_true",
                   help="allow reading a file the spec names that exists only as a pickle (see docs/bring_your_own.md):"
                   " this unpickles it, each reader rebuilding only the classes its format holds")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON line")


def _import(args: argparse.Namespace) -> int:
    from geoadapt.policies.importing import import_store  # heavy (torch): see the note at the imports

    check_store_out(args.out)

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
    add_actions(p, ACTIONS, "store_command")


run = run_action

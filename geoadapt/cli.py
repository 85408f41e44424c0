"""The ``geoadapt`` command line.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and ``run(args) -> int``; this
file only wires them together and turns :class:`~geoadapt.errors.UsageError` into one line and exit 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys

from geoadapt.errors import UsageError
from geoadapt.exiting import freeze_at_exit

#: subcommand -> (module, one-line help). A new subcommand is one module plus one line here.
COMMANDS: dict[str, tuple[str, str]] = {
    "demos": ("geoadapt.commands.demos", "write expert demonstrations of a goal to an npz file"),
    "bench": ("geoadapt.commands.bench", "run a benchmark and print JSON"),
    "pretrain": ("geoadapt.commands.pretrain", "train one base policy per base goal with PPO and write a store"),
    "evaluate": ("geoadapt.commands.evaluate", "evaluate the base policies of a store on their goals (or one goal)"),
    "adapt": ("geoadapt.commands.adapt", "run one adaptation trial (bases, demos, fit, evaluation) and print JSON"),
    "rollout": ("geoadapt.commands.rollout", "evaluate (and render) a trained adapter: artifacts or an MLflow run"),
    "report": ("geoadapt.commands.report", "draw the paper's figures and a results table from a sweep in MLflow"),
    "sweep": ("geoadapt.commands.sweep", "run or resume a hyperparameter sweep (YAML spec, Ray Tune, MLflow)"),
}


#: What argparse takes for a negative number rather than an option: besides ``-3`` and ``-.5``, comma-separated
#: numbers whose first is negative (a goal ``-21.2,21.2``, ``-30,0``), so that ``--goal -21.2,21.2`` and
#: ``--goals 30,0 -30,0`` parse as values. No option of geoadapt starts with a dash and a digit.
NEGATIVE_NUMBERS = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?(,[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?)*$")


class _Parser(argparse.ArgumentParser):
    """argparse that reports errors on one line (no usage dump) with exit code 2, and takes negative goals
    (:data:`NEGATIVE_NUMBERS`) as values."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBERS

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="geoadapt", description="Adapt frozen base policies to a new goal from a few "
                     "demonstrations, and run tracked sweeps that say which method to trust.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=help_text.replace("%", "%%"), description=help_text)  # help is %-formatted
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    freeze_at_exit()
    try:
        return int(args._run(args) or 0)
    except UsageError as exc:
        print(f"geoadapt {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"geoadapt {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (`geoadapt sweep diff A B | head`): stop quietly
        _quiet_stdout()
        return 0


def _quiet_stdout() -> None:
    """Point stdout at /dev/null, so that Python's final flush of a closed pipe raises nothing more."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


if __name__ == "__main__":
    sys.exit(main())

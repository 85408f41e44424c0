"""The ``geoadapt`` command line.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and ``run(args) -> int``; this
file only wires them together and turns :class:`~geoadapt.errors.UsageError` into one line and exit 2.
"""

from __future__ import annotations

import argparse
import copy
import importlib
import os
import re
import sys

from geoadapt.errors import UsageError
from geoadapt.exiting import freeze_at_exit
from geoadapt.suggest import closest, did_you_mean, with_hint

#: subcommand -> (module, one-line help), in the order of a first day's work (``geoadapt --help`` lists them so):
#: a task's checks, bases, demonstrations, one trial and its policy, sweeps, their report and UI, then the
#: benchmarks. A new subcommand is one module plus one line here.
COMMANDS: dict[str, tuple[str, str]] = {
    "check-task": ("geoadapt.commands.check_task", "check a task's conventions (your own robot's, a Gymnasium env ID): "
                   "each ok, not declared or broken"),
    "pretrain": ("geoadapt.commands.pretrain", "train one base policy per base goal with PPO and write a store"),
    "store": ("geoadapt.commands.store", "import policies trained by other tools as a base-policy store"),
    "evaluate": ("geoadapt.commands.evaluate", "evaluate the base policies of a store on their goals (or one goal), "
                 "or one trained adapter (SOURCE)"),
    "demos": ("geoadapt.commands.demos", "write the scripted expert's demonstrations of a goal (an npz file or a "
              "Minari dataset)"),
    "adapt": ("geoadapt.commands.adapt", "run one adaptation trial (bases, demos, fit, evaluation) and print JSON"),
    "rollout": ("geoadapt.commands.rollout", "evaluate (and render) a trained adapter: artifacts, an MLflow run or "
                "models:/NAME@ALIAS"),
    "export": ("geoadapt.commands.export", "a trained adapter's executed policy as a file loaded without geoadapt"),
    "sweep": ("geoadapt.commands.sweep", "run or resume a hyperparameter sweep (YAML spec, Ray Tune, MLflow)"),
    "report": ("geoadapt.commands.report", "draw the paper's figures and a results table from a sweep in MLflow"),
    "ui": ("geoadapt.commands.ui", "serve the MLflow UI on a sweep's store (127.0.0.1) and print its runs table's URL"),
    "bench": ("geoadapt.commands.bench", "run a benchmark and print JSON"),
}


#: What argparse takes for a negative number rather than an option: besides ``-3`` and ``-.5``, comma-separated
#: numbers whose first is negative (a goal ``-21.2,21.2``, ``-30,0``), so that ``--goal -21.2,21.2`` and
#: ``--goals 30,0 -30,0`` parse as values. No option of geoadapt starts with a dash and a digit.
NEGATIVE_NUMBERS = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?(,[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?)*$")


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """``--help`` with each option's default, as :class:`argparse.ArgumentDefaultsHelpFormatter` shows it, where the
    default says something: not for a flag (a bool), an unset option (None), an empty list, a positional, or a help
    text that already names its default."""

    @staticmethod
    def _says_default(action: argparse.Action) -> bool:
        default = action.default
        return not (not action.option_strings or default is None or default is argparse.SUPPRESS
                    or isinstance(default, bool) or default in ([], ()) or "default" in (action.help or "").lower())

    def _format_action(self, action: argparse.Action) -> str:
        if not action.help and self._says_default(action):  # an option without help still shows its default
            action = copy.copy(action)
            action.help = "default: %(default)s"
        return super()._format_action(action)

    def _get_help_string(self, action: argparse.Action) -> str | None:
        return f"{action.help} (default: %(default)s)" if self._says_default(action) else action.help


class _Parser(argparse.ArgumentParser):
    """argparse that reports errors on one line (no usage dump) with exit code 2, offers the closest flag or choice
    to a mistyped one ("did you mean"), takes negative goals (:data:`NEGATIVE_NUMBERS`) as values, and shows
    defaults in ``--help`` (:class:`DefaultsHelpFormatter`, for every subcommand's parser too)."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", DefaultsHelpFormatter)
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBERS
        self._argv: list[str] = []

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[override]
        self._argv = list(sys.argv[1:] if args is None else args)
        namespace, extras = super().parse_known_args(args, namespace)
        if extras and self._subparsers is None:  # a subcommand's own parser: its flags are the ones to offer
            self.error(f"unrecognized arguments: {' '.join(extras)}")
        return namespace, extras

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {self._hinted(message)}\n")

    def _unknown_flags(self) -> list[str]:
        """The ``--flags`` of this parser's arguments that name none of its options (nor abbreviate one)."""
        known = [o for o in self._option_string_actions if o.startswith("--")]
        out = []
        for token in self._argv:
            if token == "--":
                break
            flag = token.split("=", 1)[0]
            if flag.startswith("--") and not any(o.startswith(flag) for o in known):
                out.append(flag)
        return out

    def _hinted(self, message: str) -> str:
        """``message`` with "did you mean" for a mistyped flag (also behind a required flag it left missing) or an
        invalid choice (a subcommand, a ``choices`` value)."""
        known = [o for o in self._option_string_actions if o.startswith("--")]
        if message.startswith(("unrecognized arguments", "the following arguments are required")):
            for flag in self._unknown_flags():
                match = closest(flag, known)
                if match is not None:
                    return f"unrecognized argument {flag}{did_you_mean(flag, known, quote=False)}"
            return message
        choice = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)$", message)
        if choice is not None:
            return message + did_you_mean(choice.group(1), re.findall(r"'([^']*)'", choice.group(2)))
        return message


class _Version(argparse.Action):
    """``--version``: geoadapt's version and, in a source tree, its commit (read only when asked)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None) -> None:
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        from geoadapt.version import code_version

        version = code_version()
        print(f"geoadapt {version.package}" + (f" ({version.label})" if version.commit else ""))
        parser.exit(0)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="geoadapt", description="Adapt frozen base policies to a new goal from a few "
                     "demonstrations, and run tracked sweeps that say which method to trust.")
    parser.add_argument("--version", action=_Version, help="print geoadapt's version (and its git commit) and exit")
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
        print(f"geoadapt {args.command}: error: {with_hint(str(exc))}", file=sys.stderr)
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

"""A command with actions (``geoadapt sweep run``, ``geoadapt store import``): each action one entry of the command's
registry, as :data:`geoadapt.cli.COMMANDS` registers commands."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Mapping
from dataclasses import dataclass


@dataclass(frozen=True)
class Action:
    """One action: its one-line help, its description, the function that adds its arguments, the one that runs it."""

    help: str
    description: str
    arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


def add_actions(p: argparse.ArgumentParser, actions: Mapping[str, Action], dest: str) -> None:
    """Every action of ``actions`` as a subparser of ``p`` (its choice in ``args.<dest>``); :func:`run_action` runs
    the chosen one."""
    sub = p.add_subparsers(dest=dest, required=True, metavar="ACTION", parser_class=type(p))
    for name, action in actions.items():
        a = sub.add_parser(name, help=action.help, description=action.description)
        action.arguments(a)
        a.set_defaults(_action_run=action.run)


def run_action(args: argparse.Namespace) -> int:
    """Run the action :func:`add_actions` parsed."""
    return args._action_run(args)

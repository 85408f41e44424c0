"""Argument types shared by subcommands: each names the argument in its error."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from geoadapt.errors import UsageError
from geoadapt.goals import Goal, parse_coords
from geoadapt.tasks import DEFAULT_TASK  # no torch: the tasks are light enough to import while parsing

#: The metavar of a goal flag: as many numbers as the task's goals have coordinates (its ``goal_dim``).
GOAL_METAVAR = "X,Y,..."


def goal_arg(text: str) -> Goal:
    """Numbers ``X,Y[,...]``, as many as the task's ``goal_dim``: the task checks their count and its workspace
    (:func:`task_goal`), once the command knows its task."""
    try:
        return parse_coords(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def setting(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` with the value as an int, a float, a bool (true/false) or else the text."""
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    key, raw = text.split("=", 1)
    value: object = raw
    if raw.lower() in ("true", "false"):
        value = raw.lower() == "true"
    else:
        for cast in (int, float):
            try:
                value = cast(raw)
                break
            except ValueError:
                continue
    return key.strip(), value


class TaskParam(argparse.Action):
    """``--env KEY=VALUE`` (repeatable, :func:`setting`): a task parameter, which is a number; anything else is one
    line naming the flag and the key (the task's model then checks the name and the range)."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        key, value = values
        if isinstance(value, bool) or not isinstance(value, int | float):
            shown = str(value).lower() if isinstance(value, bool) else value
            parser.error(f"{option_string} {key}: must be a number, got {shown!r}")
        setattr(namespace, self.dest, [*(getattr(namespace, self.dest, None) or []), (key, value)])


def add_task_argument(p: argparse.ArgumentParser, eval_env: bool = False) -> None:
    """``--task`` and ``--env KEY=VALUE`` (repeatable: the task's parameters), and ``--eval-env`` when asked."""
    p.add_argument("--task", default=DEFAULT_TASK, metavar="NAME",
                   help="task: a registered name (cargoal, sawyer_reach), module:Class or gym:ENV_ID (default "
                   "cargoal)")
    p.add_argument("--env", type=setting, action=TaskParam, default=[], metavar="KEY=VALUE",
                   help="a task parameter (repeatable), e.g. --env friction=0.3 --env steer_gain=-1")
    if eval_env:
        p.add_argument("--eval-env", type=setting, action=TaskParam, default=[], metavar="KEY=VALUE",
                       help="a task parameter of the evaluation alone, over --env (repeatable)")


def env_of(task, args: argparse.Namespace, flag: str = "env") -> dict:
    """The env keyword arguments of ``--env`` (or ``--eval-env`` over it), validated by the task: one line naming
    the flag and the parameter otherwise."""
    params = dict(args.env)
    if flag == "eval_env":
        params.update(dict(args.eval_env))
    try:
        return task.env_kwargs(params, label=f"--{flag.replace('_', '-')}")
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def task_of(args: argparse.Namespace):
    """The ``--task`` object; an unknown task, a bad dotted path or a missing extra is one line and exit 2."""
    from geoadapt.tasks import TaskError, get_task  # the tasks import their envs: only once a command runs

    try:
        return get_task(args.task)
    except TaskError as exc:
        raise UsageError(f"--task: {exc}") from None


def task_goal(task, goal: Goal, flag: str = "--goal") -> Goal:
    """``goal`` checked by ``task`` (its size and workspace), a :class:`UsageError` naming ``flag`` otherwise."""
    try:
        return task.check_goal(goal)
    except ValueError as exc:
        raise UsageError(f"{flag}: {exc}") from None


def set_argument(p: argparse.ArgumentParser) -> None:
    """``--set KEY=VALUE`` (repeatable): a value of the sweep spec changed on the command line
    (:mod:`geoadapt.sweep.spec.overrides`)."""
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="change one value of the spec (repeatable; a dotted key, a YAML value), e.g. --set "
                   "fixed.eval_episodes=20 --set name=qs20; checked as the file is, and recorded with the sweep")


def quiet_mlflow() -> None:
    """Keep MLflow's INFO lines and artifact progress bars off stderr, which is for the command's own messages; call
    it before MLflow is imported (it reads both at import and download time). A user's own setting wins."""
    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")


def model_name(text: str) -> str:
    """A registered model's name: printable, no slash (``models:/NAME/VERSION`` must parse), at most 256 chars."""
    name = text.strip()
    if not name or len(name) > 256 or "/" in name or not name.isprintable():
        raise argparse.ArgumentTypeError(f"expected a model name (printable, no '/', 1-256 characters), got {text!r}")
    return name


def alias_name(text: str) -> str:
    """A registered model's alias: letters, digits, ``_`` and ``-``, at most 255 characters; not ``latest`` nor
    ``v<digits>``, which MLflow keeps for itself."""
    name = text.strip()
    ok = 0 < len(name) <= 255 and all(c.isascii() and (c.isalnum() or c in "_-") for c in name)
    if not ok or name.lower() == "latest" or (name[:1].lower() == "v" and name[1:].isdigit()):
        raise argparse.ArgumentTypeError(f"expected an alias (letters, digits, _ and -; not latest or v<N>), got "
                                         f"{text!r}")
    return name


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {value}")
    return value


def unit_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {value}")
    return value


def noise_std(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a noise std >= 0, got {text!r}") from None
    if not (value >= 0.0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected a finite noise std >= 0, got {value}")
    return value


def check_store_out(out: Path) -> None:
    """``--out`` of a command that writes a base-policy store: a new directory, an empty one or a store (which it
    replaces), somewhere writable; else one line naming it."""
    if out.exists():
        if not out.is_dir():
            raise UsageError(f"--out {out}: exists and is not a directory")
        if any(out.iterdir()) and not (out / "manifest.json").is_file():  # policies.store.MANIFEST (torch: not here)
            raise UsageError(f"--out {out}: directory is not empty and is not a base-policy store")
    parent = out.resolve().parent
    while not parent.exists():
        parent = parent.parent
    if not os.access(parent, os.W_OK) or (out.exists() and not os.access(out, os.W_OK)):
        raise UsageError(f"--out {out}: not writable")


def writable_file(text: str) -> Path:
    """A file path whose directory exists and is writable (checked before any work starts)."""
    path = Path(text)
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a directory")
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"directory {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise argparse.ArgumentTypeError(f"directory {parent} is not writable")
    return path

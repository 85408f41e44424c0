"""``geoadapt check-task TASK``: a task's conventions, each ok, not declared, or the one it breaks and how.

One line per convention of :data:`geoadapt.tasks.CONVENTIONS`, in the order they are checked (up to the first one
broken; the rest are not checked), then a line saying what it comes to; ``--json`` prints one JSON object instead,
with the check's wall time (``time/wall_s``: what ``adapt`` and ``sweep run`` spend on it for a task of the user's).
Exit 0 when the task keeps every convention it declares, 1 when it breaks one (the check ran and found it, as a linter
does); a task that cannot be found or imported is a usage error: one line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import json
import time

from geoadapt.errors import UsageError

#: The exit code of a task that breaks a convention.
BROKEN = 1


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("task", metavar="TASK", help="a registered name (cargoal, sawyer_reach), module:Class, or "
                   "gym:ENV_ID (a Gymnasium env ID; geoadapt/CarGoal-v0 is the task cargoal)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def _summary(name: str, verdicts) -> str:
    broken = [v for v in verdicts if v.status == "broken"]
    if broken:
        return f"task {name} breaks its {broken[0].convention} convention"
    undeclared = [v.convention for v in verdicts if v.status == "not declared"]
    if undeclared:
        return (f"task {name} keeps the conventions it declares; not declared: {', '.join(undeclared)} (what needs "
                "them refuses in one line)")
    return f"task {name} keeps every convention"


def run(args: argparse.Namespace) -> int:
    from geoadapt.tasks import TaskError, check_conventions, get_task  # the tasks import their envs: only now

    try:
        task = get_task(args.task)
    except TaskError as exc:
        raise UsageError(f"TASK: {exc}") from None
    start = time.perf_counter()
    verdicts = check_conventions(task)
    wall = time.perf_counter() - start
    ok = all(v.status != "broken" for v in verdicts)
    if args.json:
        print(json.dumps({"task": task.name, "ok": ok, "conventions": [
            {"convention": v.convention, "status": v.status, "detail": v.detail} for v in verdicts],
            "time/wall_s": wall}))
    else:
        width = max(len(v.convention) for v in verdicts)
        for v in verdicts:
            detail = v.detail.removeprefix(f"task {task.name} ")  # each line is of this task
            print(f"{v.convention:<{width}}  {v.status}" + (f": {detail}" if detail else ""))
        print(_summary(task.name, verdicts))
    return 0 if ok else BROKEN

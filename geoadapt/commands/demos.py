"""``geoadapt demos``: write exactly N timesteps of scripted-expert experience to an npz file, or to any format a
demo source reads and writes (``--format``, :func:`geoadapt.demo_sources.writable`: a Minari dataset), so that
expert demos are shared in the same format as recordings."""

from __future__ import annotations

import argparse
import json

from geoadapt.commands._args import (
    GOAL_METAVAR,
    add_task_argument,
    env_of,
    goal_arg,
    noise_std,
    non_negative_int,
    positive_int,
    task_goal,
    task_of,
)
from geoadapt.demo_sources import DEFAULT_FORMAT, READERS, DemoSourceError, writable, writer
from geoadapt.demos import generate_demos
from geoadapt.errors import UsageError


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_task_argument(p)
    p.add_argument("--goal", type=goal_arg, required=True, metavar=GOAL_METAVAR,
                   help="goal: the task's goal_dim numbers (CarGoal: x,y in metres)")
    p.add_argument("--timesteps", type=positive_int, required=True, metavar="N", help="timesteps to record")
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="S", help="seed of the first episode")
    p.add_argument("--noise", type=noise_std, default=0.0, metavar="STD",
                   help="std of the demonstrator's DART action noise (default 0: the expert's own actions)")
    p.add_argument("--format", choices=writable(), default=DEFAULT_FORMAT,
                   help=f"the format to write, one a demo source reads (default {DEFAULT_FORMAT}: geoadapt's demo "
                        "file)")
    p.add_argument("--out", required=True, metavar="WHERE",
                   help="where to write: a file, or a dataset's id for a dataset format (" + "; ".join(
                       f"{s}: {READERS[s].description}" for s in writable()) + ")")


def run(args: argparse.Namespace) -> int:
    task = task_of(args)
    goal, env = task_goal(task, args.goal), env_of(task, args)
    out = args.out.removeprefix(f"{args.format}:")
    try:
        target = writer(args.format)
        target.check_writable(out)  # before any work
    except DemoSourceError as exc:
        raise UsageError(f"--out: {exc}") from None
    demos = generate_demos(goal, args.timesteps, args.seed, noise=args.noise, task=args.task, **env)
    written = target.write(demos, out, task, env)
    successes = int(demos.terminated.sum())
    print(json.dumps({"out": written, "format": args.format, "timesteps": len(demos), "episodes": demos.num_episodes,
                      "successful_episodes": successes, "goal": list(demos.goal), "seed": demos.seed,
                      "noise": demos.noise}))
    return 0

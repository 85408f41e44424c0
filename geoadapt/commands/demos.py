"""``geoadapt demos``: write exactly N timesteps of scripted-expert experience to an npz file."""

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
    writable_file,
)
from geoadapt.demos import generate_demos, save_demos


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_task_argument(p)
    p.add_argument("--goal", type=goal_arg, required=True, metavar=GOAL_METAVAR,
                   help="goal: the task's goal_dim numbers (CarGoal: x,y in metres)")
    p.add_argument("--timesteps", type=positive_int, required=True, metavar="N", help="timesteps to record")
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="S", help="seed of the first episode")
    p.add_argument("--noise", type=noise_std, default=0.0, metavar="STD",
                   help="std of the demonstrator's DART action noise (default 0: the expert's own actions)")
    p.add_argument("--out", type=writable_file, required=True, metavar="FILE", help="npz file to write")


def run(args: argparse.Namespace) -> int:
    task = task_of(args)
    goal, env = task_goal(task, args.goal), env_of(task, args)
    demos = generate_demos(goal, args.timesteps, args.seed, noise=args.noise, task=args.task, **env)
    save_demos(demos, args.out)
    successes = int(demos.terminated.sum())
    print(json.dumps({"out": str(args.out), "timesteps": len(demos), "episodes": demos.num_episodes,
                      "successful_episodes": successes, "goal": list(demos.goal), "seed": demos.seed,
                      "noise": demos.noise}))
    return 0

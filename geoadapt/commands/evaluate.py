"""``geoadapt evaluate``: success rate and mean return of each base policy in a store, or of one trained adapter.

Each policy drives deterministically on its own goal, or on ``--goal`` when given, through
:func:`geoadapt.evaluation.evaluate`. With ``--json`` the output is one object:
``{"policies": [{"name", "goal", "eval/success_rate", "eval/mean_return"}, ...]}`` (``goal`` is the goal
driven to).

``geoadapt evaluate SOURCE`` (an artifacts directory, an MLflow run id or ``models:/NAME@ALIAS``) evaluates that
adapter instead, on its trial's goal and task (``--goal`` and ``--env`` over them), and prints the object ``geoadapt
rollout SOURCE --json`` prints: the ``eval/*`` metrics with the source, class, task and goal.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from geoadapt.commands._adapter_source import SOURCE_HELP, add_tracking_uri, check_source, load_source, scores
from geoadapt.commands._args import (
    GOAL_METAVAR,
    add_task_argument,
    env_of,
    goal_arg,
    non_negative_int,
    positive_int,
    task_goal,
    task_of,
)

# The CLI imports every subcommand and bench module to build its parser, so torch (a ~2 s import) and the
# project modules that import it are imported inside the functions that use them, never at module level here.


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", nargs="?", default=None, metavar="SOURCE",
                   help=f"a trained adapter to evaluate instead of a store's bases: {SOURCE_HELP}")
    add_tracking_uri(p)
    p.add_argument("--base-policies", type=Path, default=None, metavar="DIR",
                   help="base-policy store directory (default: the shipped store)")
    p.add_argument("--episodes", type=positive_int, default=200, metavar="N", help="episodes per policy")
    add_task_argument(p)
    p.add_argument("--goal", type=goal_arg, default=None, metavar=GOAL_METAVAR,
                   help="drive every policy to this goal (the task's goal_dim numbers) instead of its own")
    p.add_argument("--seed", type=non_negative_int, default=10_000, metavar="S", help="seed of the first episode")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def run(args: argparse.Namespace) -> int:
    if args.source is not None:
        check_source(args.source, args.tracking_uri)  # before torch and MLflow: a missing one is said at once
    import torch  # heavy imports: see the note at the imports

    from geoadapt.evaluation import PolicyActor, evaluate
    from geoadapt.policies.store import load_store

    if args.source is not None:
        return _run_adapter(args)

    task = task_of(args)
    goal = task_goal(task, args.goal) if args.goal is not None else None
    env = env_of(task, args)
    torch.set_num_threads(1)
    rows = []
    for base in load_store(args.base_policies or task.store_path()):
        on = goal if goal is not None else base.goal
        scores = evaluate(PolicyActor(base.policy), on, episodes=args.episodes, seed=args.seed, task=task, **env)
        rows.append({"name": base.name, "goal": [float(v) for v in on],
                     "eval/success_rate": scores["eval/success_rate"],
                     "eval/mean_return": scores["eval/mean_return"]})
    if args.json:
        print(json.dumps({"policies": rows}))
    else:
        for r in rows:
            where = ", ".join(f"{v:g}" for v in r["goal"])
            print(f"{r['name']:<14} goal ({where})  success {r['eval/success_rate']:.3f}"
                  f"  mean return {r['eval/mean_return']:.3f}")
    return 0


def _run_adapter(args: argparse.Namespace) -> int:
    """``evaluate SOURCE``: the adapter on its own task (module docstring)."""
    import torch

    from geoadapt.errors import UsageError
    from geoadapt.tasks import DEFAULT_TASK

    if args.base_policies is not None:
        raise UsageError("--base-policies: not with SOURCE (an adapter is evaluated over the bases it was trained on)")
    torch.set_num_threads(1)
    loaded = load_source(args.source, args.tracking_uri)
    if args.task not in (DEFAULT_TASK, loaded.config.task):
        raise UsageError(f"--task {args.task}: {args.source} is an adapter of task {loaded.config.task}")
    doc, _, _ = scores(loaded, args.goal, args.env, args.episodes, args.seed)
    if args.json:
        print(json.dumps(doc))
    else:
        where = ", ".join(f"{v:g}" for v in doc["goal"])
        print(f"{doc['source']} ({doc['target_class']}) goal ({where})  success {doc['eval/success_rate']:.3f}"
              f"  mean return {doc['eval/mean_return']:.3f}")
    return 0

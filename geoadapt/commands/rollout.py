"""``geoadapt rollout``: evaluate (and on request render) a trained adapter, from an artifacts directory or an
MLflow run; ``--json`` prints the same ``eval/*`` metrics as ``adapt``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from geoadapt.commands._args import (
    GOAL_METAVAR,
    TaskParam,
    goal_arg,
    non_negative_int,
    positive_int,
    quiet_mlflow,
    setting,
    writable_file,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--artifacts", type=Path, metavar="DIR", help="a trial's artifacts directory")
    source.add_argument("--run-id", metavar="RUN", help="an MLflow run of a trial (its artifacts)")
    p.add_argument("--tracking-uri", default=None, metavar="URI", help="MLflow tracking URI of --run-id")
    p.add_argument("--goal", type=goal_arg, default=None, metavar=GOAL_METAVAR,
                   help="another goal than the trial's (its task's goal_dim numbers)")
    p.add_argument("--env", type=setting, action=TaskParam, default=[], metavar="KEY=VALUE",
                   help="a task parameter of this evaluation, over the trial's (repeatable)")
    p.add_argument("--episodes", type=positive_int, default=100, metavar="N")
    p.add_argument("--seed", type=non_negative_int, default=10_000, metavar="S", help="seed of the first episode")
    p.add_argument("--gif", type=writable_file, default=None, metavar="PATH", help="also render one episode")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def _check_source(args: argparse.Namespace) -> None:
    """Before torch and MLflow are imported (seconds): an ``--artifacts`` directory that is not there, and a
    ``--run-id`` whose local store is not there, are one line at once."""
    from geoadapt.errors import UsageError
    from geoadapt.sweep.tracking.stores import require_store, resolve_tracking_uri  # no MLflow

    if args.artifacts is not None and not args.artifacts.is_dir():
        raise UsageError(f"--artifacts {args.artifacts}: no such artifacts directory")
    if args.run_id is not None and not Path(args.run_id).is_dir():
        require_store(resolve_tracking_uri(args.tracking_uri), "--tracking-uri" if args.tracking_uri else
                      "tracking uri")


def run(args: argparse.Namespace) -> int:
    _check_source(args)
    quiet_mlflow()  # a --run-id download
    import numpy as np
    import torch
    from PIL import Image

    from geoadapt.errors import UsageError
    from geoadapt.files import atomic_open
    from geoadapt.loading import load_adapter
    from geoadapt.trial import render_episode

    torch.set_num_threads(1)
    loaded = load_adapter(args.artifacts if args.artifacts is not None else args.run_id, args.tracking_uri)
    task = loaded.config.task_spec
    try:
        env = task.env_kwargs(dict(args.env), label="--env")
        goal = task.check_goal(args.goal) if args.goal is not None else None
    except ValueError as exc:
        raise UsageError(str(exc) if str(exc).startswith("--env") else f"--goal: {exc}") from None
    scores = loaded.evaluate(episodes=args.episodes, goal=goal, seed=args.seed, **env)
    doc = {k: v for k, v in scores.items() if k.startswith("eval/")}
    doc.update({"source": loaded.source, "target_class": loaded.config.target_class, "task": loaded.config.task,
                "goal": list(goal if goal is not None else loaded.config.goal),
                "trial_success_rate": loaded.metrics.get("eval/success_rate")})
    if args.gif is not None:
        frames = render_episode(loaded.adapter, goal if goal is not None else loaded.config.goal, seed=args.seed,
                                task=loaded.config.task, **{**loaded.config.eval_kwargs, **env})
        if not frames:
            raise UsageError(f"--gif: task {task.name} does not render")
        images = [Image.fromarray(np.asarray(f)) for f in frames[::2]]
        with atomic_open(args.gif, "wb") as f:
            images[0].save(f, format="GIF", save_all=True, append_images=images[1:], duration=80, loop=0)
        doc["gif"] = str(args.gif)
    print(json.dumps(doc) if args.json else json.dumps(doc, indent=2))
    return 0

"""``geoadapt rollout SOURCE``: evaluate (and on request render) a trained adapter, from an artifacts directory, an
MLflow run or a registered model (``models:/NAME@ALIAS``); ``--json`` prints the same ``eval/*`` metrics as
``adapt``. ``--artifacts DIR`` and ``--run-id RUN`` name the first two as before."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from geoadapt.commands._adapter_source import SOURCE_HELP, add_tracking_uri, check_source, load_source, scores
from geoadapt.commands._args import (
    GOAL_METAVAR,
    TaskParam,
    goal_arg,
    non_negative_int,
    positive_int,
    setting,
    writable_file,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("source", nargs="?", default=None, metavar="SOURCE", help=SOURCE_HELP)
    source.add_argument("--artifacts", type=Path, metavar="DIR", help="a trial's artifacts directory")
    source.add_argument("--run-id", metavar="RUN", help="an MLflow run of a trial (its artifacts), or models:/...")
    add_tracking_uri(p)
    p.add_argument("--goal", type=goal_arg, default=None, metavar=GOAL_METAVAR,
                   help="another goal than the trial's (its task's goal_dim numbers)")
    p.add_argument("--env", type=setting, action=TaskParam, default=[], metavar="KEY=VALUE",
                   help="a task parameter of this evaluation, over the trial's (repeatable)")
    p.add_argument("--episodes", type=positive_int, default=100, metavar="N")
    p.add_argument("--seed", type=non_negative_int, default=10_000, metavar="S", help="seed of the first episode")
    p.add_argument("--gif", type=writable_file, default=None, metavar="PATH", help="also render one episode")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def run(args: argparse.Namespace) -> int:
    if args.artifacts is not None and not args.artifacts.is_dir():  # before torch and MLflow, as check_source
        from geoadapt.errors import UsageError

        raise UsageError(f"--artifacts {args.artifacts}: no such artifacts directory")
    given = str(next(s for s in (args.source, args.artifacts, args.run_id) if s is not None))
    check_source(given, args.tracking_uri)
    import numpy as np
    import torch
    from PIL import Image

    from geoadapt.errors import UsageError
    from geoadapt.files import atomic_open
    from geoadapt.trial import render_episode

    torch.set_num_threads(1)
    loaded = load_source(given, args.tracking_uri)
    task = loaded.config.task_spec
    doc, goal, env = scores(loaded, args.goal, args.env, args.episodes, args.seed)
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

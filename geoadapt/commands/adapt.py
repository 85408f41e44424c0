"""``geoadapt adapt``: one adaptation trial (bases -> demos -> fit -> evaluation), no Ray, no MLflow.

Prints one JSON object: the trial's metrics (``eval/...``, ``data/...``, ``train/...``, ``time/...``), its
info (``chosen_base``, ...) and the validated ``config``. NaN metrics (a diverged fit) are printed as null.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

import pydantic

from geoadapt.commands._args import (
    GOAL_METAVAR,
    add_task_argument,
    goal_arg,
    noise_std,
    non_negative_int,
    positive_int,
    setting,
    unit_float,
)
from geoadapt.errors import UsageError
from geoadapt.metrics import ConsoleWriter, MetricsSink


def add_arguments(p: argparse.ArgumentParser) -> None:
    # The names are checked against the registries when the config is built (an unknown one: exit 2 naming the
    # flag and the known names), so that building the parser imports no torch.
    p.add_argument("--target-class", required=True, metavar="NAME",
                   help="target policy class (geoadapt.adapters.ADAPTERS): obs_align, hard_switch, scratch, ...")
    p.add_argument("--optimiser", required=True, metavar="NAME",
                   help="optimiser (geoadapt.optim.OPTIMISERS): cem, sgd, bc, awr, ppo, ...")
    add_task_argument(p, eval_env=True)
    p.add_argument("--goal", type=goal_arg, default=None, metavar=GOAL_METAVAR,
                   help="target goal, the task's goal_dim numbers (default: the task's target; CarGoal's is 45 deg at "
                   "30 m)")
    p.add_argument("--demo-timesteps", type=non_negative_int, default=None, metavar="N",  # None: 2,000
                   help="expert demo timesteps (ignored by an optimiser that learns from no demos, e.g. ppo)")
    p.add_argument("--demo-episodes", type=positive_int, default=None, metavar="N",
                   help="expert demo episodes instead of --demo-timesteps (whole episodes: one or two demonstrations)")
    p.add_argument("--selection", choices=("states", "train", "held_out", "cross_val"), default="states",
                   help="model selection: by what the demo's states show against each base's own episodes "
                        "(default), lowest training loss, held-out demo episodes, or 4-fold cross-validation "
                        "over them (each choosing the base, and fit vs prior)")
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="S")
    p.add_argument("--demo-noise", type=noise_std, default=None, metavar="STD",
                   help="std of the demonstrator's DART action noise (default: 0.5 for switching classes, else 0)")
    p.add_argument("--epsilon", type=unit_float, default=None, metavar="E", help="hard_switch hysteresis in [0, 1]")
    p.add_argument("--alpha", type=unit_float, default=None, metavar="A",
                   help="switching-loss weight of the posterior term in [0, 1] (default 0.9)")
    p.add_argument("--prior", choices=("states", "rigid", "identity"), default=None,
                   help="obs_align's initialisation: the rigid motion the demo's states show (default), the one of "
                        "lowest imitation loss, or the identity")
    p.add_argument("--env-steps", type=non_negative_int, default=None, metavar="N", help="env-step budget (awr, ppo)")
    p.add_argument("--iterations", type=positive_int, default=None, metavar="N", help="optimiser iterations")
    p.add_argument("--eval-episodes", type=positive_int, default=100, metavar="N")
    p.add_argument("--optim", type=setting, action="append", default=[], metavar="KEY=VALUE",
                   help="an optimiser setting (repeatable), e.g. --optim population=256")
    p.add_argument("--base-policies", default=None, metavar="DIR", help="base-policy store (default: shipped)")
    p.add_argument("--artifacts", default=None, metavar="DIR", help="write adapter.npz, config.json, episode.gif")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--progress", action="store_true",
                   help="per-iteration metrics and an ETA on stderr (stdout stays one JSON object)")


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def build_config(args: argparse.Namespace):
    # imported here: the trial pulls in torch and the registries, which building the parser must not
    from geoadapt.optim import OPTIMISERS
    from geoadapt.trial import TrialConfig

    fields: dict[str, Any] = {
        "target_class": args.target_class, "optimiser": args.optimiser, "seed": args.seed,
        "demo_noise": args.demo_noise, "epsilon": args.epsilon, "alpha": args.alpha,
        "prior": args.prior, "env_steps": args.env_steps,
        "iterations": args.iterations, "eval_episodes": args.eval_episodes, "optim": dict(args.optim),
        "base_policies": args.base_policies, "task": args.task, "env": dict(args.env),
        "demo_episodes": args.demo_episodes, "selection": args.selection,
        "eval_env": dict(args.eval_env),
    }
    if args.goal is not None:
        fields["goal"] = args.goal
    if args.demo_timesteps is not None or args.demo_episodes is None:  # given, or the default size (2,000)
        requested = 2000 if args.demo_timesteps is None else args.demo_timesteps
        # the config records the demo timesteps the optimiser uses (none: 0)
        used = OPTIMISERS[args.optimiser].demo_timesteps_used(requested) if args.optimiser in OPTIMISERS else requested
        fields["demo_timesteps"] = used
    try:
        return TrialConfig(**fields)
    except pydantic.ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"]) or "config"
        msg = str(err["msg"]).removeprefix("Value error, ")
        if loc in ("env", "eval_env"):  # the task's message is labelled with the field: the flag replaces it
            msg = msg.removeprefix(f"{loc}: ")
        if loc in ("target_class", "optimiser", "task", "goal", "env", "eval_env"):
            loc = f"--{loc.replace('_', '-')}"
        raise UsageError(f"{loc}: {msg}" if loc != "config" else msg) from None


def _planned_iterations(config) -> int | None:
    """The steps ``run_trial`` reports, for the progress ETA: iterations x ensemble members when the trial fixes
    its iterations (None: unknown, the progress line shows the rate only)."""
    from geoadapt.adapters import ADAPTERS  # torch: kept out of the CLI's start-up like run_trial below
    from geoadapt.policies.store import load_store

    if config.iterations is None:
        return None
    n_bases = len(load_store(config.store)) if ADAPTERS[config.target_class].uses_bases else 0
    return config.iterations * len(ADAPTERS[config.target_class].members(n_bases))


def run(args: argparse.Namespace) -> int:
    # imported here, as in build_config: the command line's other commands need no torch
    import torch

    from geoadapt.trial import run_trial

    config = build_config(args)
    torch.set_num_threads(1)
    sink = MetricsSink([ConsoleWriter(total=_planned_iterations(config))]) if args.progress else None
    result = run_trial(config, report=sink, artifacts_dir=args.artifacts)
    doc = {**result.metrics, **result.info, "config": config.model_dump(mode="json")}
    print(json.dumps(_jsonable(doc)) if args.json else json.dumps(_jsonable(doc), indent=2))
    return 0

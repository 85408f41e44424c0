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

from geoadapt.commands._flags import add_field_flags, field_help
from geoadapt.errors import UsageError
from geoadapt.metrics import ConsoleWriter, MetricsSink
from geoadapt.trial_fields import TrialFields

#: The trial's fields that are flags of ``geoadapt adapt``, in the order of its help: each flag is generated from the
#: field's declaration (:mod:`geoadapt.trial_fields`: its type, default and docstring; :mod:`geoadapt.commands._flags`).
FLAG_FIELDS = ("target_class", "optimiser", "task", "env", "eval_env", "goal", "demo_timesteps", "demo_episodes",
               "clip_actions", "selection", "seed", "demo_noise", "epsilon", "alpha", "prior", "env_steps",
               "iterations", "eval_episodes", "optim", "base_policies")
#: The flags whose metavar says more than their type's.
METAVARS = {"seed": "S", "demo_noise": "STD", "epsilon": "E", "alpha": "A", "base_policies": "DIR"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    # The names are checked against the registries when the config is built (an unknown one: exit 2 naming the
    # flag and the known names), so that building the parser imports no torch. ``goal`` and ``demo_timesteps``
    # are None unless given: the task's target and the demo size the optimiser uses are filled in by build_config.
    add_field_flags(p, TrialFields, FLAG_FIELDS, metavars=METAVARS, unset=("goal", "demo_timesteps"))
    p.add_argument("--demos", dest="demo_source", default=None, metavar="SOURCE",
                   help=f"{field_help(TrialFields.model_fields['demo_source'])}; with neither --demo-timesteps nor "
                        "--demo-episodes, all of it")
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
        "eval_env": dict(args.eval_env), "demo_source": args.demo_source, "clip_actions": args.clip_actions,
    }
    if args.goal is not None:
        fields["goal"] = args.goal
    if args.demo_timesteps is not None or args.demo_episodes is None:  # given, or the default size (2,000)
        requested = 2000 if args.demo_timesteps is None else args.demo_timesteps
        if args.demo_source is not None and args.demo_timesteps is None:  # a recording, no size given: all of it
            requested = _recorded_timesteps(args)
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


def _recorded_timesteps(args: argparse.Namespace) -> int:
    """The timesteps of the whole recording ``--demos`` names (read and checked as the trial reads it)."""
    from geoadapt.demo_sources import load_demo_source
    from geoadapt.tasks import get_task

    try:
        task = get_task(args.task)
    except UsageError as exc:
        raise UsageError(f"--task: {exc}") from None
    return len(load_demo_source(args.demo_source, task, clip_actions=args.clip_actions))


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

    from geoadapt.tasks import check_users_task
    from geoadapt.trial import run_trial

    config = build_config(args)
    check_users_task(config.task_spec)  # a task of the user's that breaks a convention: one line, before any work
    torch.set_num_threads(1)
    sink = MetricsSink([ConsoleWriter(total=_planned_iterations(config))]) if args.progress else None
    result = run_trial(config, report=sink, artifacts_dir=args.artifacts)
    doc = {**result.metrics, **result.info, "config": config.model_dump(mode="json")}
    print(json.dumps(_jsonable(doc)) if args.json else json.dumps(_jsonable(doc), indent=2))
    return 0

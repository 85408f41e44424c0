"""``geoadapt bench NAME``: benchmarks as commands. Each prints one JSON object with ``--json``.

A benchmark is a module under ``geoadapt.bench`` exposing ``add_arguments(parser)`` and
``run(args) -> dict``; a new one is one module plus one line in :data:`BENCHES`.
"""

from __future__ import annotations

import argparse
import importlib
import json

BENCHES: dict[str, tuple[str, str]] = {
    "env": ("geoadapt.bench.env", "CarGoal env steps/s (single, gymnasium.make, vectorised) and the expert"),
    "sweep": ("geoadapt.bench.sweep", "sweep service overhead per trivial trial and a 12-trial real sweep; --spec: "
              "the driver's share of that sweep's wall time"),
    "cem": ("geoadapt.bench.cem", "CEM population loss: batched (functional_call + vmap) vs a Python loop"),
    "ppo-scratch": ("geoadapt.bench.ppo_scratch", "env steps PPO from scratch needs for 90% success on the target"),
    "ppo": ("geoadapt.bench.ppo", "our PPO vs Stable-Baselines3 PPO on CarGoal: env-steps/s and success"),
    "demo-cache": ("geoadapt.bench.demo_cache", "demo-building time a sweep's trials save through the artifact cache"),
    "trial": ("geoadapt.bench.trial", "where a trial's seconds go, by phase, for each expensive kind of a sweep's "
              "trials"),
    "tracking": ("geoadapt.bench.tracking", "MLflow store write rates per trial run: batched and one-by-one metrics, "
                 "runs, artifacts"),
    "kernels": ("geoadapt.bench.kernels", "geoadapt's tanh and Adam against torch's own; --trials: whole trials "
                "both ways"),
    "demo-source": ("geoadapt.bench.demo_source", "what reading a one-episode Minari recording adds to a trial, "
                    "against the same demos from the cache"),
    "scaling": ("geoadapt.bench.scaling", "trials per minute of one real sweep on a one-node and a two-node cluster"),
    "export": ("geoadapt.bench.export", "actions/s of exported policies (every format, one thread), batched and "
               "one row per call"),
    "actuator": ("geoadapt.bench.actuator", "action alignment under a changed actuator, member by member: identity, "
                 "prior, exact map and fits, their loss and success"),
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="bench", required=True, metavar="NAME", parser_class=type(p))
    for name, (module_name, help_text) in BENCHES.items():
        # argparse %-formats a help string ("90% success" would garble --help): escape it; a description is not
        b = sub.add_parser(name, help=help_text.replace("%", "%%"), description=help_text)
        b.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        importlib.import_module(module_name).add_arguments(b)
        b.set_defaults(_bench_module=module_name)


def run(args: argparse.Namespace) -> int:
    result = importlib.import_module(args._bench_module).run(args)
    if args.json:
        print(json.dumps(result))
    else:
        print(json.dumps(result, indent=2))
    return 0

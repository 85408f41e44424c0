"""``geoadapt bench trial``: where a trial's seconds go, by phase, for each expensive kind of trial of a sweep.

From a sweep spec (default: the paper's Fig. 1 sweep, ``sample_efficiency``) the planned trials are grouped by
``--by`` (default: the optimiser); of each group the trial of the largest data budget (demo timesteps, then env
steps) is run once in this process, as a trial actor runs it (one torch thread, the shipped bases, a fresh artifact
cache), under :mod:`cProfile`. For each it reports:

* ``wall_s``: the whole ``run_trial`` under the profiler, and ``phases``: the seconds inside the trial's parts
  (each with what it calls, and apart from one another): loading the bases, building the demos, the bases'
  reference episodes of the state evidence, the members' fits (``fit``, without the reference episodes and the
  evaluations during training, ``train_eval``, made inside it), the final evaluation and the artifacts; ``other``
  is the rest;
* ``by_package``: the same seconds by where the code runs (own time): ``physics`` (pymunk and the task's env code),
  ``torch``, ``numpy``, the rest of ``geoadapt`` and ``python`` (everything else);
* ``trials_of_kind``: how many of the sweep's trials share the group, so a phase's weight in the sweep can be read.

The profiler slows pure-Python code more than torch kernels: ratios between phases of one trial are what to compare,
and ``--no-profile`` gives the plain wall time alone.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

#: The phases of a trial: name -> (file suffix, function name) whose cumulative time is the phase.
PHASES: dict[str, tuple[str, str]] = {
    "bases": ("geoadapt/policies/store.py", "load_store"),
    "demos": ("geoadapt/trial/members.py", "trial_demos"),
    "reference": ("geoadapt/evidence.py", "reference_episodes"),
    "fit": ("geoadapt/trial/members.py", "_fit"),
    "train_eval": ("geoadapt/trial/run.py", "wrapped"),
    "evaluation": ("geoadapt/trial/run.py", "evaluate_best"),
    "artifacts": ("geoadapt/trial/artifacts.py", "write_artifacts"),
}

#: Where own time is counted: the first of these fragments that a function's file contains names its package; a
#: built-in (C) function has no file, and the fragment is looked for in its name (``<built-in method torch.tanh>``).
PACKAGES: tuple[tuple[str, str], ...] = (
    ("pymunk", "physics"), ("chipmunk", "physics"), ("geoadapt/envs/", "physics"), ("torch", "torch"),
    ("numpy", "numpy"), ("ndarray", "numpy"), ("geoadapt/", "geoadapt"),
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--spec", default="sample_efficiency", metavar="SPEC",
                   help="a sweep spec (path or shipped name) whose trials are profiled (default: sample_efficiency)")
    p.add_argument("--by", default="optimiser", metavar="FIELDS",
                   help="comma-separated trial fields that make a kind of trial (default: optimiser)")
    p.add_argument("--only", default=None, metavar="VALUES",
                   help="comma-separated kinds to run (values of --by, joined by '+' for several fields)")
    p.add_argument("--no-profile", action="store_true", help="time each trial without the profiler")


def _budget(params: dict[str, Any]) -> tuple[float, float]:
    return float(params.get("demo_timesteps") or 0), float(params.get("env_steps") or 0)


def kinds(planned: list[Any], by: list[str]) -> dict[str, tuple[Any, int]]:
    """Each kind's (trial of the largest data budget, the number of trials of that kind), in plan order."""
    groups: dict[str, list[Any]] = defaultdict(list)
    for entry in planned:
        groups["+".join(str(entry.params.get(f)) for f in by)].append(entry)
    return {kind: (max(entries, key=lambda e: _budget(e.params)), len(entries)) for kind, entries in groups.items()}


def _key(stats: pstats.Stats, phase: str) -> tuple | None:
    suffix, name = PHASES[phase]
    return next((k for k in stats.stats if k[2] == name and k[0].endswith(suffix)), None)  # type: ignore[attr-defined]


def _under(stats: pstats.Stats, key: tuple, ancestor: tuple) -> float:
    """The seconds of ``key``'s calls made (directly or not) from within ``ancestor``: the calls of ``key``'s direct
    callers that have ``ancestor`` above them (or are it)."""
    table = stats.stats  # type: ignore[attr-defined]

    def reaches(caller: tuple, seen: set) -> bool:
        if caller == ancestor:
            return True
        seen.add(caller)
        return any(reaches(up, seen) for up in table.get(caller, (0, 0, 0, 0, {}))[4] if up not in seen)

    return sum(call[3] for caller, call in table[key][4].items() if reaches(caller, set()))


def _phases(stats: pstats.Stats, wall_s: float) -> dict[str, float]:
    """Each phase's seconds, exclusive: the reference episodes and the evaluations during training that happen
    inside the members' fits are taken out of ``fit``."""
    keys = {phase: _key(stats, phase) for phase in PHASES}
    out = {phase: stats.stats[key][3] if key else 0.0 for phase, key in keys.items()}  # type: ignore[attr-defined]
    if keys["fit"] is not None:
        for nested in ("reference", "train_eval"):
            if keys[nested] is not None:
                out["fit"] -= _under(stats, keys[nested], keys["fit"])
    out["other"] = max(wall_s - sum(out.values()), 0.0)
    return out


def _by_package(stats: pstats.Stats) -> dict[str, float]:
    out: dict[str, float] = defaultdict(float)
    for (filename, _, func), (_, _, own, _, _) in stats.stats.items():  # type: ignore[attr-defined]
        where = func if filename == "~" else filename
        package = next((name for fragment, name in PACKAGES if fragment in where), "python")
        out[package] += own
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def profile_trial(config: dict[str, Any], profile: bool = True) -> dict[str, Any]:
    """Run one trial as a trial actor does (one torch thread, a fresh cache); its time by phase and package."""
    import torch

    from geoadapt.trial import run_trial

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with tempfile.TemporaryDirectory(prefix="geoadapt-bench-trial-") as cache:
            profiler = cProfile.Profile() if profile else None
            start = time.perf_counter()
            if profiler is not None:
                profiler.enable()
            result = run_trial(config, cache_dir=Path(cache), artifacts_dir=Path(cache) / "artifacts")
            if profiler is not None:
                profiler.disable()
            wall_s = time.perf_counter() - start
    finally:
        torch.set_num_threads(threads)
    out: dict[str, Any] = {"wall_s": wall_s,
                           "trial_metrics": {k: v for k, v in result.metrics.items()
                                             if k.startswith(("time/", "data/", "train/iterations", "eval/"))}}
    if profiler is not None:
        stats = pstats.Stats(profiler)
        out["phases"] = _phases(stats, wall_s)
        out["by_package"] = _by_package(stats)
    return out


def trial_kinds(spec: str, by_fields: str, only_kinds: str | None, only_option: str = "--only"
                ) -> dict[str, tuple[Any, int]]:
    """``spec``'s kinds of trial by the comma-separated ``by_fields`` (all, or the comma-separated ``only_kinds``, given
    as ``only_option``): each kind's (trial of the largest data budget, the number of its trials); a usage error
    names the bad option."""
    from geoadapt.errors import UsageError
    from geoadapt.suggest import did_you_mean
    from geoadapt.sweep.spec import load_spec

    loaded = load_spec(spec)
    planned = list(loaded.plan.trials or ())
    if not planned:
        raise UsageError(f"--spec {spec}: a model-based sweep has no trial list to profile")
    by = [f.strip() for f in by_fields.split(",") if f.strip()]
    unknown = [f for f in by if f not in planned[0].params]
    if not by or unknown:
        raise UsageError(f"--by: not a trial field: {', '.join(unknown) or repr(by_fields)}"
                         + (did_you_mean(unknown[0], planned[0].params) if unknown else ""))
    found = kinds(planned, by)
    only = [k.strip() for k in only_kinds.split(",")] if only_kinds else list(found)
    missing = [k for k in only if k not in found]
    if missing:
        raise UsageError(f"{only_option}: no trial of kind {', '.join(missing)} in {spec} (kinds: {', '.join(found)})")
    return {kind: found[kind] for kind in only}


def run(args: argparse.Namespace) -> dict:
    chosen = trial_kinds(args.spec, args.by, args.only)
    by = [f.strip() for f in args.by.split(",") if f.strip()]
    result: dict[str, Any] = {"spec": args.spec, "by": by, "torch_threads": 1, "kinds": {}}
    for kind, (entry, count) in chosen.items():
        result["kinds"][kind] = {"trial": entry.name, "trials_of_kind": count,
                                 **profile_trial(entry.config, profile=not args.no_profile)}
    return result

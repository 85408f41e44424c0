"""What reading a recording adds to a trial: a one-episode Minari dataset against the same demos from the cache.

The expert's demos of (goal, ``--episodes``, seed) are written as a Minari dataset (``geoadapt demos --format
minari``'s writer) in a fresh datasets root, so that both kinds of trial learn from the very same timesteps and fit
the very same way: the one phase that differs is how the trial gets its demos (``trial_demos``). That phase is
timed in a fresh interpreter that has already imported the trial (``geoadapt.trial``, as ``geoadapt adapt`` has
when it reads its demos), ``--repeat`` times each, interleaved so that both see the same load:

* ``demos_s.recording``: ``--demos minari:ID`` (Minari's import, the read and the checks: what a trial pays);
* ``demos_s.expert_cache``: the expert's demos, a warm cache entry (what a trial pays without a recording);
* ``added_s``: the difference of their medians.

``--trials N`` also runs N whole ``geoadapt adapt`` trials of each kind (``time/wall_s``; on a loaded machine their
spread is larger than the difference). The machine's load average is recorded before and after (``loadavg``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

DEMOS_PHASE = """
import json, sys, time
from geoadapt.trial import TrialConfig  # what a trial has imported before it reads its demos
from geoadapt.trial.members import trial_demos
config = TrialConfig.model_validate(json.loads(sys.argv[1]))
start = time.perf_counter()
demos = trial_demos(config)
print(time.perf_counter() - start, len(demos))
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--episodes", type=int, default=1, metavar="N", help="episodes in the recording (default 1)")
    p.add_argument("--repeat", type=int, default=5, metavar="N", help="timings of each kind (median)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the demos and the trials")
    p.add_argument("--trials", type=int, default=0, metavar="N", help="also time N whole trials of each kind")
    p.add_argument("--eval-episodes", type=int, default=20, metavar="N", help="evaluation episodes per trial")


def _adapt(args: argparse.Namespace, env: dict[str, str], extra: list[str]) -> float:
    cmd = [sys.executable, "-m", "geoadapt.cli", "adapt", "--target-class", "obs_align", "--optimiser", "cem",
           "--demo-episodes", str(args.episodes), "--seed", str(args.seed), "--eval-episodes",
           str(args.eval_episodes), "--json", *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900, check=True)
    return float(json.loads(proc.stdout)["time/wall_s"])


def _median(values: list[float]) -> float:
    return round(statistics.median(values), 4)


def _phase(config: dict[str, Any], env: dict[str, str]) -> float:
    out = subprocess.run([sys.executable, "-c", DEMOS_PHASE, json.dumps(config)], capture_output=True, text=True,
                         env=env, timeout=300, check=True).stdout.split()
    return float(out[0])


def run(args: argparse.Namespace) -> dict[str, Any]:
    from geoadapt.demo_sources import writer
    from geoadapt.demo_sources.minari_datasets import datasets_root
    from geoadapt.demos import generate_demos
    from geoadapt.tasks import get_task

    task = get_task("cargoal")
    before = os.getloadavg()
    with tempfile.TemporaryDirectory() as root:
        env = {**os.environ, "MINARI_DATASETS_PATH": str(Path(root) / "minari"),
               "GEOADAPT_CACHE_DIR": str(Path(root) / "cache")}
        demos = generate_demos(task.target_goal, None, args.seed, episodes=args.episodes)
        with datasets_root(Path(env["MINARI_DATASETS_PATH"])):
            source = writer("minari").write(demos, "bench/recording-v0", task, {})
        expert = {"target_class": "obs_align", "optimiser": "cem", "demo_episodes": args.episodes, "seed": args.seed,
                  "goal": list(task.target_goal)}
        recording = {**expert, "demo_source": source}
        _phase(expert, env)  # the expert's demos into the cache: the timings below read them warm
        phases: dict[str, list[float]] = {"recording": [], "expert_cache": []}
        for _ in range(max(1, args.repeat)):
            phases["recording"].append(_phase(recording, env))
            phases["expert_cache"].append(_phase(expert, env))
        trials: dict[str, list[float]] = {"recording": [], "expert_cache": []}
        goal = ",".join(repr(v) for v in task.target_goal)
        for _ in range(args.trials):
            trials["recording"].append(_adapt(args, env, ["--demos", source, "--goal", goal]))
            trials["expert_cache"].append(_adapt(args, env, ["--goal", goal]))
    out = {"source": source, "episodes": args.episodes, "timesteps": len(demos), "repeat": args.repeat,
           "demos_s": {k: _median(v) for k, v in phases.items()},
           "demos_all_s": {k: [round(x, 4) for x in v] for k, v in phases.items()},
           "added_s": round(statistics.median(phases["recording"]) - statistics.median(phases["expert_cache"]), 4)}
    if args.trials:
        out["trial_wall_s"] = {k: _median(v) for k, v in trials.items()}
        out["trial_wall_all_s"] = {k: [round(x, 3) for x in v] for k, v in trials.items()}
    out["loadavg"] = {"before": [round(v, 2) for v in before], "after": [round(v, 2) for v in os.getloadavg()]}
    return out

"""What reading a recording adds to a trial: a one-episode Minari dataset against the same demos from the cache.

The expert's demos of (goal, ``--episodes``, seed) are written as a Minari dataset (``geoadapt demos --format
minari``'s writer) in a fresh datasets root, so that both trials learn from the very same timesteps and fit the
very same way. Then, ``--repeat`` times each, interleaved so that both see the same load:

* ``load_cold_s``: ``load_demo_source("minari:ID")`` in a fresh interpreter that has already imported the trial
  (``geoadapt.trial``, as ``geoadapt adapt`` has when it reads the demos): Minari's import, the read and the
  checks, what a trial pays once;
* ``trial_wall_s``: ``geoadapt adapt ... --json``'s ``time/wall_s`` with ``--demos minari:ID`` and with the
  expert's demos (a warm cache entry), and the difference of their medians, ``added_s``.

The machine's load average is recorded before and after (``loadavg``).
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

COLD_LOAD = """
import sys, time
import geoadapt.trial  # what a trial has imported before it reads its demos
start = time.perf_counter()
from geoadapt.demo_sources import load_demo_source
demos = load_demo_source(sys.argv[1], "cargoal")
print(time.perf_counter() - start, len(demos))
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--episodes", type=int, default=1, metavar="N", help="episodes in the recording (default 1)")
    p.add_argument("--repeat", type=int, default=3, metavar="N", help="timings of each kind (median)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the demos and the trials")
    p.add_argument("--eval-episodes", type=int, default=20, metavar="N", help="evaluation episodes per trial")


def _adapt(args: argparse.Namespace, env: dict[str, str], extra: list[str]) -> float:
    cmd = [sys.executable, "-m", "geoadapt.cli", "adapt", "--target-class", "obs_align", "--optimiser", "cem",
           "--demo-episodes", str(args.episodes), "--seed", str(args.seed), "--eval-episodes",
           str(args.eval_episodes), "--json", *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900, check=True)
    return float(json.loads(proc.stdout)["time/wall_s"])


def _median(values: list[float]) -> float:
    return round(statistics.median(values), 4)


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
        goal = ",".join(repr(v) for v in task.target_goal)
        _adapt(args, env, ["--goal", goal])  # the expert's demos into the cache: the trials below read them warm
        cold, recorded, expert = [], [], []
        for _ in range(max(1, args.repeat)):
            out = subprocess.run([sys.executable, "-c", COLD_LOAD, source], capture_output=True, text=True, env=env,
                                 timeout=300, check=True).stdout.split()
            cold.append(float(out[0]))
            recorded.append(_adapt(args, env, ["--demos", source, "--goal", goal]))
            expert.append(_adapt(args, env, ["--goal", goal]))
    return {"source": source, "episodes": args.episodes, "timesteps": len(demos), "repeat": args.repeat,
            "load_cold_s": _median(cold), "load_cold_all_s": [round(v, 4) for v in cold],
            "trial_wall_s": {"recording": _median(recorded), "expert_cache": _median(expert)},
            "trial_wall_all_s": {"recording": [round(v, 3) for v in recorded],
                                 "expert_cache": [round(v, 3) for v in expert]},
            "added_s": round(statistics.median(recorded) - statistics.median(expert), 4),
            "loadavg": {"before": [round(v, 2) for v in before], "after": [round(v, 2) for v in os.getloadavg()]}}

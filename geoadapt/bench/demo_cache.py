"""Demo-building time a sweep's trials save through the artifact cache (:mod:`geoadapt.cache`).

For each demo set a spec's trials use (goal, demo_timesteps, seed), times building it (``generate_demos`` and
writing the cache entry, into a fresh cache) and a warm, verified read of it (``cached_demos`` on the built
entry), ``--repeat`` times each (median). With the spec's trial count per demo set it gives the time a sweep
spends building demos without the cache (every trial builds its own), with a cold cache (each set built once)
and with a warm one (a later sweep: reads only).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--spec", default="sweeps/quickstart.yaml", metavar="SPEC", help="sweep spec (grid or random)")
    p.add_argument("--repeat", type=int, default=3, metavar="N", help="timings per demo set (median)")


def run(args: argparse.Namespace) -> dict[str, Any]:
    # imported here: the command line imports every bench module to build its parser, which must stay light
    import torch

    from geoadapt.cache import ArtifactCache, cached_demos
    from geoadapt.sweep.spec import load_spec, plan_trials
    from geoadapt.trial import TrialConfig

    torch.set_num_threads(1)
    spec = load_spec(args.spec).spec
    sets: Counter = Counter()
    for t in plan_trials(spec).trials:
        cfg = TrialConfig.model_validate(t.config)
        if cfg.demo_steps > 0:  # the trials whose optimiser learns from demos
            sets[(cfg.goal, cfg.demo_steps, cfg.seed)] += 1
    rows = []
    for (goal, steps, seed), trials in sorted(sets.items()):
        builds, reads = [], []
        for _ in range(max(1, args.repeat)):
            with tempfile.TemporaryDirectory() as root:
                cache = ArtifactCache(Path(root))
                start = time.perf_counter()
                cached_demos(goal, steps, seed, cache=cache)
                builds.append(time.perf_counter() - start)
                start = time.perf_counter()
                cached_demos(goal, steps, seed, cache=ArtifactCache(Path(root)))
                reads.append(time.perf_counter() - start)
        rows.append({"goal": list(goal), "demo_timesteps": steps, "seed": seed, "trials": trials,
                     "build_s": round(statistics.median(builds), 4), "warm_read_s": round(statistics.median(reads), 4)})
    no_cache = sum(r["trials"] * r["build_s"] for r in rows)
    cold = sum(r["build_s"] + (r["trials"] - 1) * r["warm_read_s"] for r in rows)
    warm = sum(r["trials"] * r["warm_read_s"] for r in rows)
    return {"spec": args.spec, "demo_sets": rows, "trials_with_demos": sum(r["trials"] for r in rows),
            "demo_s_without_cache": round(no_cache, 3), "demo_s_cold_cache": round(cold, 3),
            "demo_s_warm_cache": round(warm, 3), "saved_s_cold": round(no_cache - cold, 3),
            "saved_s_warm": round(no_cache - warm, 3)}

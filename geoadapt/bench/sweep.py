"""``geoadapt bench sweep``: the sweep service's own cost, on an in-process 2-CPU Ray and a sqlite MLflow store.

* ``trivial``: 16 trials that do no work (``trial_fn: noop``) through the whole service (Tune, actors, the
  tracking callback writing every trial to MLflow). ``per_trial_s`` = sweep wall time / trials (the bar:
  <= 1.5 s); ``per_trial_slot_s`` = wall time x concurrent trials / trials (the latency one slot pays).
  ``--trials 16 256 2048`` runs one such sweep per count (``trivial`` is the first, ``trivial_by_trials`` all of
  them, and ``growth`` the largest count's per-trial cost over the one before it: the driver's bookkeeping per
  trial should not grow with the sweep).
* ``real``: 12 real trials (obs_align and hard_switch with epsilon 0 and 0.2, cem and sgd, 2 demo sizes, the
  shipped bases): wall time, the summed time inside ``run_trial`` (``trial_work_s``), and the fraction of the
  slots' time (wall x concurrency) spent outside trial work, with and without the start-up (``startup_s``: from
  the sweep's start to its first trial's, i.e. actors, the store load, worker processes).

Ray start-up and the creation of the MLflow database are reported apart (``ray_init_s``, ``tracking_init_s``).

``--spec PATH`` runs that spec instead (e.g. ``sweeps/quickstart.yaml``; ``--tracking-uri`` and ``--storage`` say
where, a fresh temporary directory by default) and reports the driver's share of its wall time:
``driver_share`` = the time Tune's event loop spent inside the tracking callback's hooks (it waits for them; the
callback's own record, ``driver_time.json``) / the sweep's wall time (the bar: <= 0.05); ``driver_cpu_share`` =
the driver process's CPU time over the sweep (every thread of it: Tune, the callback, the MLflow sender) / wall
time; ``slow_warnings``: how many times Tune warned that an operation "may be a performance bottleneck".
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
import time
from pathlib import Path

from geoadapt.commands._args import positive_int


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trials", "--trivial-trials", dest="trivial_trials", type=positive_int, nargs="+", default=[16],
                   metavar="N", help="trials of the overhead sweep; several counts run one sweep each")
    p.add_argument("--demos", default="500,2000", help="the real sweep's two demo sizes")
    p.add_argument("--eval-episodes", type=positive_int, default=20, help="evaluation episodes per real trial")
    p.add_argument("--skip-real", action="store_true", help="only the trivial-trial overhead")
    p.add_argument("--base-policies", default=None, metavar="DIR", help="base-policy store (default: shipped)")
    p.add_argument("--spec", default=None, metavar="PATH",
                   help="run this sweep spec alone and report the driver's share of its wall time")
    p.add_argument("--tracking-uri", default=None, help="with --spec: the MLflow store (default: a fresh sqlite)")
    p.add_argument("--storage", default=None, metavar="DIR", help="with --spec: where the sweep directory goes")


def _trivial_spec(n: int, name: str = "bench-trivial") -> str:
    seeds = ", ".join(str(i) for i in range(n))
    return (f"name: {name}\ntrial_fn: noop\nfixed: {{target_class: obs_align, optimiser: cem, iterations: 1}}\n"
            f"space:\n  seed: {{grid: [{seeds}]}}\nmax_concurrent_trials: 2\ntracking: {{experiment: bench-trivial}}\n")


def _real_spec(demos: list[int], episodes: int, store: str | None) -> str:
    store_line = f"base_policies: {store}\n" if store else ""
    return (f"name: bench-real\n{store_line}fixed: {{eval_episodes: {episodes}}}\nspace:\n"
            "  target_class: {grid: [obs_align, hard_switch]}\n  optimiser: {grid: [cem, sgd]}\n"
            f"  demo_timesteps: {{grid: [{demos[0]}, {demos[1]}]}}\n"
            "  epsilon: {grid: [0.0, 0.2], when: {target_class: hard_switch}}\n"
            "max_concurrent_trials: 2\ntracking: {experiment: bench-real}\n")


def _trial_work(sweep_dir: Path) -> list[float]:
    done = (sweep_dir / "done").glob("*.json")
    return [json.loads(p.read_text())["metrics"].get("time/trial_fn_s", 0.0) for p in done]


def _startup_s(uri: str, parent_id: str) -> float:
    """From the sweep's start (its parent run) to its first trial's start: actors, store load, worker processes."""
    from geoadapt.mlflow.runs import MlflowClient

    client = MlflowClient(uri)
    parent = client.get_run(parent_id)
    children = client.search_runs([parent.info.experiment_id], f"tags.`mlflow.parentRunId` = '{parent_id}'")
    return (min(c.info.start_time for c in children) - parent.info.start_time) / 1000.0


def _trivial(n: int, name: str, uri: str, root: Path) -> dict:
    from geoadapt.sweep import parse_spec
    from geoadapt.sweep.run import run_sweep

    out = run_sweep(parse_spec(_trivial_spec(n, name)), tracking_uri=uri, storage=root, progress=False)
    return {"trials": n, "finished": out.finished, "wall_s": out.wall_s, "per_trial_s": out.wall_s / n,
            "per_trial_slot_s": out.wall_s * 2 / n, "bar_per_trial_s": 1.5, "meets_bar": out.wall_s / n <= 1.5}


class _SlowWarnings(logging.Handler):
    """Counts Tune's "... may be a performance bottleneck" warnings."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.count = 0

    def emit(self, record: logging.LogRecord) -> None:
        if "performance bottleneck" in record.getMessage():
            self.count += 1


def driver_share(path: str, tracking_uri: str | None, storage: str | None) -> dict:
    """Run the spec at ``path`` and measure its driver (module docstring)."""
    from geoadapt.sweep.run import run_sweep
    from geoadapt.sweep.spec import load_spec
    from geoadapt.sweep.tracking.callback import DRIVER_TIME_FILE

    loaded = load_spec(path)
    root = Path(storage) if storage else Path(tempfile.mkdtemp(prefix="geoadapt-bench-sweep-"))
    uri = tracking_uri or f"sqlite:///{root / 'mlflow.db'}"
    counter = _SlowWarnings()
    logger = logging.getLogger("ray.tune")
    logger.addHandler(counter)
    cpu = time.process_time()
    try:
        out = run_sweep(loaded, tracking_uri=uri, storage=root, progress=False)
    finally:
        logger.removeHandler(counter)
    cpu = time.process_time() - cpu
    drivers = json.loads((out.sweep_dir / DRIVER_TIME_FILE).read_text())
    hooks_s = drivers[-1]["hooks_s"]
    work = _trial_work(out.sweep_dir)
    return {"spec": str(path), "tracking_uri": uri, "sweep_dir": str(out.sweep_dir), "trials": out.total,
            "finished": out.finished, "failed": out.failed, "wall_s": out.wall_s, "trial_work_s": sum(work),
            "hooks_s": hooks_s, "driver_share": hooks_s / out.wall_s, "bar_driver_share": 0.05,
            "meets_bar": hooks_s / out.wall_s <= 0.05, "driver_cpu_s": cpu, "driver_cpu_share": cpu / out.wall_s,
            "slow_warnings": counter.count, "hooks": drivers[-1]["hooks"], **drivers[-1].get("sender", {})}


def run(args: argparse.Namespace) -> dict:
    from geoadapt.errors import UsageError
    from geoadapt.sweep.run.runner import init_ray, run_sweep
    from geoadapt.sweep.spec import parse_spec

    if args.spec is not None:
        return driver_share(args.spec, args.tracking_uri, args.storage)
    demos = [int(x) for x in args.demos.split(",")]
    if len(demos) != 2 or min(demos) <= 0:
        raise UsageError(f"--demos: expected two positive sizes A,B, got {args.demos!r}")
    root = Path(tempfile.mkdtemp(prefix="geoadapt-bench-sweep-"))
    uri = f"sqlite:///{root / 'mlflow.db'}"
    start = time.perf_counter()
    from geoadapt.sweep.tracking.mlflow_runs import SweepTracker

    SweepTracker(root / "warm", uri, "bench-warmup")._experiment_id()  # creates the database
    tracking_init_s = time.perf_counter() - start
    start = time.perf_counter()
    init_ray(None)
    ray_init_s = time.perf_counter() - start
    result: dict = {"cpus": 2, "max_concurrent_trials": 2, "ray_init_s": ray_init_s,
                    "tracking_init_s": tracking_init_s, "tracking_uri": uri}
    try:
        counts = args.trivial_trials
        runs = [_trivial(n, "bench-trivial" if i == 0 else f"bench-trivial-{n}-{i}", uri, root)
                for i, n in enumerate(counts)]
        result["trivial"] = runs[0]
        if len(runs) > 1:
            result["trivial_by_trials"] = runs
            result["growth"] = runs[-1]["per_trial_s"] / runs[-2]["per_trial_s"]
        if not args.skip_real:
            spec = parse_spec(_real_spec(demos, args.eval_episodes, args.base_policies))
            out = run_sweep(spec, tracking_uri=uri, storage=root, progress=False)
            work = _trial_work(out.sweep_dir)
            startup = _startup_s(uri, out.parent_run_id)
            result["real"] = {"trials": out.total, "finished": out.finished, "failed": out.failed,
                              "wall_s": out.wall_s, "trial_work_s": sum(work), "startup_s": startup,
                              "fraction_outside_trial_work": 1.0 - sum(work) / (out.wall_s * 2),
                              "fraction_outside_after_startup": 1.0 - sum(work) / ((out.wall_s - startup) * 2),
                              "best": out.best}
    finally:
        import ray

        ray.shutdown()
    return result

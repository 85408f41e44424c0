"""Running and resuming a sweep: Ray (in-process or a cluster), the shared actors, the Tuner, the outcome.

With no address and no ``RAY_ADDRESS`` the sweep starts an in-process Ray bound to 127.0.0.1 with 2 CPUs;
otherwise it joins the cluster. A sweep's directory is ``<storage>/<name>`` (storage: the spec's ``storage``,
default ``./sweep_runs``); it holds ``tune/`` (Tune's experiment state, trial directories and checkpoints),
``sweep.json`` (the spec text, tracking URI, metric and its reductions, artifact cache, code and package
versions), ``mlflow_runs.json`` (the trial -> run map) and ``done/``
(finished trials' final metrics).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from geoadapt.errors import UsageError
from geoadapt.sweep.spec import OPTUNA_ALGORITHMS, LoadedSpec, SweepSpec, parse_spec
from geoadapt.sweep.trainable import DONE_DIR, FaultPlan, SweepContext
from geoadapt.tracking import SweepTracker, resolve_tracking_uri

DEFAULT_ROOT = "sweep_runs"
SWEEP_FILE = "sweep.json"
#: Tune's experiment directory inside the sweep's: Tune syncs its own staged copy over it at the end of a run, so
#: the sweep's files (run map, done records) live beside it, never inside.
TUNE_DIR = "tune"
LOCAL_CPUS = 2


@dataclass
class SweepOutcome:
    sweep_dir: Path
    tracking_uri: str
    parent_run_id: str | None
    total: int
    finished: int
    failed: int
    stopped: int  # finished early by the scheduler (ASHA), counted in finished
    interrupted: bool
    best: dict[str, Any] | None
    wall_s: float
    runs: dict[str, str] = field(default_factory=dict)  # trial key -> MLflow run id

    def as_dict(self) -> dict[str, Any]:
        return {"sweep_dir": str(self.sweep_dir), "tracking_uri": self.tracking_uri,
                "parent_run_id": self.parent_run_id, "trials": self.total, "finished": self.finished,
                "failed": self.failed, "stopped_early": self.stopped, "interrupted": self.interrupted,
                "best": self.best, "wall_s": round(self.wall_s, 3)}


def sweep_dir_for(spec: SweepSpec, storage: str | Path | None = None) -> Path:
    return (Path(storage or spec.storage or DEFAULT_ROOT) / spec.name).resolve()


def init_ray(address: str | None = None, tracking_uri: str | None = None) -> bool:
    """Join ``address`` / ``RAY_ADDRESS``, or start an in-process Ray on 127.0.0.1; True if this call started it.
    ``tracking_uri`` becomes ``MLFLOW_TRACKING_URI`` of every process the sweep runs, on every node."""
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # bind loopback only (before any ray.init)
    import ray

    from geoadapt.sweep.actors import NAMESPACE

    if ray.is_initialized():
        return False
    address = address or os.environ.get("RAY_ADDRESS")
    common = {"namespace": NAMESPACE, "log_to_driver": False, "logging_level": "WARNING"}
    if tracking_uri:  # workers on other nodes do not share the driver's environment
        common["runtime_env"] = {"env_vars": {"MLFLOW_TRACKING_URI": tracking_uri}}
    if address:
        ray.init(address=address, **common)
    else:
        ray.init(num_cpus=LOCAL_CPUS, include_dashboard=False, _node_ip_address="127.0.0.1", **common)
    return True


def _tune_env() -> None:
    # trials report per-iteration metrics without the sweep's final metric (it exists only at the end)
    os.environ.setdefault("TUNE_DISABLE_STRICT_METRIC_CHECKING", "1")
    # snapshot the experiment state often: a SIGKILLed driver then loses at most ~1 s of bookkeeping
    os.environ.setdefault("TUNE_GLOBAL_CHECKPOINT_S", "1")
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # with verbose=0: no Tune tables (the callback shows progress)
    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")
    os.environ.setdefault("MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT", "true")  # stdout is the command's JSON
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "3")
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "30")


def cache_dir_for(sweep_dir: Path) -> str:
    """The artifact cache the sweep's trials share: ``GEOADAPT_CACHE_DIR`` if the driver has it, else ``cache/``
    beside the sweep directories (the storage root), so that later sweeps under the same root reuse it."""
    from geoadapt.cache import CACHE_ENV

    return os.environ.get(CACHE_ENV) or str(sweep_dir.parent / "cache")


def _context(spec: SweepSpec, sweep_dir: Path, faults: tuple[FaultPlan, ...], cache_dir: str | None = None
             ) -> SweepContext:
    from geoadapt.sweep.actors import rollout_names

    es = spec.early_stopping
    return SweepContext(sweep_dir=str(sweep_dir), store=spec.base_policies,
                        rollout_workers=rollout_names(spec.name, spec.rollout_workers),
                        repeats_in_trial=spec.seeds_per_trial, trial_fn=spec.trial_fn, faults=tuple(faults),
                        metric=spec.metric, mode=spec.mode, aggregate=spec.aggregate,
                        metric_reduction=spec.metric_reduction,
                        step_metric=(es.metric or spec.metric) if es is not None else None,
                        step_mode=(es.mode or spec.mode) if es is not None else spec.mode,
                        seed_runs=spec.seeds is not None and spec.seeds.per_trial > 1,
                        cache_dir=cache_dir or cache_dir_for(sweep_dir))


def _trainable(spec: SweepSpec, ctx: SweepContext):
    from ray import tune

    from geoadapt.sweep.trainable import sweep_trainable

    return tune.with_resources(tune.with_parameters(sweep_trainable, ctx=ctx),
                               {"cpu": spec.resources.cpu, "gpu": spec.resources.gpu})


def _start_actors(spec: SweepSpec, ctx: SweepContext) -> list:
    """The base-policy actor (loading the store now, so a bad store stops the sweep before any trial) and the
    rollout pool, started side by side; the caller keeps the pool's handles for the sweep's duration (an
    unreferenced actor is ended)."""
    import ray

    from geoadapt.sweep.actors import NAMESPACE as NS
    from geoadapt.sweep.actors import RolloutWorker, base_policy_actor, rollout_placement

    loading = base_policy_actor().get.remote(spec.base_policies) if spec.trial_fn == "run_trial" else None
    where = rollout_placement(len(ctx.rollout_workers), spec.rollouts.cpus)  # spread over the cluster's nodes
    pool = [RolloutWorker.options(name=n, namespace=NS, get_if_exists=True, num_cpus=spec.rollouts.cpus,
                                  scheduling_strategy=s).remote()
            for n, s in zip(ctx.rollout_workers, where, strict=True)]
    pings = [w.ping.remote() for w in pool]
    if loading is not None:
        try:
            ray.get(loading)
        except ray.exceptions.RayTaskError as exc:
            cause = getattr(exc, "cause", None)
            if isinstance(cause, UsageError):
                raise UsageError(f"base_policies: {cause}") from None
            raise
    ray.get(pings)
    return pool


def total_trials(spec: SweepSpec) -> int:
    if spec.search.algorithm in OPTUNA_ALGORITHMS:
        return int(spec.search.num_samples or 0)
    from geoadapt.sweep.space import plan_trials

    return len(plan_trials(spec).trials)


def _new_tuner(loaded: LoadedSpec, sweep_dir: Path, ctx: SweepContext, progress: bool):
    from ray import tune

    from geoadapt.sweep.callback import TrackingCallback
    from geoadapt.sweep.space import plan_trials

    spec = loaded.spec
    if spec.search.algorithm in OPTUNA_ALGORITHMS:
        from geoadapt.sweep.search import optuna_search

        search_alg, param_space, num_samples = optuna_search(spec), None, spec.search.num_samples
    else:
        plan = plan_trials(spec)
        entries = [{"key": t.key, "name": t.name, "trial": t.config} for t in plan.trials]
        search_alg, param_space, num_samples = None, {"t": tune.grid_search(entries)}, 1
    scheduler = None
    if spec.early_stopping is not None:
        from ray.tune.schedulers import ASHAScheduler

        es = spec.early_stopping
        scheduler = ASHAScheduler(time_attr="training_iteration", metric=es.metric or spec.metric,
                                  mode=es.mode or spec.mode, max_t=es.max_t, grace_period=es.grace_period,
                                  reduction_factor=es.reduction_factor)
    callback = TrackingCallback(str(sweep_dir), spec.metric, spec.mode, total_trials(spec), progress=progress,
                                seeds_per_trial=ctx.repeats_in_trial, seed_runs=ctx.seed_runs, aggregate=ctx.aggregate)
    run_config = tune.RunConfig(
        name=TUNE_DIR, storage_path=str(sweep_dir), verbose=0, callbacks=[callback],
        failure_config=tune.FailureConfig(max_failures=spec.failure.max_retries),
        checkpoint_config=tune.CheckpointConfig(num_to_keep=2),
    )
    tune_config = tune.TuneConfig(search_alg=search_alg, scheduler=scheduler, num_samples=num_samples,
                                  max_concurrent_trials=spec.max_concurrent_trials, reuse_actors=True,
                                  trial_name_creator=_trial_name, trial_dirname_creator=_trial_name)
    return tune.Tuner(_trainable(spec, ctx), param_space=param_space, tune_config=tune_config,
                      run_config=run_config)


def _trial_name(trial: Any) -> str:
    return f"trial_{trial.trial_id}"


def _start_tracking(loaded: LoadedSpec, sweep_dir: Path, tracking_uri: str | None,
                    prov: dict[str, Any] | None = None) -> SweepTracker:
    from geoadapt.sweep.provenance import provenance, provenance_tags

    spec = loaded.spec
    tracker = SweepTracker(sweep_dir, tracking_uri, spec.experiment)
    prov = prov if prov is not None else provenance()
    params = {"sweep": spec.name, "algorithm": spec.search.algorithm, "num_samples": spec.search.num_samples,
              "search_seed": spec.search.seed, "repeats": spec.repeats, "metric": spec.metric, "mode": spec.mode,
              "metric_reduction": spec.metric_reduction, "seeds_per_trial": spec.seeds_per_trial,
              "seeds_aggregate": spec.aggregate, "seed_groups": spec.seeds is not None,
              "max_concurrent_trials": spec.max_concurrent_trials, "trials": total_trials(spec),
              "git_commit": prov["git_commit"], "git_dirty": prov["git_dirty"],
              **{f"version.{k}": v for k, v in prov["packages"].items()}}
    try:
        tracker.start_sweep(spec.name, loaded.text, loaded.hash, params, tags=provenance_tags(prov))
    except Exception as exc:  # an unreachable server or a bad URI: one line, before Ray starts
        if isinstance(exc, UsageError):
            raise
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else exc.__class__.__name__
        raise UsageError(f"tracking uri {tracker.tracking_uri}: {first}") from None
    return tracker


def run_sweep(loaded: LoadedSpec, *, address: str | None = None, tracking_uri: str | None = None,
              storage: str | Path | None = None, faults: tuple[FaultPlan, ...] = (), progress: bool = True
              ) -> SweepOutcome:
    """Run a validated spec to the end (or until interrupted) and return its outcome."""
    spec = loaded.spec
    sweep_dir = sweep_dir_for(spec, storage)
    if (sweep_dir / SWEEP_FILE).exists():
        raise UsageError(f"sweep {spec.name!r} already exists at {sweep_dir}: resume it with "
                         f"`geoadapt sweep resume {sweep_dir}`, or give the spec another name")
    uri = resolve_tracking_uri(tracking_uri, spec.tracking.uri)
    _tune_env()
    from geoadapt.sweep.provenance import provenance

    prov = provenance()
    sweep_dir.mkdir(parents=True, exist_ok=True)
    try:
        _start_tracking(loaded, sweep_dir, uri, prov)
    except UsageError:
        shutil.rmtree(sweep_dir, ignore_errors=True)  # nothing half-written
        raise
    meta = {"name": spec.name, "spec_text": loaded.text, "spec_path": str(loaded.path or ""), "tracking_uri": uri,
            "spec_hash": loaded.hash, "metric": spec.metric, "mode": spec.mode,
            "metric_reduction": spec.metric_reduction, "seeds_per_trial": spec.seeds_per_trial,
            "seeds_aggregate": spec.aggregate, "cache_dir": cache_dir_for(sweep_dir), "provenance": prov}
    tmp = sweep_dir / f".{SWEEP_FILE}.tmp"
    tmp.write_text(json.dumps(meta, indent=1))
    os.replace(tmp, sweep_dir / SWEEP_FILE)
    return _execute(loaded, sweep_dir, address, faults, progress, restore=False)


def find_sweep(name_or_path: str | Path) -> Path:
    """A sweep directory from its path or its name under ``./sweep_runs``."""
    for candidate in (Path(name_or_path), Path(DEFAULT_ROOT) / str(name_or_path)):
        if (candidate / SWEEP_FILE).is_file():
            return candidate.resolve()
    raise UsageError(f"{name_or_path}: not a sweep directory or the name of one under ./{DEFAULT_ROOT} "
                     f"(no {SWEEP_FILE})")


def resume_sweep(name_or_path: str | Path, *, address: str | None = None, faults: tuple[FaultPlan, ...] = (),
                 progress: bool = True) -> SweepOutcome:
    """Finish a sweep whose driver stopped (Ctrl-C, SIGKILL, a lost node): no finished trial is rerun and every
    trial keeps its one MLflow run."""
    _tune_env()
    sweep_dir = find_sweep(name_or_path)
    meta = json.loads((sweep_dir / SWEEP_FILE).read_text())
    loaded = parse_spec(meta["spec_text"], Path(meta["spec_path"]) if meta["spec_path"] else None)
    _start_tracking(loaded, sweep_dir, meta["tracking_uri"])
    restore = (sweep_dir / TUNE_DIR / "tuner.pkl").is_file()  # else the driver died before Tune started
    return _execute(loaded, sweep_dir, address, faults, progress, restore=restore)


def _execute(loaded: LoadedSpec, sweep_dir: Path, address: str | None, faults: tuple[FaultPlan, ...], progress: bool,
             restore: bool) -> SweepOutcome:
    spec = loaded.spec
    _tune_env()
    os.environ["GEOADAPT_SWEEP_PROGRESS"] = "1" if progress else "0"  # also for a restored (unpickled) callback
    start = time.perf_counter()
    started = init_ray(address, SweepTracker(sweep_dir).tracking_uri)
    interrupted = False
    try:
        from ray import tune

        meta = json.loads((sweep_dir / SWEEP_FILE).read_text())
        ctx = _context(spec, sweep_dir, faults, meta.get("cache_dir"))
        pool = _start_actors(spec, ctx)  # noqa: F841 (held until the sweep ends)
        if restore:
            tuner = tune.Tuner.restore(str(sweep_dir / TUNE_DIR), trainable=_trainable(spec, ctx),
                                       resume_unfinished=True, resume_errored=True)
        else:
            tuner = _new_tuner(loaded, sweep_dir, ctx, progress)
        try:
            results = tuner.fit()
            done = results.num_terminated + results.num_errors
            interrupted = done < len(results) or len(results) < total_trials(spec)
        except KeyboardInterrupt:
            interrupted = True
    finally:
        if started:
            import ray

            ray.shutdown()
    return _finish(loaded, sweep_dir, interrupted, time.perf_counter() - start)


def _finish(loaded: LoadedSpec, sweep_dir: Path, interrupted: bool, wall_s: float) -> SweepOutcome:
    """Close the books: runs left RUNNING become KILLED (a resume continues them), the parent gets a summary."""
    spec = loaded.spec
    tracker = SweepTracker(sweep_dir)
    tracker.kill_running()
    finished = failed = stopped = 0
    best = None
    for key, entry in tracker.state["trials"].items():
        if entry["status"] == "FAILED":
            failed += 1
        if entry["status"] != "FINISHED":
            continue
        finished += 1
        done = sweep_dir / DONE_DIR / f"{key}.json"
        if not done.is_file():  # stopped early by the scheduler: no final metrics
            stopped += 1
            continue
        value = json.loads(done.read_text())["metrics"].get(spec.metric)
        if value is not None and not math.isnan(value):
            if best is None or (value > best["value"] if spec.mode == "max" else value < best["value"]):
                best = {"metric": spec.metric, "value": value, "trial": key, "run_id": entry["run_id"],
                        "name": entry["name"]}
    total = total_trials(spec)
    interrupted = interrupted or finished + failed < total
    summary = {"sweep/trials_finished": finished, "sweep/trials_failed": failed, "sweep/trials_stopped": stopped}
    if best is not None:
        summary[f"best/{spec.metric}"] = best["value"]
    tracker.end_sweep("KILLED" if interrupted else "FINISHED", summary)
    return SweepOutcome(sweep_dir=sweep_dir, tracking_uri=tracker.tracking_uri, parent_run_id=tracker.parent_run_id,
                        total=total, finished=finished, failed=failed, stopped=stopped, interrupted=interrupted,
                        best=best,
                        wall_s=wall_s, runs={k: e["run_id"] for k, e in tracker.state["trials"].items()})

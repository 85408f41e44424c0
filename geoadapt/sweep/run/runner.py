"""Running and resuming a sweep: Ray (in-process or a cluster), the shared actors, the Tuner, the outcome.

With no address and no ``RAY_ADDRESS`` the sweep starts an in-process Ray bound to 127.0.0.1 with 2 CPUs;
otherwise it joins the cluster. The sweep's directory is laid out in :mod:`geoadapt.sweep.tracking.directory`.

The driver's bookkeeping per trial does not grow with the sweep: the run map is an append-only journal, Tune
writes only the JSON results log of each trial (``result.json``, which drills and tests read; no CSV or
TensorBoard files), and Tune snapshots its experiment state, whose size grows with the trial count, at a period
that grows with it too (:func:`checkpoint_period_s`).

A tracking server that goes away mid-sweep does not stop it: the tracker's writes queue in the sweep's outbox
(:mod:`geoadapt.sweep.tracking.outbox`) and are sent, in order, when it is back. MLflow's own HTTP retries are
made short in the driver (one attempt, 10 s timeout, unless the user set ``MLFLOW_HTTP_REQUEST_MAX_RETRIES`` /
``MLFLOW_HTTP_REQUEST_TIMEOUT``) so that a down server fails fast into the outbox; the Ray processes an
in-process driver starts get the values the user had. Past ``tracking.outage_limit_s`` the sweep stops as an
interruption does (one line naming the outage, then the resume hint); when all trials are done and writes are
still queued, the driver waits for the server up to the same limit. Either way the queue stays in the sweep's
directory and ``sweep resume`` sends it first (it needs the server back to start).
"""

from __future__ import annotations

import math
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import ray
from ray import tune
from ray._private import ray_constants
from ray.tune.logger import JsonLoggerCallback
from ray.tune.schedulers import ASHAScheduler

from geoadapt.cache import CACHE_ENV
from geoadapt.errors import UsageError
from geoadapt.sweep.run.actors import NAMESPACE, base_policy_actor, rollout_names, rollout_pool
from geoadapt.sweep.run.group import FaultPlan
from geoadapt.sweep.run.scheduler import FifoScheduler
from geoadapt.sweep.run.search import optuna_search
from geoadapt.sweep.run.trainable import COALESCE_S, TRIAL_FUNCTIONS, SweepContext, sweep_trainable
from geoadapt.sweep.spec.entry import TUNE_KEY
from geoadapt.sweep.spec.load import SHIPPED_SPECS, LoadedSpec, parse_spec
from geoadapt.sweep.spec.model import OPTUNA_ALGORITHMS, SweepSpec
from geoadapt.sweep.tracking.callback import TrackingCallback, TrackingOutage
from geoadapt.sweep.tracking.directory import (
    SWEEP_FILE,
    TUNE_DIR,
    find_sweep,
    read_done,
    read_meta,
    sweep_dir_for,
    write_meta,
)
from geoadapt.sweep.tracking.driver import DriverLock
from geoadapt.sweep.tracking.mlflow_runs import RUN_JOURNAL, SweepTracker, read_run_map, resolve_tracking_uri
from geoadapt.sweep.tracking.outbox import DRIVER_HTTP_ENV, OUTBOX_FILE, driver_http_env
from geoadapt.sweep.tracking.provenance import provenance, provenance_tags
from geoadapt.tasks import get_task

LOCAL_CPUS = 2
_USER_CHECKPOINT_S = os.environ.get("TUNE_GLOBAL_CHECKPOINT_S")  # the user's own setting wins
_USER_HTTP_ENV = {k: os.environ.get(k, "") for k in DRIVER_HTTP_ENV}  # before the driver's own (for Ray workers)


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
    runs: dict[str, str | None] = field(default_factory=dict)  # trial key -> MLflow run id (None: not created yet)
    tracking_outage: str | None = None  # why the sweep stopped with MLflow writes still queued (one line)

    def as_dict(self) -> dict[str, Any]:
        return {"sweep_dir": str(self.sweep_dir), "tracking_uri": self.tracking_uri,
                "parent_run_id": self.parent_run_id, "trials": self.total, "finished": self.finished,
                "failed": self.failed, "stopped_early": self.stopped, "interrupted": self.interrupted,
                "best": self.best, "wall_s": round(self.wall_s, 3), "tracking_outage": self.tracking_outage}


def init_ray(address: str | None = None, tracking_uri: str | None = None) -> bool:
    """Join ``address`` / ``RAY_ADDRESS``, or start an in-process Ray on 127.0.0.1; True if this call started it.
    ``tracking_uri`` becomes ``MLFLOW_TRACKING_URI`` of every process the sweep runs, on every node (workers on
    other nodes do not share the driver's environment)."""
    if ray.is_initialized():
        return False
    address = address or os.environ.get("RAY_ADDRESS")
    common: dict[str, Any] = {"namespace": NAMESPACE, "log_to_driver": False, "logging_level": "WARNING"}
    env_vars = {"MLFLOW_TRACKING_URI": tracking_uri} if tracking_uri else {}
    if not address:  # workers of an in-process Ray inherit the driver's environment: not its HTTP settings
        env_vars.update(_worker_http_env())
        os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # its processes read it when they start
    if env_vars:
        common["runtime_env"] = {"env_vars": env_vars}
    if address:
        ray.init(address=address, **common)
    else:
        # an in-process Ray binds 127.0.0.1 only: Ray reads the variable above when it is imported (geoadapt sets it
        # first, see geoadapt/__init__.py), and this flag of it when it starts, so a Ray imported earlier obeys too
        ray_constants.ENABLE_RAY_CLUSTER = False
        ray.init(num_cpus=LOCAL_CPUS, include_dashboard=False, _node_ip_address="127.0.0.1", **common)
    return True


def _worker_http_env() -> dict[str, str]:
    """MLflow's HTTP settings for the Ray processes the driver starts: the user's, else MLflow's defaults."""
    from mlflow import environment_variables as mlflow_env  # noqa: PLC0415 (only a starting driver needs it)

    return {k: v or str(getattr(mlflow_env, k).default) for k, v in _USER_HTTP_ENV.items()}


def checkpoint_period_s(total: int) -> float:
    """Seconds between Tune's snapshots of the experiment state: 1 s up to 100 trials, then ``total / 100`` s up
    to 10 s. A snapshot's cost grows with the trial count, so a fixed period would make the driver's time per
    trial grow with the sweep; a SIGKILLed driver loses at most one period of Tune's bookkeeping (a resume then
    replays finished trials from ``done/`` and continues their runs from the journal)."""
    return min(10.0, max(1.0, total / 100))


def _tune_env(total: int) -> None:
    """Tune's and MLflow's settings for the driver (their own environment variables; a value set by the user
    wins)."""
    # trials report per-iteration metrics without the sweep's final metric (it exists only at the end)
    os.environ.setdefault("TUNE_DISABLE_STRICT_METRIC_CHECKING", "1")
    os.environ["TUNE_GLOBAL_CHECKPOINT_S"] = _USER_CHECKPOINT_S or str(checkpoint_period_s(total))
    os.environ.setdefault("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1")  # the JSON logger is given explicitly
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # with verbose=0: no Tune tables (the callback shows progress)
    os.environ.setdefault("MLFLOW_LOGGING_LEVEL", "WARNING")
    os.environ.setdefault("MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT", "true")  # stdout is the command's JSON
    driver_http_env()  # a down tracking server fails fast into the outbox (module docstring)


def cache_dir_for(sweep_dir: Path) -> str:
    """The artifact cache the sweep's trials share: ``GEOADAPT_CACHE_DIR`` if the driver has it, else ``cache/``
    beside the sweep directories (the storage root), so that later sweeps under the same root reuse it."""
    return os.environ.get(CACHE_ENV) or str(sweep_dir.parent / "cache")


def _context(loaded: LoadedSpec, sweep_dir: Path, faults: tuple[FaultPlan, ...], cache_dir: str | None = None
             ) -> SweepContext:
    spec = loaded.spec
    planned = None if loaded.plan.trials is None else ray.put(loaded.plan.trials)  # fetched once per worker process
    return SweepContext(sweep_dir=str(sweep_dir), store=_store(spec), planned=planned,
                        rollout_workers=rollout_names(spec.name, spec.rollout_workers), objective=spec.objective,
                        trial_fn=spec.trial_fn, faults=tuple(faults), cache_dir=cache_dir or cache_dir_for(sweep_dir),
                        coalesce_s=0.0 if spec.early_stopping is not None else COALESCE_S)


def _store(spec: SweepSpec) -> str | None:
    """The base-policy store the trials use: ``base_policies``, else the task's shipped one."""
    if spec.base_policies is not None:
        return spec.base_policies
    path = get_task(spec.task, require=False).store_path()
    return None if path is None else str(path)


def _trainable(spec: SweepSpec, ctx: SweepContext):
    return tune.with_resources(tune.with_parameters(sweep_trainable, ctx=ctx),
                               {"cpu": spec.resources.cpu, "gpu": spec.resources.gpu})


def _start_actors(spec: SweepSpec, ctx: SweepContext) -> list:
    """The base-policy actor (loading the store now, so a bad store stops the sweep before any trial) and the
    rollout pool, started side by side; the caller keeps the pool's handles for the sweep's duration."""
    loading = base_policy_actor().get.remote(ctx.store) if TRIAL_FUNCTIONS[spec.trial_fn].uses_bases else None
    pool = rollout_pool(ctx.rollout_workers, spec.rollouts.cpus)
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


def _tracker(sweep_dir: Path, spec: SweepSpec, tracking_uri: str | None = None) -> SweepTracker:
    return SweepTracker(sweep_dir, tracking_uri, spec.experiment, retry_max_s=spec.tracking.retry_max_s)


def _new_tuner(loaded: LoadedSpec, sweep_dir: Path, ctx: SweepContext, callback: TrackingCallback):
    spec = loaded.spec
    if spec.search.algorithm in OPTUNA_ALGORITHMS:
        search_alg, param_space, num_samples = optuna_search(spec), None, spec.search.num_samples
    else:
        # a grid over the entries' indices (TrialEntry.from_tune): Tune copies the whole space for every trial
        grid = {TUNE_KEY: tune.grid_search(list(range(len(loaded.plan.trials or ()))))}
        search_alg, param_space, num_samples = None, grid, 1
    scheduler = FifoScheduler()
    if spec.early_stopping is not None:
        es = spec.early_stopping
        scheduler = ASHAScheduler(time_attr="training_iteration", metric=es.metric or spec.metric,
                                  mode=es.mode or spec.mode, max_t=es.max_t, grace_period=es.grace_period,
                                  reduction_factor=es.reduction_factor)
    run_config = tune.RunConfig(
        name=TUNE_DIR, storage_path=str(sweep_dir), verbose=0, callbacks=[callback, JsonLoggerCallback()],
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


def sweep_note(loaded: LoadedSpec) -> str:
    """The parent run's description in the MLflow UI (markdown): the sweep's name, description, trial count,
    metric and the command that runs it again (a shipped spec by its name, a file by its absolute path)."""
    spec = loaded.spec
    source = "SPEC.yaml"
    if loaded.path is not None:
        path = loaded.path.resolve()
        source = path.stem if path.parent == SHIPPED_SPECS.resolve() else str(path)
    lines = [f"**Sweep {spec.name}**" + (f": {spec.description.strip()}" if spec.description.strip() else ""), "",
             f"{loaded.plan.total} trials ({spec.search.algorithm} search), each a child run of this one; metric "
             f"`{spec.metric}` ({spec.mode}).", "", f"Reproduce: `geoadapt sweep run {source}`"]
    return "\n".join(lines)


def _start_tracking(loaded: LoadedSpec, sweep_dir: Path, tracking_uri: str | None,
                    prov: dict[str, Any] | None = None) -> SweepTracker:
    spec = loaded.spec
    tracker = _tracker(sweep_dir, spec, tracking_uri)
    prov = prov if prov is not None else provenance()
    params = {"sweep": spec.name, "algorithm": spec.search.algorithm, "num_samples": spec.search.num_samples,
              "search_seed": spec.search.seed, "repeats": spec.repeats, **spec.objective.record(),
              "seed_groups": spec.seeds is not None, "max_concurrent_trials": spec.max_concurrent_trials,
              "trials": loaded.plan.total, "git_commit": prov["git_commit"], "git_dirty": prov["git_dirty"],
              **{f"version.{k}": v for k, v in prov["packages"].items()}}
    try:
        # first what an earlier driver left queued (a resume after an outage), then the parent run
        if tracker.pump(budget_s=600.0, force=True):
            tracker.start_sweep(spec.name, loaded.text, loaded.hash, params, tags=provenance_tags(prov),
                                note=sweep_note(loaded))
    except Exception as exc:  # a bad URI or request: one line, before Ray starts
        if isinstance(exc, UsageError):
            raise
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else exc.__class__.__name__
        raise UsageError(f"tracking uri {tracker.tracking_uri}: {first}") from None
    if tracker.pending:  # the server does not answer: a sweep starts (or resumes) only with it there
        raise UsageError(f"tracking uri {tracker.tracking_uri}: {tracker.outbox.last_error}")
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
    _tune_env(loaded.plan.total)
    prov = provenance()
    sweep_dir.mkdir(parents=True, exist_ok=True)
    with DriverLock(sweep_dir, "run") as lock:  # held while this driver lives (sweep list / status / cancel)
        try:
            _start_tracking(loaded, sweep_dir, uri, prov)
        except UsageError:
            shutil.rmtree(sweep_dir, ignore_errors=True)  # nothing half-written
            raise
        write_meta(sweep_dir, {"name": spec.name, "spec_text": loaded.text, "spec_path": str(loaded.path or ""),
                               "tracking_uri": uri, "spec_hash": loaded.hash, **spec.objective.record(),
                               "trials": loaded.plan.total, "cache_dir": cache_dir_for(sweep_dir),
                               "provenance": prov})
        outcome = _execute(loaded, sweep_dir, address, faults, progress, restore=False)
        lock.finish("interrupted" if outcome.interrupted else "finished")
    return outcome


def resume_sweep(name_or_path: str | Path, *, address: str | None = None, faults: tuple[FaultPlan, ...] = (),
                 progress: bool = True, tracking_uri: str | None = None) -> SweepOutcome:
    """Finish a sweep whose driver stopped (Ctrl-C, ``sweep cancel``, SIGKILL, a lost node): no finished trial is
    rerun and every trial keeps its one MLflow run. ``tracking_uri``: the sweep's MLflow server under a new address
    (the journal records the move; the sweep's runs must be there)."""
    sweep_dir = find_sweep(name_or_path)
    meta = read_meta(sweep_dir)
    loaded = parse_spec(meta["spec_text"], Path(meta["spec_path"]) if meta["spec_path"] else None)
    _check_same_plan(loaded, sweep_dir)
    with DriverLock(sweep_dir, "resume") as lock:  # a sweep whose driver is alive is refused here
        if tracking_uri is not None and tracking_uri != meta["tracking_uri"]:
            SweepTracker(sweep_dir).move_to(tracking_uri)
            meta["tracking_uri"] = tracking_uri
            write_meta(sweep_dir, meta)
        if "trials" not in meta:  # recorded by earlier code without the count (sweep list reads it)
            write_meta(sweep_dir, {**meta, "trials": loaded.plan.total})
        _tune_env(loaded.plan.total)
        _start_tracking(loaded, sweep_dir, meta["tracking_uri"])
        restore = (sweep_dir / TUNE_DIR / "tuner.pkl").is_file()  # else the driver died before Tune started
        outcome = _execute(loaded, sweep_dir, address, faults, progress, restore=restore)
        lock.finish("interrupted" if outcome.interrupted else "finished")
    return outcome


#: The run map of sweeps started before the journal (one JSON document rewritten at every change).
LEGACY_RUN_MAP = "mlflow_runs.json"


def _check_same_plan(loaded: LoadedSpec, sweep_dir: Path) -> None:
    """Tune's restored trials name their entries by index in the plan, which is made again from the recorded spec
    text: every trial the stopped driver started must still be in it, under its key."""
    if (sweep_dir / LEGACY_RUN_MAP).is_file() and not (sweep_dir / RUN_JOURNAL).is_file():
        commit = (read_meta(sweep_dir).get("provenance") or {}).get("git_commit")
        raise UsageError(f"{sweep_dir}: started by an earlier geoadapt (its run map is {LEGACY_RUN_MAP}, Tune's trials "
                         f"hold whole configs); resume it with that code{f' (git {commit})' if commit else ''}, or "
                         "run the spec as a new sweep")
    if loaded.plan.trials is None or not (sweep_dir / RUN_JOURNAL).is_file():
        return
    keys = {t.key for t in loaded.plan.trials}
    strays = sorted(k for k in read_run_map(sweep_dir)["trials"] if k not in keys)
    if strays:
        raise UsageError(f"{sweep_dir}: this code plans the spec differently from the code that started the sweep "
                         f"(trial {strays[0]} is not in the plan); resume it with that code")


def _restored_tuner(sweep_dir: Path, spec: SweepSpec, ctx: SweepContext, progress: bool):
    """Tune's experiment as the stopped driver left it, its tracking callback set up for this driver."""
    tuner = tune.Tuner.restore(str(sweep_dir / TUNE_DIR), trainable=_trainable(spec, ctx), resume_unfinished=True,
                               resume_errored=True)
    # Tune restores the callbacks from its pickle and offers no public way to reach them
    for callback in tuner._local_tuner.get_run_config().callbacks or ():
        if isinstance(callback, TrackingCallback):
            callback.attach(progress, spec.tracking.outage_limit_s, spec.tracking.retry_max_s)
    return tuner


def _execute(loaded: LoadedSpec, sweep_dir: Path, address: str | None, faults: tuple[FaultPlan, ...], progress: bool,
             restore: bool) -> SweepOutcome:
    spec = loaded.spec
    start = time.perf_counter()
    started = init_ray(address, SweepTracker(sweep_dir).tracking_uri)
    interrupted = False
    try:
        ctx = _context(loaded, sweep_dir, faults, read_meta(sweep_dir).get("cache_dir"))
        pool = _start_actors(spec, ctx)  # noqa: F841 (held until the sweep ends)
        if restore:
            tuner = _restored_tuner(sweep_dir, spec, ctx, progress)
        else:
            callback = TrackingCallback(str(sweep_dir), spec.objective, loaded.plan, progress=progress,
                                        outage_limit_s=spec.tracking.outage_limit_s,
                                        retry_max_s=spec.tracking.retry_max_s)
            tuner = _new_tuner(loaded, sweep_dir, ctx, callback)
        try:
            results = tuner.fit()
            done = results.num_terminated + results.num_errors
            interrupted = done < len(results) or len(results) < loaded.plan.total
        except KeyboardInterrupt:
            interrupted = True
        except Exception as exc:  # the tracking callback gave up on the server where it could not stop Tune
            if not _caused_by(exc, TrackingOutage):
                raise
            interrupted = True
    finally:
        if started:
            ray.shutdown()
    return _finish(loaded, sweep_dir, interrupted, time.perf_counter() - start)


def _caused_by(exc: BaseException, kind: type) -> bool:
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, kind):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def _finish(loaded: LoadedSpec, sweep_dir: Path, interrupted: bool, wall_s: float) -> SweepOutcome:
    """Close the books: runs left RUNNING become KILLED (a resume continues them), the parent gets a summary, and
    what the outbox holds is sent (waiting for an away server up to the outage limit, counted from when it went)."""
    spec = loaded.spec
    objective = spec.objective
    tracker = SweepTracker(sweep_dir, retry_max_s=spec.tracking.retry_max_s)
    tracker.pump(budget_s=60.0, force=True)
    tracker.kill_running()
    finished = failed = stopped = 0
    best = None
    for key, entry in tracker.state["trials"].items():
        if entry["status"] == "FAILED":
            failed += 1
        if entry["status"] != "FINISHED":
            continue
        finished += 1
        record = read_done(sweep_dir, key)
        if record is None:  # stopped early by the scheduler: no final metrics
            stopped += 1
            continue
        value = record["metrics"].get(spec.metric)
        if value is not None and not math.isnan(value) and objective.better(value, best and best["value"]):
            best = {"metric": spec.metric, "value": value, "trial": key, "run_id": entry.get("run_id"),
                    "name": entry["name"]}
    total = loaded.plan.total
    interrupted = interrupted or finished + failed < total
    summary = {"sweep/trials_finished": finished, "sweep/trials_failed": failed, "sweep/trials_stopped": stopped}
    if best is not None:
        summary[f"best/{spec.metric}"] = best["value"]
    tracker.end_sweep("KILLED" if interrupted else "FINISHED", summary)
    outage = None
    limit = spec.tracking.outage_limit_s
    if tracker.pending and not tracker.outbox.settle(limit):
        box = tracker.outbox
        outage = (f"tracking server {tracker.tracking_uri} away for {box.outage_s:.0f} s (tracking.outage_limit_s "
                  f"{limit:g}): {len(box)} MLflow writes kept in {sweep_dir / OUTBOX_FILE} for `sweep resume`; "
                  f"last error: {box.last_error}")
        interrupted = True
    return SweepOutcome(sweep_dir=sweep_dir, tracking_uri=tracker.tracking_uri, parent_run_id=tracker.parent_run_id,
                        total=total, finished=finished, failed=failed, stopped=stopped, interrupted=interrupted,
                        best=best, wall_s=wall_s, tracking_outage=outage,
                        runs={k: e.get("run_id") for k, e in tracker.state["trials"].items()})

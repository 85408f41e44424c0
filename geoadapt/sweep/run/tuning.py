"""The sweep's Ray and Tune: joining or starting Ray, the settings Tune and MLflow read from the environment, the
trials' shared context and actors, and the Tuner, new or restored (:mod:`.runner` drives them).

With no address and no ``RAY_ADDRESS`` the sweep starts an in-process Ray bound to 127.0.0.1 with 2 CPUs;
otherwise it joins the cluster.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import ray
from ray import tune
from ray._private import ray_constants
from ray.tune.logger import JsonLoggerCallback

from geoadapt.cache import CACHE_ENV
from geoadapt.errors import UsageError
from geoadapt.sweep.run.actors import NAMESPACE, base_policy_actor, rollout_names, rollout_pool
from geoadapt.sweep.run.group import Fault
from geoadapt.sweep.run.scheduler import GatedAsha, GatedFifo
from geoadapt.sweep.run.search import optuna_search
from geoadapt.sweep.run.stops import StopCallback, StopControl
from geoadapt.sweep.run.trainable import COALESCE_S, TRIAL_FUNCTIONS, SweepContext, sweep_trainable
from geoadapt.sweep.spec.entry import TUNE_KEY
from geoadapt.sweep.spec.load import LoadedSpec
from geoadapt.sweep.spec.model import OPTUNA_ALGORITHMS, SweepSpec
from geoadapt.sweep.tracking.callback import TrackingCallback
from geoadapt.sweep.tracking.directory import TUNE_DIR
from geoadapt.sweep.tracking.outbox import DRIVER_HTTP_ENV, driver_http_env
from geoadapt.tasks import get_task

LOCAL_CPUS = 2
_USER_CHECKPOINT_S = os.environ.get("TUNE_GLOBAL_CHECKPOINT_S")  # the user's own setting wins
_USER_HTTP_ENV = {k: os.environ.get(k, "") for k in DRIVER_HTTP_ENV}  # before the driver's own (for Ray workers)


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


def tune_env(total: int) -> None:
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


def sweep_context(loaded: LoadedSpec, sweep_dir: Path, faults: tuple[Fault, ...], cache_dir: str | None = None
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


def start_actors(spec: SweepSpec, ctx: SweepContext) -> list:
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


def new_tuner(loaded: LoadedSpec, sweep_dir: Path, ctx: SweepContext, callback: TrackingCallback,
              stops: StopControl):
    spec = loaded.spec
    if spec.search.algorithm in OPTUNA_ALGORITHMS:
        search_alg, param_space, num_samples = optuna_search(spec), None, spec.search.num_samples
    else:
        # a grid over the entries' indices (TrialEntry.from_tune): Tune copies the whole space for every trial
        grid = {TUNE_KEY: tune.grid_search(list(range(len(loaded.plan.trials or ()))))}
        search_alg, param_space, num_samples = None, grid, 1
    scheduler = GatedFifo(str(sweep_dir))
    if spec.early_stopping is not None:
        es = spec.early_stopping
        scheduler = GatedAsha(str(sweep_dir), time_attr="training_iteration", metric=es.metric or spec.metric,
                              mode=es.mode or spec.mode, max_t=es.max_t, grace_period=es.grace_period,
                              reduction_factor=es.reduction_factor)
    run_config = tune.RunConfig(
        name=TUNE_DIR, storage_path=str(sweep_dir), verbose=0,
        callbacks=[callback, JsonLoggerCallback(), StopCallback(stops)],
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


def restored_tuner(sweep_dir: Path, spec: SweepSpec, ctx: SweepContext, progress: bool, stops: StopControl):
    """Tune's experiment as the stopped driver left it, its callbacks set up for this driver."""
    tuner = tune.Tuner.restore(str(sweep_dir / TUNE_DIR), trainable=_trainable(spec, ctx), resume_unfinished=True,
                               resume_errored=True)
    # Tune restores the callbacks from its pickle and offers no public way to reach them
    callbacks = tuner._local_tuner.get_run_config().callbacks
    for callback in callbacks or ():
        if isinstance(callback, TrackingCallback):
            callback.attach(progress, spec.tracking.outage_limit_s, spec.tracking.retry_max_s)
        if isinstance(callback, StopCallback):
            callback.attach(stops)
    if callbacks is not None and not any(isinstance(c, StopCallback) for c in callbacks):
        callbacks.append(StopCallback(stops))  # a sweep started by earlier code
    return tuner

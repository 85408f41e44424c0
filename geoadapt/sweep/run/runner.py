"""Running and resuming a sweep: the MLflow parent run, Ray and the Tuner (:mod:`.tuning`), the stops
(:mod:`.stops`), and the outcome.

The driver's bookkeeping per trial does not grow with the sweep: the run map is an append-only journal, Tune
writes only the JSON results log of each trial (``result.json``, which drills and tests read; no CSV or
TensorBoard files), and Tune snapshots its experiment state, whose size grows with the trial count, at a period
that grows with it too (:func:`~geoadapt.sweep.run.tuning.checkpoint_period_s`).

A tracking server that goes away mid-sweep does not stop it: the tracker's writes queue in the sweep's outbox
(:mod:`geoadapt.sweep.tracking.outbox`) and are sent, in order, when it is back. MLflow's own HTTP retries are
made short in the driver (one attempt, 10 s timeout, unless the user set ``MLFLOW_HTTP_REQUEST_MAX_RETRIES`` /
``MLFLOW_HTTP_REQUEST_TIMEOUT``) so that a down server fails fast into the outbox; the Ray processes an
in-process driver starts get the values the user had. Past ``tracking.outage_limit_s`` the sweep stops as an
interruption does (one line naming the outage, then the resume hint); when all trials are done and writes are
still queued, the driver waits for the server up to the same limit. Either way the queue stays in the sweep's
directory and ``sweep resume`` sends it first (it needs the server back to start).

How a driver ends is the sweep's outcome (:data:`OUTCOMES`), recorded in ``driver.json``, in the parent run's
status (:data:`PARENT_STATUS`) and in its tag ``geoadapt.outcome``: ``finished`` (every trial ended, finished or
failed), ``stopped`` (a graceful stop: ``sweep stop --graceful``; the running trials finished, none started
after), ``cancelled`` (stopped now on request: ``sweep cancel``, ``sweep stop``), ``interrupted`` (a signal, a
tracking outage; a driver that died without a word reads so too) or ``failed`` (the driver itself ended on an
error). Whatever the outcome, the books are closed first: no run is left RUNNING by a driver that
could still act, and every outcome but ``finished`` is resumable.
"""

from __future__ import annotations

import os
import shutil
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import ray

from geoadapt.errors import UsageError
from geoadapt.mlflow.stores import resolve_tracking_uri
from geoadapt.mlflow.tags import OUTCOME
from geoadapt.stats import best_by_mode
from geoadapt.sweep.run.group import Fault
from geoadapt.sweep.run.stops import StopControl, StopRequested, quiet_ray
from geoadapt.sweep.run.tuning import (
    cache_dir_for,
    init_ray,
    new_tuner,
    restored_tuner,
    start_actors,
    sweep_context,
    tune_env,
)
from geoadapt.sweep.spec.load import SHIPPED_SPECS, LoadedSpec, parse_spec
from geoadapt.sweep.spec.model import SweepSpec
from geoadapt.sweep.spec.overrides import command_args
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
from geoadapt.sweep.tracking.mlflow_runs import RUN_JOURNAL, SweepTracker, read_run_map
from geoadapt.sweep.tracking.outbox import OUTBOX_FILE
from geoadapt.sweep.tracking.params import sweep_view
from geoadapt.sweep.tracking.provenance import provenance, provenance_tags
from geoadapt.sweep.tracking.schema import store_lock

__all__ = ["OUTCOMES", "SweepOutcome", "init_ray", "resume_sweep", "run_sweep", "sweep_note"]

OUTCOMES = ("finished", "stopped", "cancelled", "interrupted", "failed")
#: The parent run's MLflow status for each outcome (MLflow has no status between FINISHED and KILLED: a stopped
#: sweep's parent is KILLED, its outcome tag says ``stopped``).
PARENT_STATUS = {"finished": "FINISHED", "stopped": "KILLED", "cancelled": "KILLED", "interrupted": "KILLED",
                 "failed": "FAILED"}


@dataclass
class SweepOutcome:
    sweep_dir: Path
    tracking_uri: str
    parent_run_id: str | None
    total: int
    finished: int
    failed: int
    stopped: int  # finished early by the scheduler (ASHA), counted in finished
    state: str  # one of OUTCOMES
    best: dict[str, Any] | None
    wall_s: float
    runs: dict[str, str | None] = field(default_factory=dict)  # trial key -> MLflow run id (None: not created yet)
    tracking_outage: str | None = None  # why the sweep stopped with MLflow writes still queued (one line)
    signal: str | None = None  # the signal the driver received (SIGINT, SIGTERM), if any
    error: str | None = None  # why the driver failed (one line)
    usage_error: UsageError | None = field(default=None, repr=False)  # a bad input found once the sweep ran

    @property
    def interrupted(self) -> bool:
        """Trials are left for ``sweep resume`` (any outcome but ``finished``)."""
        return self.state != "finished"

    def as_dict(self) -> dict[str, Any]:
        return {"sweep_dir": str(self.sweep_dir), "tracking_uri": self.tracking_uri,
                "parent_run_id": self.parent_run_id, "trials": self.total, "finished": self.finished,
                "failed": self.failed, "stopped_early": self.stopped, "state": self.state,
                "interrupted": self.interrupted, "best": self.best, "wall_s": round(self.wall_s, 3),
                "tracking_outage": self.tracking_outage, "signal": self.signal, "error": self.error}


def _tracker(sweep_dir: Path, spec: SweepSpec, tracking_uri: str | None = None) -> SweepTracker:
    return SweepTracker(sweep_dir, tracking_uri, spec.experiment, retry_max_s=spec.tracking.retry_max_s)


def sweep_note(loaded: LoadedSpec) -> str:
    """The parent run's description in the MLflow UI (markdown): the sweep's name, description, trial count,
    metric and the command that runs it again (a shipped spec by its name, a file by its absolute path, with the
    ``--set`` overrides it ran with)."""
    spec = loaded.spec
    source = "SPEC.yaml"
    if loaded.path is not None:
        path = loaded.path.resolve()
        source = path.stem if path.parent == SHIPPED_SPECS.resolve() else str(path)
    lines = [f"**Sweep {spec.name}**" + (f": {spec.description.strip()}" if spec.description.strip() else ""), "",
             f"{loaded.plan.total} trials ({spec.search.algorithm} search), each a child run of this one; metric "
             f"`{spec.metric}` ({spec.mode}).", "",
             f"Reproduce: `geoadapt sweep run {source}{command_args(loaded.overrides)}`"]
    return "\n".join(lines)


def _start_tracking(loaded: LoadedSpec, sweep_dir: Path, tracking_uri: str, prov: dict[str, Any] | None = None,
                    verbose: bool = False) -> SweepTracker:
    spec = loaded.spec
    tracker = _tracker(sweep_dir, spec, tracking_uri)
    prov = prov if prov is not None else provenance()
    params = {"sweep": spec.name, "algorithm": spec.search.algorithm, "num_samples": spec.search.num_samples,
              "search_seed": spec.search.seed, "repeats": spec.repeats, **spec.objective.record(),
              "seed_groups": spec.seeds is not None, "max_concurrent_trials": spec.max_concurrent_trials,
              "trials": loaded.plan.total, "git_commit": prov["git_commit"], "git_dirty": prov["git_dirty"],
              **{f"version.{k}": v for k, v in prov["packages"].items()}}
    view = sweep_view(spec, loaded.plan)
    try:
        # first what an earlier driver left queued (a resume after an outage), then the parent run; a fresh
        # sqlite store's schema and the experiment are made by one driver at a time (sweeps side by side)
        with store_lock(tracking_uri, verbose):
            if tracker.pump(budget_s=600.0, force=True):
                tracker.start_sweep(spec.name, loaded.text, loaded.hash, params, tags=provenance_tags(prov),
                                    note=sweep_note(loaded), view=view)
    except Exception as exc:  # a bad URI or request: one line, before Ray starts
        if isinstance(exc, UsageError):
            raise
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else exc.__class__.__name__
        raise UsageError(f"tracking uri {tracker.tracking_uri}: {first}") from None
    if tracker.pending:  # the server does not answer: a sweep starts (or resumes) only with it there
        raise UsageError(f"tracking uri {tracker.tracking_uri}: {tracker.outbox.last_error}")
    return tracker


def run_sweep(loaded: LoadedSpec, *, address: str | None = None, tracking_uri: str | None = None,
              storage: str | Path | None = None, faults: tuple[Fault, ...] = (), progress: bool = True,
              verbose: bool = False) -> SweepOutcome:
    """Run a validated spec to the end (or until it is stopped) and return its outcome."""
    spec = loaded.spec
    sweep_dir = sweep_dir_for(spec, storage)
    if (sweep_dir / SWEEP_FILE).exists():
        raise UsageError(f"sweep {spec.name!r} already exists at {sweep_dir}: resume it with "
                         f"`geoadapt sweep resume {sweep_dir}`, or give the spec another name")
    uri = resolve_tracking_uri(tracking_uri, spec.tracking.uri)
    tune_env(loaded.plan.total)
    prov = provenance()
    sweep_dir.mkdir(parents=True, exist_ok=True)
    # the lock is held while this driver lives (sweep list / status / cancel); stops are caught from then on
    with DriverLock(sweep_dir, "run") as lock, StopControl(sweep_dir, announce=progress) as stops:
        try:
            _start_tracking(loaded, sweep_dir, uri, prov, verbose)
        except UsageError:
            shutil.rmtree(sweep_dir, ignore_errors=True)  # nothing half-written
            raise
        write_meta(sweep_dir, {"name": spec.name, "spec_text": loaded.text, "spec_path": str(loaded.path or ""),
                               "overrides": list(loaded.overrides), "tracking_uri": uri, "spec_hash": loaded.hash,
                               **spec.objective.record(), "trials": loaded.plan.total,
                               "cache_dir": cache_dir_for(sweep_dir), "provenance": prov})
        outcome = _drive(loaded, sweep_dir, address, faults, progress, verbose, stops, restore=False)
        lock.finish(outcome.state, outcome.error)
    if outcome.usage_error is not None:
        raise outcome.usage_error
    return outcome


def resume_sweep(name_or_path: str | Path, *, address: str | None = None, faults: tuple[Fault, ...] = (),
                 progress: bool = True, tracking_uri: str | None = None, verbose: bool = False) -> SweepOutcome:
    """Finish a sweep whose driver stopped (any outcome but finished: Ctrl-C, ``sweep cancel``, SIGKILL, a lost
    node): no finished trial is rerun and every trial keeps its one MLflow run. ``tracking_uri``: the sweep's
    MLflow server under a new address (the journal records the move; the sweep's runs must be there)."""
    sweep_dir = find_sweep(name_or_path)
    meta = read_meta(sweep_dir)
    # the recorded text is the spec as it ran (a --set's values in it); its overrides are kept for the note
    loaded = parse_spec(meta["spec_text"], Path(meta["spec_path"]) if meta["spec_path"] else None)
    loaded.overrides = tuple(meta.get("overrides") or ())
    _check_same_plan(loaded, sweep_dir)
    # a sweep whose driver is alive is refused here
    with DriverLock(sweep_dir, "resume") as lock, StopControl(sweep_dir, announce=progress) as stops:
        if tracking_uri is not None and tracking_uri != meta["tracking_uri"]:
            SweepTracker(sweep_dir).move_to(tracking_uri)
            meta["tracking_uri"] = tracking_uri
            write_meta(sweep_dir, meta)
        if "trials" not in meta:  # recorded by earlier code without the count (sweep list reads it)
            write_meta(sweep_dir, {**meta, "trials": loaded.plan.total})
        tune_env(loaded.plan.total)
        _start_tracking(loaded, sweep_dir, meta["tracking_uri"], verbose=verbose)
        restore = (sweep_dir / TUNE_DIR / "tuner.pkl").is_file()  # else the driver died before Tune started
        outcome = _drive(loaded, sweep_dir, address, faults, progress, verbose, stops, restore=restore)
        lock.finish(outcome.state, outcome.error)
    if outcome.usage_error is not None:
        raise outcome.usage_error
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


def _say(progress: bool, line: str) -> None:
    if progress:
        print(f"geoadapt sweep: {line}", file=sys.stderr, flush=True)


def _drive(loaded: LoadedSpec, sweep_dir: Path, address: str | None, faults: tuple[Fault, ...], progress: bool,
           verbose: bool, stops: StopControl, restore: bool) -> SweepOutcome:
    """Ray, the actors, the Tuner, with a stop honoured between each and inside Tune's loop (:mod:`.stops`); then
    the books are closed, whatever happened."""
    spec = loaded.spec
    start = time.perf_counter()
    owned = not ray.is_initialized()
    error: BaseException | None = None
    try:
        stops.check()
        where = address or _ray_address()
        _say(progress, f"joining Ray at {where}" if where else "starting Ray (in-process, 127.0.0.1)")
        init_ray(address, SweepTracker(sweep_dir).tracking_uri)
        stops.reinstall()
        quiet_ray(verbose)
        stops.check()
        ctx = sweep_context(loaded, sweep_dir, faults, read_meta(sweep_dir).get("cache_dir"))
        pool = start_actors(spec, ctx)  # noqa: F841 (held until the sweep ends)
        stops.check()
        if restore:
            tuner = restored_tuner(sweep_dir, spec, ctx, progress, stops)
        else:
            callback = TrackingCallback(str(sweep_dir), spec.objective, loaded.plan, progress=progress,
                                        outage_limit_s=spec.tracking.outage_limit_s,
                                        retry_max_s=spec.tracking.retry_max_s)
            tuner = new_tuner(loaded, sweep_dir, ctx, callback, stops)
        stops.check()
        _say(progress and restore, "resuming the sweep's trials")
        tuner.fit()
    except (StopRequested, KeyboardInterrupt):  # asked for (KeyboardInterrupt: asked twice, at once)
        pass
    except Exception as exc:  # the tracking callback gave up on the server where it could not stop Tune
        if not _caused_by(exc, TrackingOutage):
            error = exc
            if verbose and not isinstance(exc, UsageError):
                traceback.print_exc()  # the outcome keeps its first line only
    finally:
        with stops.held():
            if owned and ray.is_initialized():
                ray.shutdown()
    with stops.held():
        return _close_books(loaded, sweep_dir, stops, error, time.perf_counter() - start)


def _ray_address() -> str | None:
    return os.environ.get("RAY_ADDRESS") or None


def _caused_by(exc: BaseException, kind: type) -> bool:
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, kind):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def _close_books(loaded: LoadedSpec, sweep_dir: Path, stops: StopControl, error: BaseException | None, wall_s: float
                 ) -> SweepOutcome:
    """Runs left RUNNING become KILLED (a resume continues them), the parent gets a summary, its status and the
    outcome, and what the outbox holds is sent (waiting for an away server up to the outage limit, counted from
    when it went)."""
    spec = loaded.spec
    objective = spec.objective
    tracker = SweepTracker(sweep_dir, retry_max_s=spec.tracking.retry_max_s)
    tracker.pump(budget_s=60.0, force=True)
    tracker.kill_running()
    finished = failed = stopped = 0
    results: list[dict] = []  # the finished trials' sweep metric, for the best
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
        results.append({"metric": spec.metric, "value": record["metrics"].get(spec.metric), "trial": key,
                        "run_id": entry.get("run_id"), "name": entry["name"]})
    best = best_by_mode(results, lambda r: r["value"], objective.mode)
    total = loaded.plan.total
    state = "finished" if finished + failed >= total else stops.outcome()
    message = None
    if error is not None:
        state = "failed"
        text = str(error).strip()
        message = error.__class__.__name__ + (f": {text.splitlines()[0]}" if text else "")
    summary = {"sweep/trials_finished": finished, "sweep/trials_failed": failed, "sweep/trials_stopped": stopped}
    if best is not None:
        summary[f"best/{spec.metric}"] = best["value"]
    tracker.end_sweep(PARENT_STATUS[state], summary, tags={OUTCOME: state})
    outage = None
    limit = spec.tracking.outage_limit_s
    if tracker.pending and not tracker.outbox.settle(limit):
        box = tracker.outbox
        outage = (f"tracking server {tracker.tracking_uri} away for {box.outage_s:.0f} s (tracking.outage_limit_s "
                  f"{limit:g}): {len(box)} MLflow writes kept in {sweep_dir / OUTBOX_FILE} for `sweep resume`; "
                  f"last error: {box.last_error}")
        state = "interrupted" if state == "finished" else state
    return SweepOutcome(sweep_dir=sweep_dir, tracking_uri=tracker.tracking_uri, parent_run_id=tracker.parent_run_id,
                        total=total, finished=finished, failed=failed, stopped=stopped, state=state, best=best,
                        wall_s=wall_s, tracking_outage=outage, signal=stops.signal_name, error=message,
                        usage_error=error if isinstance(error, UsageError) else None,
                        runs={k: e.get("run_id") for k, e in tracker.state["trials"].items()})

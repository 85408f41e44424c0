"""The driver-side Tune callback: the only MLflow writer of a sweep, and the live progress view.

Tune pickles callbacks into the experiment state and gives the unpickled copy back on ``Tuner.restore``; this
callback therefore keeps only the sweep directory, the objective and the plan, and reads the trial -> run map
from disk in ``setup``, so a resumed sweep continues its runs instead of duplicating them. Whether to show
progress, and how long the tracking server may stay away, belong to the driver that runs it, not to the pickle:
:meth:`TrackingCallback.attach` sets them.

The hooks run on Tune's event loop, which waits for them: each reads what it needs of Tune's trial and hands the
MLflow writes to the callback's tracking thread (:mod:`.worker`), which makes them in order, buffering each run's
per-iteration metrics and sending them in one ``log_batch`` per run every few seconds. A finished trial's record
(``done/``) is still written on Tune's thread, before its MLflow writes are handed over, so a driver dying in
between replays it, or, if Tune's snapshot of the experiment already records the trial's end (Tune then runs it no
more), the resuming driver ends its run from that record at its first step. The experiment's end waits (bounded)
for the thread to finish.

When the tracking server is away, the tracker's writes queue in its outbox (:mod:`.outbox`) and the sweep goes
on; the tracking thread retries them (with the outbox's backoff). Once the server has been away for longer than
``outage_limit_s`` (the spec's ``tracking.outage_limit_s``), the callback stops the sweep as Ctrl-C does (Tune's
own stop signal: its state is saved, running trials are left for ``sweep resume``), and the queued writes stay on
disk for the driver that resumes it.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

from ray.tune import Callback

from geoadapt.mlflow import tags as run_tags
from geoadapt.stats import best_by_mode
from geoadapt.sweep.spec.entry import TrialEntry
from geoadapt.sweep.spec.model import OUTAGE_LIMIT_S, RETRY_MAX_S, Objective
from geoadapt.sweep.spec.plan import Plan
from geoadapt.sweep.tracking.directory import read_done, write_done
from geoadapt.sweep.tracking.mlflow_runs import MlflowWriter, SweepTracker
from geoadapt.sweep.tracking.params import sweep_env_keys, trial_record
from geoadapt.sweep.tracking.report import TrialReport
from geoadapt.sweep.tracking.worker import TrackerThread

_FLUSH_ROWS = 1000  # buffered metric rows sent at once (each run's in one log_batch) ...
_FLUSH_S = 5.0  # ... or once the oldest has waited this long
DRAIN_S = 300.0  # how long the experiment's end waits for the tracking thread
#: What each driver of a sweep spent inside this callback's hooks (Tune's event loop waits for them), written at
#: the experiment's end: ``geoadapt bench sweep`` reads it for the driver's share of the wall time.
DRIVER_TIME_FILE = "driver_time.json"


def _timed(hook):
    """Count the wall time of a Tune hook (on Tune's event-loop thread) in ``self.hook_s``."""
    name = hook.__name__

    def timed(self, *args: Any, **kwargs: Any) -> Any:
        start = time.perf_counter()
        try:
            return hook(self, *args, **kwargs)
        finally:
            calls, seconds = self.hook_s.get(name, (0, 0.0))
            self.hook_s[name] = (calls + 1, seconds + time.perf_counter() - start)

    timed.__name__, timed.__doc__ = name, hook.__doc__
    return timed


class TrackingOutage(Exception):
    """The tracking server stayed away past the sweep's limit (raised only where Tune's stop signal is not there)."""


def format_eta(seconds: float) -> str:
    seconds = max(0, round(seconds))
    hours, rest = divmod(seconds, 3600)
    return f"{hours}h{rest // 60:02d}m" if hours else f"{rest // 60}m{rest % 60:02d}s"


class TrackingCallback(Callback):
    """Per trial: one MLflow run (created or continued at start), per-iteration metrics batched with their step,
    final metrics, artifacts from the final checkpoint, status. Progress (with an ETA) on stderr."""

    def __init__(self, sweep_dir: str, objective: Objective, plan: Plan, progress: bool = True,
                 outage_limit_s: float = OUTAGE_LIMIT_S, retry_max_s: float = RETRY_MAX_S) -> None:
        self.sweep_dir = sweep_dir
        self.objective = objective
        self.plan = plan
        self.progress = progress
        self.outage_limit_s, self.retry_max_s = outage_limit_s, retry_max_s
        self._init_runtime()

    def _init_runtime(self) -> None:
        self._tracker: SweepTracker | None = None
        self._writers: dict[tuple[str, int | None], MlflowWriter] = {}  # by (trial key, seed index): the thread's
        self._worker: TrackerThread | None = None
        self._last_flush = time.monotonic()
        self._last_print = 0.0
        self._last_line = ""
        self._start: tuple[float, int] | None = None  # (time, trials done) when this driver first looked
        self._eta = ("", -1)  # (text, trials done when computed)
        self.stopped_for_outage = False
        self._keys: dict[str, frozenset[str]] | None = None
        self._settled = False  # the trials Tune restored as ended have been looked at (:meth:`_end_restored`)
        self.hook_s: dict[str, tuple[int, float]] = {}  # hook -> (calls, seconds) of this driver

    def __getstate__(self) -> dict:
        return {k: getattr(self, k) for k in ("sweep_dir", "objective", "plan", "progress", "outage_limit_s",
                                              "retry_max_s")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update({"outage_limit_s": OUTAGE_LIMIT_S, "retry_max_s": RETRY_MAX_S, **state})
        self._init_runtime()

    def attach(self, progress: bool, outage_limit_s: float | None = None, retry_max_s: float | None = None) -> None:
        """The running driver's choices (a restored callback carries the first driver's)."""
        self.progress = progress
        if outage_limit_s is not None:
            self.outage_limit_s = outage_limit_s
        if retry_max_s is not None:
            self.retry_max_s = retry_max_s

    def entry(self, trial: Any) -> TrialEntry:
        return TrialEntry.from_tune(trial.config, self.plan.trials)

    def key(self, trial: Any) -> str:
        return self.entry(trial).key_for(trial.trial_id)

    @property
    def tracker(self) -> SweepTracker:
        if self._tracker is None:
            self._tracker = SweepTracker(self.sweep_dir, retry_max_s=self.retry_max_s)
        return self._tracker

    def setup(self, **info: Any) -> None:
        self._tracker = SweepTracker(self.sweep_dir, retry_max_s=self.retry_max_s)  # the map on disk, not the pickle

    # -- the tracking thread ----------------------------------------------------------------------------------
    @property
    def worker(self) -> TrackerThread:
        if self._worker is None:
            self._worker = TrackerThread(self._tick)
        return self._worker

    def _submit(self, fn: Any, *args: Any) -> None:
        """Hand ``fn(*args)`` to the tracking thread (:mod:`.worker`), after raising what an earlier job raised."""
        worker = self.worker
        worker.raise_error()
        worker.submit(fn, *args)

    def _tick(self) -> None:
        """On the tracking thread, between jobs: send the metric rows buffered longest, retry the outbox."""
        rows = sum(map(len, self._writers.values()))
        if rows >= _FLUSH_ROWS or (rows and time.monotonic() - self._last_flush > _FLUSH_S):
            self._flush_now()
        self.tracker.pump()

    def _check_outage(self) -> None:
        """On Tune's thread: past the outage limit (the outbox still holding writes), stop the sweep."""
        outage_s = self.tracker.outage_s
        if self.stopped_for_outage or outage_s <= self.outage_limit_s:
            return
        self.stopped_for_outage = True
        if getattr(signal.getsignal(signal.SIGUSR1), "__name__", "") == "signal_interrupt_tune_run":
            os.kill(os.getpid(), signal.SIGUSR1)  # Tune's own graceful stop (as Ctrl-C)
        else:  # Tune runs outside the main thread: no stop signal to send
            raise TrackingOutage(f"tracking server away for {outage_s:.0f} s")

    def flush(self, key: str | None = None) -> None:
        """Send the buffered metric rows (of trial ``key``; None: all) and wait for the tracking thread to be done
        with everything handed to it so far (bounded by :data:`DRAIN_S`)."""
        self._submit(self._flush_now, key)
        if not self.worker.drain(DRAIN_S):
            print(f"geoadapt sweep: MLflow writes still running after {DRAIN_S:.0f} s", file=sys.stderr)
        self.worker.raise_error()

    # -- runs (each hook reads what it needs of Tune's trial, then hands the writes to the tracking thread) -------
    def _env_keys(self, entry: TrialEntry) -> dict[str, frozenset[str]]:
        """The ``env``/``eval_env`` keys every run of the sweep records (:mod:`.params`): the plan's, and under
        Optuna those of the trials this driver has seen."""
        if self._keys is None:
            self._keys = sweep_env_keys(self.plan.trials)
        seen = sweep_env_keys([entry])
        self._keys = {f: self._keys[f] | seen[f] for f in self._keys}
        return self._keys

    @_timed
    def on_trial_start(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        entry = self.entry(trial)
        self._submit(self._open_run, entry, entry.key_for(trial.trial_id), trial.trial_id)

    def _open_run(self, entry: TrialEntry, key: str, trial_id: str) -> None:
        config, defaulted = trial_record(entry, self._env_keys(entry))
        params = {**config, "trial_key": key}
        tags = {run_tags.TUNE_TRIAL_ID: trial_id, run_tags.DEFAULTED: ",".join(defaulted)}
        n = self.objective.seeds_per_trial
        if n > 1:
            seed0 = int(params["seed"])
            seeds = [seed0 + i for i in range(n)]
            params.update({"seeds": seeds, "seeds_per_trial": n, "seeds_aggregate": self.objective.aggregate})
            tags[run_tags.ROLE] = run_tags.Role.GROUP if self.objective.seed_runs else run_tags.Role.TRIAL
        self.tracker.start_trial(key, entry.name or key, params, tags=tags)
        if self.objective.seed_runs and n > 1:
            self.tracker.start_seeds(key, seeds, params)

    @_timed
    def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict, **info: Any) -> None:
        report = TrialReport.from_tune(result)
        if report.done or report.checkpoint_only:  # a checkpoint's report is no iteration's row
            return
        self._submit(self._rows, self.key(trial), report)

    def _rows(self, key: str, report: TrialReport) -> None:
        """Buffer a report's iteration rows; :meth:`_tick` sends each run's in one batch (``log_batch``)."""
        seed_runs = self.tracker.trial(key).get("seeds")
        for row in report.rows():
            self._writer(key, None).write(row.metrics, row.step)
            for index, metrics in (row.seeds or {}).items() if seed_runs else ():
                self._writer(key, int(index)).write({k: v for k, v in metrics.items() if "/" in k}, row.step)

    def _writer(self, key: str, seed: int | None) -> MlflowWriter:
        if (key, seed) not in self._writers:
            self._writers[(key, seed)] = MlflowWriter(self.tracker, key, seed)
        return self._writers[(key, seed)]

    def _flush_now(self, key: str | None = None) -> None:
        for k in [k for k in self._writers if key is None or k[0] == key]:
            self._writers.pop(k).close()
        if key is None:
            self._last_flush = time.monotonic()

    @_timed
    def on_trial_recover(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self._submit(self._recover, self.key(trial), str(trial.run_metadata.num_failures))

    def _recover(self, key: str, retries: str) -> None:
        self._flush_now(key)
        if self.tracker.trial(key) is not None:  # else it failed before it started (its node lost as it was placed)
            self.tracker.set_tag(key, run_tags.RETRIES, retries)

    @_timed
    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self._complete(trial, recorded=False)

    @_timed
    def on_step_begin(self, iteration: int, trials: list, **info: Any) -> None:
        if not self._settled:
            self._settled = True
            self._end_restored(trials)

    def _end_restored(self, trials: list) -> None:
        """Trials Tune restored as ended whose end the journal lacks (the driver before died after Tune's snapshot
        recorded it, before its tracking thread wrote it): Tune runs them no more, so their runs end here, from
        their ``done/`` record, else as stopped early (a stop leaves running trials RUNNING in the snapshot)."""
        journal = self.tracker.state["trials"]
        for trial in trials:
            if trial.status != "TERMINATED":
                continue
            key = self.key(trial)
            entry = journal.get(key)
            if entry is not None and entry["status"] in ("FINISHED", "FAILED"):
                continue
            if entry is None:  # its run was not even opened
                self._submit(self._open_run, self.entry(trial), key, trial.trial_id)
            self._complete(trial, recorded=True)

    def _complete(self, trial: Any, recorded: bool) -> None:
        """End a trial's run: from its ``done/`` record if it was written before (a replayed trial, or one
        ``recorded`` as ended by the driver before), else from Tune's last result, writing the record first."""
        key = self.key(trial)
        report = TrialReport.from_tune(trial.last_result or {})
        tags: dict[str, str] = {run_tags.RETRIES: str(trial.run_metadata.num_failures)}
        done = read_done(self.sweep_dir, key) if report.replayed or recorded else None
        if done is not None:  # finished before a resume
            final, artifacts, seed_finals = done["metrics"], done.get("artifacts"), done.get("seeds")
            info = done.get("info")
        else:
            final, seed_finals, info = report.metrics, report.seeds, report.info
            artifacts = None
            if trial.checkpoint is not None and Path(trial.checkpoint.path, "artifacts").is_dir():
                artifacts = str(Path(trial.checkpoint.path, "artifacts"))
            if report.done:  # recorded before MLflow (here, on Tune's thread): a driver dying in between replays it
                entry = self.entry(trial)
                write_done(self.sweep_dir, key, {"metrics": final, "artifacts": artifacts, "step": report.step,
                                                 "info": info, "config": entry.config, "name": entry.name,
                                                 "seeds": seed_finals})
            else:
                tags[run_tags.EARLY_STOPPED] = "true"
        tags.update(_info_tags(info or {}, final))
        self._submit(self._end, key, "FINISHED", final, seed_finals, artifacts, tags)

    def _end(self, key: str, status: str, final: dict | None, seed_finals: dict | None, artifacts: str | None,
             tags: dict[str, str]) -> None:
        self._flush_now(key)
        self.tracker.end_seeds(key, status, seed_finals)
        self.tracker.end_trial(key, status, final, artifacts_dir=artifacts, tags=tags)

    @_timed
    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        error = ""
        if trial.error_file and Path(trial.error_file).is_file():
            error = Path(trial.error_file).read_text()[-4000:]
        tags = {run_tags.ERROR: error or "trial failed", run_tags.RETRIES: str(trial.run_metadata.num_failures)}
        self._submit(self._end, self.key(trial), "FAILED", None, None, None, tags)

    def on_experiment_end(self, trials: list, **info: Any) -> None:
        """Wait (bounded) for the tracking thread to send what it was handed, then end it."""
        start = time.perf_counter()
        try:
            if self._worker is not None or self._writers:
                self._submit(self._flush_now)
                if not self.worker.stop(DRAIN_S):
                    print(f"geoadapt sweep: MLflow writes still running after {DRAIN_S:.0f} s; what the outbox "
                          "holds is sent by the end of the sweep or by `sweep resume`", file=sys.stderr)
                self.worker.raise_error()
        finally:
            self._print(trials, force=True)
            calls, seconds = self.hook_s.get("on_experiment_end", (0, 0.0))
            self.hook_s["on_experiment_end"] = (calls + 1, seconds + time.perf_counter() - start)
            self._write_driver_time()

    def _write_driver_time(self) -> None:
        """This driver's time in the hooks and in the tracking thread (``driver_time.json``, a record per driver)."""
        path = Path(self.sweep_dir, DRIVER_TIME_FILE)
        records = json.loads(path.read_text()) if path.is_file() else []
        hooks = {k: {"calls": n, "s": round(t, 4)} for k, (n, t) in sorted(self.hook_s.items())}
        worker = self._worker or TrackerThread()
        records.append({"hooks_s": round(sum(t for _, t in self.hook_s.values()), 4), "hooks": hooks,
                        "sender": {"sender_busy_s": round(worker.busy_s, 4), "sender_jobs": worker.jobs,
                                   "sender_by_job_s": {k: round(v, 3) for k, v in sorted(worker.by_job.items())}}})
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(records, indent=1))

    # -- progress -----------------------------------------------------------------------------------------------
    @_timed
    def on_step_end(self, iteration: int, trials: list, **info: Any) -> None:
        if self._worker is not None:
            self._worker.raise_error()
        self._check_outage()
        self._print(trials)

    def _print(self, trials: list, force: bool = False, now: float | None = None) -> None:
        if not self.progress:
            return
        now = time.monotonic() if now is None else now
        if not force and now - self._last_print < 1.0:
            return
        # done and failed as the run journal has them (what the outcome counts): Tune marks the trials it stops
        # on a stop TERMINATED too
        journal = self.tracker.state["trials"]
        counts = {"FINISHED": 0, "FAILED": 0}
        for entry in journal.values():
            counts[entry["status"]] = counts.get(entry["status"], 0) + 1
        running = sum(t.status == "RUNNING" for t in trials)
        finished = [(t.last_result or {}).get(self.objective.metric) for t in trials
                    if t.status == "TERMINATED" and (journal.get(self.key(t)) or {}).get("status") == "FINISHED"]
        best = best_by_mode(finished, lambda v: v, self.objective.mode)
        total = self.plan.total
        done = counts["FINISHED"] + counts["FAILED"]
        best_text = f"{best:.4g}" if best is not None else "-"
        line = (f"sweep: {counts['FINISHED']}/{total} done, {running} running, {counts['FAILED']} failed, best "
                f"{self.objective.metric} {best_text}{self._eta_text(now, done, total)}")
        if line == self._last_line and not (force and sys.stderr.isatty()):  # a tty's last line needs its newline
            return
        self._last_print = now
        self._last_line = line
        if sys.stderr.isatty():
            end = "\n" if force else ""
            print(f"\r{line}\033[K", end=end, file=sys.stderr, flush=True)
        else:
            print(line, file=sys.stderr, flush=True)

    def _eta_text(self, now: float, done: int, total: int) -> str:
        """``, ETA 3m05s``: the trials left at this driver's rate so far; recomputed when a trial ends (so that an
        unchanged sweep prints no new line)."""
        if self._start is None:
            self._start = (now, done)
        if done != self._eta[1]:
            t0, done0 = self._start
            left = total - done
            if left <= 0:
                text = ", ETA 0m00s"
            elif done > done0:
                text = f", ETA {format_eta((now - t0) / (done - done0) * left)}"
            else:
                text = ", ETA -"
            self._eta = (text, done)
        return self._eta[0]


def _info_tags(info: dict[str, Any], final: dict[str, float]) -> dict[str, str]:
    """``geoadapt.info.*`` from ``run_trial``'s info, ``geoadapt.diverged`` and ``geoadapt.nan_metrics``."""
    tags = {f"{run_tags.INFO_PREFIX}{k}": v if isinstance(v, str) else json.dumps(v) for k, v in info.items()}
    if info.get("diverged"):
        tags[run_tags.DIVERGED] = "true"
    if any(math.isnan(v) for v in final.values()):
        tags[run_tags.NAN_METRICS] = ",".join(k for k, v in final.items() if math.isnan(v))
    return tags

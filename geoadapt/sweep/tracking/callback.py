"""The driver-side Tune callback: the only MLflow writer of a sweep, and the live progress view.

Tune pickles callbacks into the experiment state and gives the unpickled copy back on ``Tuner.restore``; this
callback therefore keeps only the sweep directory, the objective and the plan, and reads the trial -> run map
from disk in ``setup``, so a resumed sweep continues its runs instead of duplicating them. Whether to show
progress, and how long the tracking server may stay away, belong to the driver that runs it, not to the pickle:
:meth:`TrackingCallback.attach` sets them.

When the tracking server is away, the tracker's writes queue in its outbox (:mod:`.outbox`) and the sweep goes
on; the callback retries them (with the outbox's backoff) at every Tune step. Once the server has been away for
longer than ``outage_limit_s`` (the spec's ``tracking.outage_limit_s``), the callback stops the sweep as Ctrl-C
does (Tune's own stop signal: its state is saved, running trials are left for ``sweep resume``), and the queued
writes stay on disk for the driver that resumes it.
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

from geoadapt.sweep.spec.entry import TrialEntry
from geoadapt.sweep.spec.model import OUTAGE_LIMIT_S, RETRY_MAX_S, Objective
from geoadapt.sweep.spec.plan import Plan
from geoadapt.sweep.tracking.directory import read_done, write_done
from geoadapt.sweep.tracking.mlflow_runs import MlflowWriter, SweepTracker
from geoadapt.sweep.tracking.report import TrialReport

_FLUSH_ROWS = 200
_FLUSH_S = 2.0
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
        self._writers: dict[tuple[str, int | None], MlflowWriter] = {}  # by (trial key, seed index)
        self._last_flush = time.monotonic()
        self._last_print = 0.0
        self._last_line = ""
        self._start: tuple[float, int] | None = None  # (time, trials done) when this driver first looked
        self._eta = ("", -1)  # (text, trials done when computed)
        self.stopped_for_outage = False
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

    # -- the outbox -----------------------------------------------------------------------------------------------
    def _pump(self) -> None:
        """Retry what the outbox holds (if its backoff allows); past the outage limit, stop the sweep."""
        tracker = self.tracker
        if tracker.pump() or self.stopped_for_outage:
            return
        if tracker.outbox.outage_s > self.outage_limit_s:
            self.stopped_for_outage = True
            if getattr(signal.getsignal(signal.SIGUSR1), "__name__", "") == "signal_interrupt_tune_run":
                os.kill(os.getpid(), signal.SIGUSR1)  # Tune's own graceful stop (as Ctrl-C)
            else:  # Tune runs outside the main thread: no stop signal to send
                raise TrackingOutage(f"tracking server away for {tracker.outbox.outage_s:.0f} s")

    # -- runs ---------------------------------------------------------------------------------------------------
    @_timed
    def on_trial_start(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        entry = self.entry(trial)
        key = entry.key_for(trial.trial_id)
        params = {**entry.params, "trial_key": key}
        tags = {"geoadapt.tune_trial_id": trial.trial_id, "geoadapt.defaulted": ",".join(entry.defaulted)}
        n = self.objective.seeds_per_trial
        if n > 1:
            seed0 = int(params["seed"])
            seeds = [seed0 + i for i in range(n)]
            params.update({"seeds": seeds, "seeds_per_trial": n, "seeds_aggregate": self.objective.aggregate})
            tags["geoadapt.role"] = "group" if self.objective.seed_runs else "trial"
        self.tracker.start_trial(key, entry.name or key, params, tags=tags)
        if self.objective.seed_runs and n > 1:
            self.tracker.start_seeds(key, seeds, params)

    @_timed
    def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict, **info: Any) -> None:
        report = TrialReport.from_tune(result)
        if report.done or report.checkpoint_only:  # a checkpoint's report is no iteration's row
            return
        key = self.key(trial)
        seed_runs = self.tracker.trial(key).get("seeds")
        for row in report.rows():
            self._writer(key, None).write(row.metrics, row.step)
            for index, metrics in (row.seeds or {}).items() if seed_runs else ():
                self._writer(key, int(index)).write({k: v for k, v in metrics.items() if "/" in k}, row.step)
        if sum(map(len, self._writers.values())) >= _FLUSH_ROWS or time.monotonic() - self._last_flush > _FLUSH_S:
            self.flush()

    def _writer(self, key: str, seed: int | None) -> MlflowWriter:
        if (key, seed) not in self._writers:
            self._writers[(key, seed)] = MlflowWriter(self.tracker, key, seed)
        return self._writers[(key, seed)]

    def flush(self, key: str | None = None) -> None:
        for k in [k for k in self._writers if key is None or k[0] == key]:
            self._writers.pop(k).close()
        self._last_flush = time.monotonic()

    @_timed
    def on_trial_recover(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        key = self.key(trial)
        self.flush(key)
        if self.tracker.trial(key) is not None:  # else it failed before it started (its node lost as it was placed)
            self.tracker.set_tag(key, "geoadapt.retries", str(trial.run_metadata.num_failures))

    @_timed
    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        key = self.key(trial)
        self.flush(key)
        report = TrialReport.from_tune(trial.last_result or {})
        tags: dict[str, str] = {"geoadapt.retries": str(trial.run_metadata.num_failures)}
        done = read_done(self.sweep_dir, key) if report.replayed else None
        if done is not None:  # finished before a resume
            final, artifacts, seed_finals, info = done["metrics"], done.get("artifacts"), done.get("seeds"), None
        else:
            final, seed_finals, info = report.metrics, report.seeds, report.info
            artifacts = None
            if trial.checkpoint is not None and Path(trial.checkpoint.path, "artifacts").is_dir():
                artifacts = str(Path(trial.checkpoint.path, "artifacts"))
            if report.done:  # recorded before MLflow: a driver dying in between replays it
                entry = self.entry(trial)
                write_done(self.sweep_dir, key, {"metrics": final, "artifacts": artifacts, "step": report.step,
                                                 "info": info, "config": entry.config, "name": entry.name,
                                                 "seeds": seed_finals})
            else:
                tags["geoadapt.early_stopped"] = "true"
        tags.update(_info_tags(info or {}, final))
        self.tracker.end_seeds(key, "FINISHED", seed_finals)
        self.tracker.end_trial(key, "FINISHED", final, artifacts_dir=artifacts, tags=tags)

    @_timed
    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        key = self.key(trial)
        self.flush(key)
        error = ""
        if trial.error_file and Path(trial.error_file).is_file():
            error = Path(trial.error_file).read_text()[-4000:]
        self.tracker.end_seeds(key, "FAILED")
        self.tracker.end_trial(key, "FAILED", tags={"geoadapt.error": error or "trial failed",
                                                   "geoadapt.retries": str(trial.run_metadata.num_failures)})

    def on_experiment_end(self, trials: list, **info: Any) -> None:
        start = time.perf_counter()
        self.flush()
        self._print(trials, force=True)
        calls, seconds = self.hook_s.get("on_experiment_end", (0, 0.0))
        self.hook_s["on_experiment_end"] = (calls + 1, seconds + time.perf_counter() - start)
        self._write_driver_time()

    def _write_driver_time(self) -> None:
        """This driver's time in the hooks (``driver_time.json``, one record per driver appended to a list)."""
        path = Path(self.sweep_dir, DRIVER_TIME_FILE)
        records = json.loads(path.read_text()) if path.is_file() else []
        hooks = {k: {"calls": n, "s": round(t, 4)} for k, (n, t) in sorted(self.hook_s.items())}
        records.append({"hooks_s": round(sum(t for _, t in self.hook_s.values()), 4), "hooks": hooks})
        path.write_text(json.dumps(records, indent=1))

    # -- progress -----------------------------------------------------------------------------------------------
    @_timed
    def on_step_end(self, iteration: int, trials: list, **info: Any) -> None:
        if time.monotonic() - self._last_flush > _FLUSH_S:
            self.flush()
        self._pump()
        self._print(trials)

    def _print(self, trials: list, force: bool = False, now: float | None = None) -> None:
        if not self.progress:
            return
        now = time.monotonic() if now is None else now
        if not force and now - self._last_print < 1.0:
            return
        counts = {"TERMINATED": 0, "RUNNING": 0, "ERROR": 0, "PENDING": 0, "PAUSED": 0}
        best = None
        for t in trials:
            counts[t.status] = counts.get(t.status, 0) + 1
            value = (t.last_result or {}).get(self.objective.metric) if t.status == "TERMINATED" else None
            if isinstance(value, int | float) and not math.isnan(value) and self.objective.better(value, best):
                best = value
        total = self.plan.total
        done = counts["TERMINATED"] + counts["ERROR"]
        best_text = f"{best:.4g}" if best is not None else "-"
        line = (f"sweep: {counts['TERMINATED']}/{total} done, {counts['RUNNING']} running, "
                f"{counts['ERROR']} failed, best {self.objective.metric} {best_text}{self._eta_text(now, done, total)}")
        if line == self._last_line and not force:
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
    tags = {f"geoadapt.info.{k}": v if isinstance(v, str) else json.dumps(v) for k, v in info.items()}
    if info.get("diverged"):
        tags["geoadapt.diverged"] = "true"
    if any(math.isnan(v) for v in final.values()):
        tags["geoadapt.nan_metrics"] = ",".join(k for k, v in final.items() if math.isnan(v))
    return tags

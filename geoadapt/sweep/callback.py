"""The driver-side Tune callback: the only MLflow writer of a sweep, and the live progress view.

Tune pickles callbacks into the experiment state and gives the unpickled copy back on ``Tuner.restore``; this
callback therefore keeps only the sweep directory and reads the trial -> run map from disk in ``setup``, so a
resumed sweep continues its runs instead of duplicating them.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from ray.tune import Callback

from geoadapt.sweep.trainable import DONE_DIR, payload
from geoadapt.tracking import SweepTracker

_FLUSH_ROWS = 200
_FLUSH_S = 2.0
_SKIP = {"step", "trial_done", "trial_replayed", "trial_info", "seed_rows", "seed_finals"}


def trial_key(trial: Any) -> str:
    return payload(trial.config).get("key") or trial.trial_id


def trial_metrics(result: dict[str, Any]) -> dict[str, float]:
    """The namespaced numeric metrics of a result (``eval/...``, ``train/...``), without Tune's own fields."""
    out = {}
    for k, v in result.items():
        if "/" in k and k not in _SKIP and not k.startswith("config/") and isinstance(v, int | float):
            out[k] = float(v)
    return out


class TrackingCallback(Callback):
    """Per trial: one MLflow run (created or continued at start), per-iteration metrics batched with their step,
    final metrics, artifacts from the final checkpoint, status. Progress on stderr."""

    def __init__(self, sweep_dir: str, metric: str, mode: str, total: int | None, progress: bool = True,
                 seeds_per_trial: int = 1, seed_runs: bool = False, aggregate: str = "mean") -> None:
        self.sweep_dir = sweep_dir
        self.metric = metric
        self.mode = mode
        self.total = total
        self.progress = progress
        self.seeds_per_trial = seeds_per_trial
        self.seed_runs = seed_runs  # a seed group: one MLflow run per seed under the trial's (group) run
        self.aggregate = aggregate
        self._init_runtime()

    def _init_runtime(self) -> None:
        self._tracker: SweepTracker | None = None
        self._rows: dict[tuple[str, int | None], list[tuple[str, float, int]]] = {}  # (trial key, seed index)
        self._last_flush = time.monotonic()
        self._last_print = 0.0
        self._last_line = ""

    def __getstate__(self) -> dict:
        return {k: getattr(self, k) for k in ("sweep_dir", "metric", "mode", "total", "progress", "seeds_per_trial",
                                              "seed_runs", "aggregate")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._init_runtime()

    @property
    def tracker(self) -> SweepTracker:
        if self._tracker is None:
            self._tracker = SweepTracker(self.sweep_dir)
        return self._tracker

    def setup(self, **info: Any) -> None:
        self._tracker = SweepTracker(self.sweep_dir)  # the map on disk, not the pickled past

    # -- runs ---------------------------------------------------------------------------------------------------
    def on_trial_start(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        entry = payload(trial.config)
        cfg = entry["trial"]
        name = entry.get("name") or trial_key(trial)
        from geoadapt.trial import TrialConfig

        config = TrialConfig.model_validate(cfg)  # params: the values used, the class's defaults filled in
        params = {**config.resolved(), "trial_key": trial_key(trial)}
        tags = {"geoadapt.tune_trial_id": trial.trial_id, "geoadapt.defaulted": ",".join(config.defaulted())}
        if self.seeds_per_trial > 1:
            seed0 = int(params["seed"])
            seeds = [seed0 + i for i in range(self.seeds_per_trial)]
            params.update({"seeds": seeds, "seeds_per_trial": self.seeds_per_trial, "seeds_aggregate": self.aggregate})
            tags["geoadapt.role"] = "group" if self.seed_runs else "trial"
        self.tracker.start_trial(trial_key(trial), name, params, tags=tags)
        if self.seed_runs and self.seeds_per_trial > 1:
            self.tracker.start_seeds(trial_key(trial), seeds, params)

    def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict, **info: Any) -> None:
        if result.get("trial_done"):
            return
        step = int(result.get("step", result.get("training_iteration", 0)))
        key = trial_key(trial)
        rows = self._rows.setdefault((key, None), [])
        rows.extend((k, v, step) for k, v in trial_metrics(result).items())
        if result.get("seed_rows") and self.tracker.trial(key).get("seeds"):
            for index, metrics in json.loads(result["seed_rows"]).items():
                self._rows.setdefault((key, int(index)), []).extend(
                    (k, float(v), step) for k, v in metrics.items() if "/" in k)
        if sum(map(len, self._rows.values())) >= _FLUSH_ROWS or time.monotonic() - self._last_flush > _FLUSH_S:
            self.flush()

    def flush(self, key: str | None = None) -> None:
        keys = [k for k in self._rows if key is None or k[0] == key]
        for k in keys:
            rows = self._rows.pop(k, [])
            if rows:
                self.tracker.log_steps(k[0], rows, seed=k[1])
        self._last_flush = time.monotonic()

    def on_trial_recover(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self.flush(trial_key(trial))
        self.tracker.client.set_tag(self.tracker.trial(trial_key(trial))["run_id"], "geoadapt.retries",
                                    str(trial.run_metadata.num_failures))

    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        key = trial_key(trial)
        self.flush(key)
        result = trial.last_result or {}
        done_path = Path(self.sweep_dir) / DONE_DIR / f"{key}.json"
        tags: dict[str, str] = {"geoadapt.retries": str(trial.run_metadata.num_failures)}
        seed_finals = json.loads(result["seed_finals"]) if result.get("seed_finals") else None
        if result.get("trial_replayed") and done_path.is_file():  # finished before a resume
            done = json.loads(done_path.read_text())
            final, artifacts, seed_finals = done["metrics"], done.get("artifacts"), done.get("seeds")
        else:
            final = trial_metrics(result)
            artifacts = None
            if trial.checkpoint is not None and Path(trial.checkpoint.path, "artifacts").is_dir():
                artifacts = str(Path(trial.checkpoint.path, "artifacts"))
            if result.get("trial_done"):  # recorded before MLflow: a driver dying in between replays it
                done_path.parent.mkdir(parents=True, exist_ok=True)
                tmp = done_path.with_name(f".{key}.tmp")
                tmp.write_text(json.dumps({"metrics": final, "artifacts": artifacts, "step": result.get("step", 0),
                                           "info": result.get("trial_info"), "config": payload(trial.config)["trial"],
                                           "name": payload(trial.config).get("name"), "seeds": seed_finals}))
                tmp.replace(done_path)
            else:
                tags["geoadapt.early_stopped"] = "true"
        trial_info = json.loads(result.get("trial_info") or "{}")
        tags.update({f"geoadapt.info.{k}": v if isinstance(v, str) else json.dumps(v) for k, v in trial_info.items()})
        if trial_info.get("diverged"):
            tags["geoadapt.diverged"] = "true"
        if any(math.isnan(v) for v in final.values()):
            tags["geoadapt.nan_metrics"] = ",".join(k for k, v in final.items() if math.isnan(v))
        self.tracker.end_seeds(key, "FINISHED", seed_finals)
        self.tracker.end_trial(key, "FINISHED", final, artifacts_dir=artifacts, tags=tags)

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        key = trial_key(trial)
        self.flush(key)
        error = ""
        if trial.error_file and Path(trial.error_file).is_file():
            error = Path(trial.error_file).read_text()[-4000:]
        self.tracker.end_seeds(key, "FAILED")
        self.tracker.end_trial(key, "FAILED", tags={"geoadapt.error": error or "trial failed",
                                                   "geoadapt.retries": str(trial.run_metadata.num_failures)})

    def on_experiment_end(self, trials: list, **info: Any) -> None:
        self.flush()
        self._print(trials, force=True)

    # -- progress -----------------------------------------------------------------------------------------------
    def on_step_end(self, iteration: int, trials: list, **info: Any) -> None:
        if time.monotonic() - self._last_flush > _FLUSH_S:
            self.flush()
        self._print(trials)

    def _print(self, trials: list, force: bool = False) -> None:
        if os.environ.get("GEOADAPT_SWEEP_PROGRESS", "1" if self.progress else "0") != "1":
            return
        now = time.monotonic()
        if not force and now - self._last_print < 1.0:
            return
        counts = {"TERMINATED": 0, "RUNNING": 0, "ERROR": 0, "PENDING": 0, "PAUSED": 0}
        best = None
        for t in trials:
            counts[t.status] = counts.get(t.status, 0) + 1
            value = (t.last_result or {}).get(self.metric) if t.status == "TERMINATED" else None
            if isinstance(value, int | float) and not math.isnan(value):
                if best is None or (value > best if self.mode == "max" else value < best):
                    best = value
        total = self.total if self.total is not None else len(trials)
        best_text = f"{best:.4g}" if best is not None else "-"
        line = (f"sweep: {counts['TERMINATED']}/{total} done, {counts['RUNNING']} running, "
                f"{counts['ERROR']} failed, best {self.metric} {best_text}")
        if line == self._last_line and not force:
            return
        self._last_print = now
        self._last_line = line
        if sys.stderr.isatty():
            end = "\n" if force else ""
            print(f"\r{line}\033[K", end=end, file=sys.stderr, flush=True)
        else:
            print(line, file=sys.stderr, flush=True)

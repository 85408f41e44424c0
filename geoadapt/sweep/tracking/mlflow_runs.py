"""The one MLflow seam: a parent run per sweep, exactly one child run per trial (and, for a seed-group trial,
exactly one grandchild run per seed under it), batched writes, and the sweep's saved view of MLflow's runs table
(an experiment tag, :mod:`geoadapt.mlflow.view`) written once, when the sweep starts.

Only the sweep driver writes (one writer per store: simpler and, measured here, faster than workers writing).
The trial -> run map lives in the sweep's directory, not only in memory, so that retries and ``sweep resume``
after a dead driver continue the same run instead of making a new one. It is an append-only journal
(``mlflow_runs.jsonl``: one JSON object a line, each the fields of the map that changed), so that recording a
change costs the same at the sweep's 2,000th trial as at its first; opening the map replays the journal (a line
cut short by a killed driver is dropped). Every run is created write-ahead: a token is journalled first and tags
the new run, so that a driver killed between MLflow creating the run and the journal recording it leaves a token
a resumed sweep finds the run by, instead of making a second one. Per-iteration metrics go through
``MlflowClient.log_batch`` (one value per call costs ~9 ms on the sqlite store here, a batch of 200 ~39 ms in all).

A tracking server that goes away does not stop the sweep: every write is an operation of the sweep's ordered
outbox (:mod:`.outbox`), sent at once while the server answers, queued (in memory and in ``outbox.jsonl``) and
retried with capped backoff while it does not. The map records what was asked for (a trial FINISHED, its last
logged step) when the write is queued, not when it arrives; a run whose creation is still queued has no
``run_id`` in the map yet, and the operations behind it name it by its place in the map, resolved when they are
sent. Nothing is dropped: per-iteration metrics queued during an outage are sent when the server is back, by
this driver or, if the sweep stopped first (``tracking.outage_limit_s``), by ``sweep resume``, which sends the
queue left on disk before anything else.

Tracking URI, first given wins: ``--tracking-uri``, the spec's ``tracking.uri``, ``MLFLOW_TRACKING_URI``, else the
embedded default: ``sqlite:///<cwd>/mlflow.db`` with artifacts in ``<cwd>/mlartifacts/<experiment>``.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from mlflow.tracking import MlflowClient

from geoadapt.artifacts import DATASET_FILE, MODEL_FILE
from geoadapt.errors import UsageError
from geoadapt.mlflow.run_config import RUN_CONFIG_PARAM, encode_run_config, flatten_params
from geoadapt.mlflow.stores import require_store
from geoadapt.mlflow.tags import (
    CODE_VERSION,
    GROUP_RUN_ID_PARAM,
    NOTE,
    PARENT_RUN_ID,
    ROLE,
    SEED_INDEX,
    SEED_INDEX_PARAM,
    SPEC_HASH,
    SWEEP,
    SWEEP_RUN_ID,
    TRIAL_KEY,
    VIEW_KEY,
    Role,
    view_key,
)
from geoadapt.mlflow.view import RunsView, fits, installed_ui_supported
from geoadapt.sweep.tracking.journal import RUN_JOURNAL, read_run_map, replay
from geoadapt.sweep.tracking.tracker_core import Ref, TrackerCore, _read_dataset
from geoadapt.version import code_version

_BATCH = 1000  # MLflow's limit on metrics per log_batch call
__all__ = ["RUN_JOURNAL", "MlflowWriter", "SweepTracker", "flatten_params", "read_run_map", "replay"]


def trial_params(config: Mapping[str, Any]) -> dict[str, str]:
    """A trial (or seed) run's params: its config flattened, and the config once as JSON (``run_config``:
    :mod:`geoadapt.mlflow.run_config`) when it fits in a param."""
    encoded = encode_run_config(config)
    return {**flatten_params(config), **({RUN_CONFIG_PARAM: encoded} if encoded is not None else {})}


class MlflowWriter:
    """The sweep's MLflow writer (a :class:`geoadapt.metrics.MetricsWriter`) for one trial run, or one seed run of a
    seed group: rows are buffered and written in batches (``log_batch``, about 45x cheaper than one call per value)
    by :meth:`flush` and :meth:`close`; the tracker skips steps a resumed run already has."""

    def __init__(self, tracker: SweepTracker, key: str, seed: int | None = None) -> None:
        self.tracker, self.key, self.seed = tracker, key, seed
        self.rows: list[tuple[str, float, int]] = []

    def __len__(self) -> int:
        return len(self.rows)

    def write(self, metrics: Mapping[str, float], step: int) -> None:
        self.rows.extend((k, float(v), int(step)) for k, v in metrics.items())

    def flush(self) -> None:
        rows, self.rows = self.rows, []
        if rows:
            self.tracker.log_steps(self.key, rows, seed=self.seed)

    close = flush


class SweepTracker(TrackerCore):
    """MLflow runs of one sweep, keyed by stable trial keys, with the map persisted in ``sweep_dir`` (the runs' map,
    outbox and operations: :class:`~.tracker_core.TrackerCore`): the sweep's parent run, a run per trial and per
    seed of a seed group, their metrics, artifacts and ends."""

    def move_to(self, tracking_uri: str) -> None:
        """The sweep's MLflow server under a new URI (it moved): checked to hold the sweep's parent run, then
        recorded in the journal (the old URI beside the new one), so that every later driver tracks there."""
        old = self.tracking_uri
        if tracking_uri == old:
            return
        parent = self.state["parent_run_id"]
        if parent is not None:
            require_store(tracking_uri)
            try:
                MlflowClient(tracking_uri=tracking_uri).get_run(parent)
            except Exception as exc:  # unreachable, or not the server that holds this sweep
                first = str(exc).strip().splitlines()[0] if str(exc).strip() else exc.__class__.__name__
                raise UsageError(f"--tracking-uri {tracking_uri}: the sweep's parent run {parent} (tracked at {old}) "
                                 f"is not there: {first[:300]}") from None
        self._note(tracking_uri=tracking_uri, tracking_moved={"from": old, "to": tracking_uri, "at": time.time()})
        self._client = None

    # -- the sweep's parent run -------------------------------------------------------------------------------
    @property
    def parent_run_id(self) -> str | None:
        return self.state["parent_run_id"]

    def start_sweep(self, name: str, spec_text: str, spec_hash: str, params: Mapping[str, Any],
                    tags: Mapping[str, str] | None = None, note: str | None = None, view: RunsView | None = None
                    ) -> str | None:
        """Create the parent run (once: a resumed sweep continues it) with the spec as an artifact, ``note``
        (markdown) as the run's description in the UI and ``view`` as the sweep's saved view of the runs table
        (:mod:`geoadapt.mlflow.view`; only under the MLflow versions whose UI it is known to open in), under a share
        key of its own that the parent run records (:data:`~geoadapt.mlflow.tags.VIEW_KEY`)."""
        if self.state["parent_run_id"] is not None or self._creating(None):
            self._put("update_run", None, status="RUNNING")
            return self.state["parent_run_id"]
        now_ms = int(time.time() * 1000)
        key = view_key(now_ms, uuid.uuid4().hex) if view is not None and installed_ui_supported() and fits(view) \
            else None
        tags = {SWEEP: name, SPEC_HASH: spec_hash, CODE_VERSION: code_version().label, ROLE: Role.SWEEP,
                **({NOTE: note[:5000]} if note else {}), **({VIEW_KEY: key} if key else {}), **(tags or {})}
        self._create_run(None, name, tags)
        self._log_params(None, flatten_params(params))
        self._put("log_text", None, text=spec_text, path="spec.yaml")
        self._put("bind_sweep", None)
        if key is not None:  # after the parent is bound: the view filters on its run id
            self._put("save_view", None, key=key, view=view.as_dict(), created_ms=now_ms)
        return self.state["parent_run_id"]

    def end_sweep(self, status: str, summary: Mapping[str, float] | None = None,
                  tags: Mapping[str, str] | None = None) -> None:
        if self.state["parent_run_id"] is None and not self._creating(None):
            return
        if summary:
            self.log_final(None, summary)
        for name, value in (tags or {}).items():
            self._put("set_tag", None, key=name, value=value)
        self._put("set_terminated", None, status=status, end_ms=int(time.time() * 1000))

    # -- trials -----------------------------------------------------------------------------------------------
    def trial(self, key: str) -> dict | None:
        return self.state["trials"].get(key)

    def _exists(self, ref: Ref) -> bool:
        """The run of ``ref`` was created (its id is in the map) or its creation is queued."""
        return self._known_run(ref) is not None or self._creating(ref)

    def start_trial(self, key: str, name: str, params: Mapping[str, Any], tags: Mapping[str, str] | None = None
                    ) -> str | None:
        """The run of trial ``key``: created once, continued (status RUNNING again) on a retry or resume. Returns
        its id (``None`` while its creation is queued)."""
        entry = self.state["trials"].get(key)
        if entry is not None and self._exists(key):
            if entry["status"] != "FINISHED":
                self._put("update_run", key, status="RUNNING")
                self._note(key, status="RUNNING")
            return self._known_run(key)
        all_tags = {TRIAL_KEY: key, ROLE: Role.TRIAL, **(tags or {})}
        if entry is None:
            self._note(key, name=name, status="RUNNING", last_step=-1)
        elif entry["status"] != "RUNNING":
            self._note(key, status="RUNNING")
        self._create_run(key, name, all_tags, {PARENT_RUN_ID: None})
        self._log_params(key, trial_params(params))
        return self._known_run(key)

    def _entry(self, key: str, seed: int | str | None = None) -> dict:
        entry = self.state["trials"][key]
        return entry if seed is None else entry["seeds"][str(seed)]

    @staticmethod
    def _ref(key: str, seed: int | str | None) -> Ref:
        return key if seed is None else [key, str(seed)]

    def start_seeds(self, key: str, seeds: list[int], params: Mapping[str, Any]) -> list[str | None]:
        """The seed runs of seed-group trial ``key``, children of its group run: created once each (recorded in
        the run map before their params), continued on a retry or resume. Each carries the group's params with
        its own ``seed`` and ``seed_index``."""
        group = self.state["trials"][key]
        ids = []
        for i, seed in enumerate(seeds):
            ref = self._ref(key, i)
            entry = group.get("seeds", {}).get(str(i))
            if entry is None or not self._exists(ref):
                tags = {TRIAL_KEY: key, ROLE: Role.SEED, SEED_INDEX: str(i)}
                if entry is None:
                    self._note(key, i, seed=seed, status="RUNNING", last_step=-1)
                self._create_run(ref, f"{group['name']}-seed{seed}", tags,
                                 {PARENT_RUN_ID: key, SWEEP_RUN_ID: None})
                self._log_params(ref, trial_params({**params, "seed": seed, SEED_INDEX_PARAM: i}),
                                 {GROUP_RUN_ID_PARAM: key})
            elif entry["status"] != "FINISHED":
                self._put("update_run", ref, status="RUNNING")
                self._note(key, i, status="RUNNING")
            ids.append(self._known_run(ref))
        return ids

    def end_seeds(self, key: str, status: str, finals: Mapping[str, Mapping[str, float]] | None = None) -> None:
        """Final metrics (by seed index) and the terminal status of a group's unfinished seed runs."""
        for index, entry in self.state["trials"][key].get("seeds", {}).items():
            if entry["status"] == "FINISHED":
                continue
            metrics = (finals or {}).get(index)
            self._end(key, index, "FINISHED" if status == "FINISHED" and metrics is not None else status, metrics)

    def _now(self) -> int:
        """Milliseconds since the epoch, strictly later at every call: MLflow keys a metric value by (timestamp,
        step, value), so a final value equal to the last iteration's, written in the same millisecond, would merge
        with it instead of standing as the run's latest value."""
        self._last_ms = max(int(time.time() * 1000), getattr(self, "_last_ms", 0) + 1)
        return self._last_ms

    def log_steps(self, key: str, rows: Iterable[tuple[str, float, int]], seed: int | None = None) -> int:
        """Per-iteration metrics ``(name, value, step)`` in batches (of the seed run ``seed`` of a group when
        given); steps already logged (a retried or resumed trial reports them again) are skipped. Returns how
        many values were written (or queued)."""
        entry = self._entry(key, seed)
        last = entry["last_step"]
        now = self._now()
        metrics = [[k, float(v), now, int(s)] for k, v, s in rows if s > last]
        for i in range(0, len(metrics), _BATCH):
            self._put("log_batch", self._ref(key, seed), metrics=metrics[i:i + _BATCH])
        if metrics:
            self._note(key, seed, last_step=max(m[3] for m in metrics))
        return len(metrics)

    def log_final(self, ref: Ref, metrics: Mapping[str, float], step: int = 0) -> None:
        now = self._now()
        rows = [[k, float(v), now, step] for k, v in metrics.items() if isinstance(v, (int, float))]
        for i in range(0, len(rows), _BATCH):
            self._put("log_batch", ref, metrics=rows[i:i + _BATCH])

    def set_tag(self, key: str, name: str, value: str) -> None:
        """A tag on trial ``key``'s run."""
        self._put("set_tag", key, key=name, value=value)

    def end_trial(self, key: str, status: str, metrics: Mapping[str, float] | None = None,
                  artifacts_dir: str | Path | None = None, tags: Mapping[str, str] | None = None) -> None:
        """Final metrics, artifacts and the terminal status, once: a finished run is left as it is."""
        entry = self.state["trials"][key]
        if entry["status"] == "FINISHED":
            return
        self._end(key, None, status, metrics, artifacts_dir, tags)

    def _end(self, key: str, seed_index: str | None, status: str, metrics: Mapping[str, float] | None = None,
             artifacts_dir: str | Path | None = None, tags: Mapping[str, str] | None = None) -> None:
        entry = self._entry(key, seed_index)
        ref = self._ref(key, seed_index)
        now = self._now()
        step = max(entry["last_step"], 0)
        rows = [[k, float(v), now, step] for k, v in (metrics or {}).items() if isinstance(v, (int, float))]
        tag_rows = [[k, str(v)[:5000]] for k, v in (tags or {}).items()]
        for i in range(0, max(len(rows), 1), _BATCH - 100):  # one call for metrics and tags (<= 1000 entities)
            batch_tags = tag_rows if i == 0 else []
            if rows[i:i + _BATCH - 100] or batch_tags:
                self._put("log_batch", ref, metrics=rows[i:i + _BATCH - 100], tags=batch_tags)
        if artifacts_dir is not None and Path(artifacts_dir).is_dir() and any(Path(artifacts_dir).iterdir()):
            self._put("log_artifacts", ref, dir=str(artifacts_dir))
            dataset = _read_dataset(Path(artifacts_dir) / DATASET_FILE)
            if dataset is not None:
                self._put("log_inputs", ref, dataset=dataset)
            if (Path(artifacts_dir) / MODEL_FILE).is_file():  # after the final metrics, which it links
                self._put("log_model", ref, dir=str(artifacts_dir), step=step, metrics=rows)
        self._put("set_terminated", ref, status=status, end_ms=int(time.time() * 1000))
        self._note(key, seed_index, status=status)

    def kill_running(self, keep: Iterable[str] = ()) -> list[str]:
        """Mark runs left RUNNING (by a dead or interrupted driver) as KILLED, except those about to continue."""
        keep = set(keep)
        killed = []
        end_ms = int(time.time() * 1000)
        for key, entry in list(self.state["trials"].items()):
            if key in keep:
                continue
            for index, seed_entry in list(entry.get("seeds", {}).items()):
                if seed_entry["status"] == "RUNNING":
                    if self._exists([key, index]):
                        self._put("set_terminated", [key, index], status="KILLED", end_ms=end_ms)
                    self._note(key, index, status="KILLED")
            if entry["status"] == "RUNNING":
                if self._exists(key):
                    self._put("set_terminated", key, status="KILLED", end_ms=end_ms)
                self._note(key, status="KILLED")
                killed.append(key)
        return killed

"""The one MLflow seam: a parent run per sweep, exactly one child run per trial (and, for a seed-group trial,
exactly one grandchild run per seed under it), batched writes.

Only the sweep driver writes (one writer per store: simpler and, measured here, faster than workers writing).
The trial -> run map lives in the sweep's directory, not only in memory, so that retries and ``sweep resume``
after a dead driver continue the same run instead of making a new one. It is an append-only journal
(``mlflow_runs.jsonl``: one JSON object a line, each the fields of the map that changed), so that recording a
change costs the same at the sweep's 2,000th trial as at its first; opening the map replays the journal (a line
cut short by a killed driver is dropped). Every run is created write-ahead: a token is journalled first and tags
the new run, so that a driver killed between MLflow creating the run and the journal recording it leaves a token
a resumed sweep finds the run by, instead of making a second one. Per-iteration metrics go through
``MlflowClient.log_batch`` (one value per call costs ~9 ms on the sqlite store here, a batch of 200 ~39 ms in all).

Tracking URI, first given wins: ``--tracking-uri``, the spec's ``tracking.uri``, ``MLFLOW_TRACKING_URI``, else the
embedded default: ``sqlite:///<cwd>/mlflow.db`` with artifacts in ``<cwd>/mlartifacts/<experiment>``.
"""

from __future__ import annotations

import json
import os
import time
import uuid
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from mlflow.entities import Metric, Param, RunTag, ViewType
from mlflow.tracking import MlflowClient

from geoadapt.errors import UsageError
from geoadapt.sweep.tracking.journal import RUN_JOURNAL, _apply, read_run_map, replay
from geoadapt.version import code_version

_BATCH = 1000  # MLflow's limit on metrics per log_batch call
_PARAM_BATCH = 100  # and on params per call
TOKEN_TAG = "geoadapt.create_token"
__all__ = ["RUN_JOURNAL", "MlflowWriter", "SweepTracker", "flatten_params", "read_run_map", "replay",
           "resolve_tracking_uri"]


def resolve_tracking_uri(cli_uri: str | None = None, spec_uri: str | None = None, cwd: Path | None = None) -> str:
    """``--tracking-uri``, then the spec, then ``MLFLOW_TRACKING_URI``, then the embedded sqlite store."""
    uri = cli_uri or spec_uri or os.environ.get("MLFLOW_TRACKING_URI")
    if uri:
        return uri
    return f"sqlite:///{(cwd or Path.cwd()).resolve() / 'mlflow.db'}"


def local_store(uri: str) -> Path | None:
    """The file a sqlite URI names, or the directory of a ``file:`` (or plain path) store; None for a server."""
    if uri.startswith("sqlite:///"):
        return Path(uri[len("sqlite:///"):])
    if uri.startswith("file:"):
        return Path(uri[len("file://"):] if uri.startswith("file://") else uri[len("file:"):])
    if "://" not in uri:
        return Path(uri)
    return None


def require_store(uri: str, flag: str = "--tracking-uri") -> None:
    """Refuse to read from a local store that does not exist: MLflow would create an empty one to find nothing in."""
    path = local_store(uri)
    if path is not None and not path.exists():
        raise UsageError(f"{flag} {uri}: no MLflow store at {path} (nothing is tracked there)")


def _artifact_location(uri: str, experiment: str) -> str | None:
    """Where a new experiment keeps artifacts: next to a sqlite file; the server's choice over HTTP."""
    if uri.startswith("sqlite:///"):
        db = Path(uri[len("sqlite:///"):])
        return (db.parent / "mlartifacts" / experiment).resolve().as_uri()
    if uri.startswith("file:") or "://" not in uri:
        return None
    return None


def flatten_params(config: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Every config field as an MLflow param; nested dicts (``optim``) as ``optim.lr``."""
    out: dict[str, str] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            if not value:
                out[name] = "{}"
            out.update(flatten_params(value, f"{name}."))
        elif isinstance(value, (tuple, list)):
            out[name] = ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)
        else:
            out[name] = str(value)
    return out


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


class SweepTracker:
    """MLflow runs of one sweep, keyed by stable trial keys, with the map persisted in ``sweep_dir``."""

    def __init__(self, sweep_dir: str | Path, tracking_uri: str | None = None, experiment: str | None = None) -> None:
        self.sweep_dir = Path(sweep_dir)
        self.map_path = self.sweep_dir / RUN_JOURNAL
        if self.map_path.is_file():
            self.state = replay(self.map_path)
            if tracking_uri is not None and tracking_uri != self.state["tracking_uri"]:
                raise UsageError(f"{self.map_path}: this sweep tracks to {self.state['tracking_uri']}, "
                                 f"not {tracking_uri}")
        else:
            if tracking_uri is None or experiment is None:
                raise UsageError(f"{self.map_path}: no MLflow run map (not a sweep directory?)")
            self.state = {"tracking_uri": tracking_uri, "experiment": experiment, "experiment_id": None,
                          "parent_run_id": None, "trials": {}}
        self._client = None

    # -- plumbing ---------------------------------------------------------------------------------------------
    @property
    def tracking_uri(self) -> str:
        return self.state["tracking_uri"]

    @property
    def client(self):
        if self._client is None:
            self._client = MlflowClient(tracking_uri=self.tracking_uri)
        return self._client

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_client": None}

    def _note(self, key: str | None = None, seed_index: int | str | None = None, **fields: Any) -> None:
        """Apply a change to the map and append it to the journal (the first change writes the sweep's fields)."""
        record = {**({"trial": key} if key is not None else {}),
                  **({"seed_index": str(seed_index)} if seed_index is not None else {}), **fields}
        _apply(self.state, record)
        lines = []
        if not self.map_path.is_file():
            self.sweep_dir.mkdir(parents=True, exist_ok=True)
            lines.append({k: v for k, v in self.state.items() if k not in ("trials", "intents")})
        lines.append(record)
        with open(self.map_path, "a", encoding="utf-8") as f:
            f.write("".join(json.dumps(line, sort_keys=True) + "\n" for line in lines))

    def _experiment_id(self) -> str:
        if self.state["experiment_id"] is None:
            name = self.state["experiment"]
            exp = self.client.get_experiment_by_name(name)
            if exp is None:
                exp_id = self.client.create_experiment(name, artifact_location=_artifact_location(
                    self.tracking_uri, name))
            else:
                exp_id = exp.experiment_id
            self._note(experiment_id=exp_id)
        return self.state["experiment_id"]

    def _create_run(self, intent: str, run_name: str, tags: Mapping[str, str]) -> str:
        """Create a run exactly once across driver deaths: journal a token, then create the run tagged with it; if
        the journal already holds a token for ``intent`` (a driver died after writing it), the run it tags, if
        MLflow made one, is the run."""
        token = self.state.get("intents", {}).get(intent)
        if token is not None:
            found = self.client.search_runs([self._experiment_id()], f"tags.`{TOKEN_TAG}` = '{token}'",
                                            run_view_type=ViewType.ALL, max_results=1)
            if found:
                return found[0].info.run_id
        else:
            token = uuid.uuid4().hex
            self._note(intent=intent, token=token)
        run = self.client.create_run(self._experiment_id(), run_name=run_name, tags={**tags, TOKEN_TAG: token})
        return run.info.run_id

    def _log_params(self, run_id: str, params: Mapping[str, str]) -> None:
        items = [Param(k, str(v)[:6000]) for k, v in params.items()]
        for i in range(0, len(items), _PARAM_BATCH):
            self.client.log_batch(run_id, params=items[i:i + _PARAM_BATCH])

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
                    tags: Mapping[str, str] | None = None) -> str:
        """Create the parent run (once: a resumed sweep continues it) with the spec as an artifact."""
        if self.state["parent_run_id"] is not None:
            self.client.update_run(self.state["parent_run_id"], status="RUNNING")
            return self.state["parent_run_id"]
        tags = {"geoadapt.sweep": name, "geoadapt.spec_hash": spec_hash, "geoadapt.code_version": code_version().label,
                "geoadapt.role": "sweep", **(tags or {})}
        run_id = self._create_run("sweep", name, tags)
        self._log_params(run_id, flatten_params(params))
        self.client.log_text(run_id, spec_text, "spec.yaml")
        self._note(parent_run_id=run_id)
        return run_id

    def end_sweep(self, status: str, summary: Mapping[str, float] | None = None) -> None:
        run_id = self.state["parent_run_id"]
        if run_id is None:
            return
        if summary:
            self.log_final(run_id, summary)
        self.client.set_terminated(run_id, status=status)

    # -- trials -----------------------------------------------------------------------------------------------
    def trial(self, key: str) -> dict | None:
        return self.state["trials"].get(key)

    def start_trial(self, key: str, name: str, params: Mapping[str, Any], tags: Mapping[str, str] | None = None) -> str:
        """The run of trial ``key``: created once, continued (status RUNNING again) on a retry or resume."""
        entry = self.state["trials"].get(key)
        if entry is not None:
            if entry["status"] != "FINISHED":
                self.client.update_run(entry["run_id"], status="RUNNING")
                self._note(key, status="RUNNING")
            return entry["run_id"]
        all_tags = {"mlflow.parentRunId": self.state["parent_run_id"], "geoadapt.trial_key": key,
                    "geoadapt.role": "trial", **(tags or {})}
        run_id = self._create_run(key, name, all_tags)
        # record the run before anything else can fail, so that no retry ever makes a second one
        self._note(key, run_id=run_id, name=name, status="RUNNING", last_step=-1)
        self._log_params(run_id, flatten_params(params))
        return run_id

    def _entry(self, key: str, seed: int | str | None = None) -> dict:
        entry = self.state["trials"][key]
        return entry if seed is None else entry["seeds"][str(seed)]

    def start_seeds(self, key: str, seeds: list[int], params: Mapping[str, Any]) -> list[str]:
        """The seed runs of seed-group trial ``key``, children of its group run: created once each (recorded in
        the run map before their params), continued on a retry or resume. Each carries the group's params with
        its own ``seed`` and ``seed_index``."""
        group = self.state["trials"][key]
        runs = group.setdefault("seeds", {})
        ids = []
        for i, seed in enumerate(seeds):
            entry = runs.get(str(i))
            if entry is None:
                tags = {"mlflow.parentRunId": group["run_id"], "geoadapt.trial_key": key, "geoadapt.role": "seed",
                        "geoadapt.seed_index": str(i), "geoadapt.sweep_run_id": self.state["parent_run_id"]}
                run_id = self._create_run(f"{key}#seed{i}", f"{group['name']}-seed{seed}", tags)
                self._note(key, i, run_id=run_id, seed=seed, status="RUNNING", last_step=-1)
                entry = runs[str(i)]
                self._log_params(entry["run_id"], flatten_params({**params, "seed": seed, "seed_index": i,
                                                                  "group_run_id": group["run_id"]}))
            elif entry["status"] != "FINISHED":
                self.client.update_run(entry["run_id"], status="RUNNING")
                self._note(key, i, status="RUNNING")
            ids.append(entry["run_id"])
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
        many values were written."""
        entry = self._entry(key, seed)
        last = entry["last_step"]
        now = self._now()
        metrics = [Metric(k, float(v), now, int(s)) for k, v, s in rows if s > last]
        for i in range(0, len(metrics), _BATCH):
            self.client.log_batch(entry["run_id"], metrics=metrics[i:i + _BATCH])
        if metrics:
            self._note(key, seed, last_step=max(m.step for m in metrics))
        return len(metrics)

    def log_final(self, run_id: str, metrics: Mapping[str, float], step: int = 0) -> None:
        now = self._now()
        rows = [Metric(k, float(v), now, step) for k, v in metrics.items() if isinstance(v, (int, float))]
        for i in range(0, len(rows), _BATCH):
            self.client.log_batch(run_id, metrics=rows[i:i + _BATCH])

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
        run_id = entry["run_id"]
        now = self._now()
        step = max(entry["last_step"], 0)
        rows = [Metric(k, float(v), now, step) for k, v in (metrics or {}).items() if isinstance(v, (int, float))]
        tag_rows = [RunTag(k, str(v)[:5000]) for k, v in (tags or {}).items()]
        for i in range(0, max(len(rows), 1), _BATCH - 100):  # one call for metrics and tags (<= 1000 entities)
            batch_tags = tag_rows if i == 0 else []
            if rows[i:i + _BATCH - 100] or batch_tags:
                self.client.log_batch(run_id, metrics=rows[i:i + _BATCH - 100], tags=batch_tags)
        if artifacts_dir is not None and Path(artifacts_dir).is_dir() and any(Path(artifacts_dir).iterdir()):
            self.client.log_artifacts(run_id, str(artifacts_dir))
        self.client.set_terminated(run_id, status=status)
        self._note(key, seed_index, status=status)

    def kill_running(self, keep: Iterable[str] = ()) -> list[str]:
        """Mark runs left RUNNING (by a dead or interrupted driver) as KILLED, except those about to continue."""
        keep = set(keep)
        killed = []
        for key, entry in list(self.state["trials"].items()):
            if key in keep:
                continue
            for index, seed_entry in list(entry.get("seeds", {}).items()):
                if seed_entry["status"] == "RUNNING":
                    self.client.set_terminated(seed_entry["run_id"], status="KILLED")
                    self._note(key, index, status="KILLED")
            if entry["status"] == "RUNNING":
                self.client.set_terminated(entry["run_id"], status="KILLED")
                self._note(key, status="KILLED")
                killed.append(key)
        return killed

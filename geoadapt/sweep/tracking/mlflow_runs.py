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

import json
import os
import sys
import time
import uuid
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from mlflow.entities import Dataset, DatasetInput, InputTag, Metric, Param, RunTag, ViewType
from mlflow.tracking import MlflowClient
from mlflow.utils.mlflow_tags import MLFLOW_DATASET_CONTEXT

from geoadapt.artifacts import DATASET_FILE, MODEL_FILE
from geoadapt.errors import UsageError
from geoadapt.mlflow.model import dataset_entity, log_trial_model
from geoadapt.sweep.tracking.journal import RUN_JOURNAL, _apply, read_run_map, replay
from geoadapt.sweep.tracking.outbox import OUTBOX_FILE, Outbox, drop_cut_line
from geoadapt.version import code_version

_BATCH = 1000  # MLflow's limit on metrics per log_batch call
_PARAM_BATCH = 100  # and on params per call
TOKEN_TAG = "geoadapt.create_token"
#: The experiment tag MLflow 3's UI reads as the experiment's kind: a sweep's is model training, not GenAI.
EXPERIMENT_KIND_TAG, EXPERIMENT_KIND = "mlflow.experimentKind", "custom_model_development"
#: The run tag MLflow's UI shows as a run's description (markdown).
NOTE_TAG = "mlflow.note.content"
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


Ref = str | list | None  # a run by its place in the map: None the sweep's, "key" a trial's, [key, index] a seed's


def _read_dataset(path: Path) -> dict[str, str] | None:
    """The demo set's MLflow dataset (from :func:`geoadapt.artifacts.demo_dataset`), None if absent or unreadable."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return dataset_entity(doc)


def _intent(ref: Ref) -> str:
    """The write-ahead intent of a run (its token's name in the journal)."""
    if ref is None:
        return "sweep"
    return ref if isinstance(ref, str) else f"{ref[0]}#seed{ref[1]}"


class SweepTracker:
    """MLflow runs of one sweep, keyed by stable trial keys, with the map persisted in ``sweep_dir``.

    Every write goes through the sweep's :class:`~geoadapt.sweep.tracking.outbox.Outbox` as an operation that names
    runs by their place in the map (:data:`Ref`), resolved to MLflow run ids when it is sent: while the tracking
    server answers, each is sent at once, as before; while it does not, they queue in order (on disk too) and the
    tracker's methods return as if they had been written (the map records the intended state: a queued run's
    entry has no ``run_id`` yet). ``retry_max_s`` caps the outbox's backoff."""

    def __init__(self, sweep_dir: str | Path, tracking_uri: str | None = None, experiment: str | None = None,
                 retry_max_s: float = 15.0) -> None:
        self.sweep_dir = Path(sweep_dir)
        self.map_path = self.sweep_dir / RUN_JOURNAL
        self.retry_max_s = retry_max_s
        if self.map_path.is_file():
            drop_cut_line(self.map_path)  # a killed driver's last line: this driver appends after it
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
        self._outbox: Outbox | None = None
        self._created: dict[str, str] = {}  # intent -> run id, created by this driver and not yet in the map

    # -- plumbing ---------------------------------------------------------------------------------------------
    @property
    def tracking_uri(self) -> str:
        return self.state["tracking_uri"]

    @property
    def client(self):
        if self._client is None:
            self._client = MlflowClient(tracking_uri=self.tracking_uri)
        return self._client

    @property
    def outbox(self) -> Outbox:
        """The sweep's outbox, loaded (with what an earlier driver left queued) on first use."""
        if self._outbox is None:
            self._outbox = Outbox(self.sweep_dir / OUTBOX_FILE, self._send, max_s=self.retry_max_s)
        return self._outbox

    def pump(self, budget_s: float = 1.0, force: bool = False) -> bool:
        """Send what is queued, if the backoff allows; True if nothing is left (see :meth:`Outbox.pump`)."""
        return self.outbox.pump(budget_s, force)

    @property
    def pending(self) -> int:
        """Writes queued in the outbox (this driver's and any an earlier one left)."""
        return len(self.outbox)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_client": None, "_outbox": None}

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
                    self.tracking_uri, name), tags={EXPERIMENT_KIND_TAG: EXPERIMENT_KIND})
            else:
                exp_id = exp.experiment_id
                if EXPERIMENT_KIND_TAG not in exp.tags:  # made by earlier code, or by hand: say what it holds
                    self.client.set_experiment_tag(exp_id, EXPERIMENT_KIND_TAG, EXPERIMENT_KIND)
            self._note(experiment_id=exp_id)
        return self.state["experiment_id"]

    # -- runs by reference ------------------------------------------------------------------------------------
    def _entry_of(self, ref: Ref) -> dict | None:
        if ref is None:
            return None
        entry = self.state["trials"].get(ref if isinstance(ref, str) else ref[0])
        if entry is not None and not isinstance(ref, str):
            entry = entry.get("seeds", {}).get(str(ref[1]))
        return entry

    def _known_run(self, ref: Ref) -> str | None:
        if ref is None:
            return self.state["parent_run_id"] or self._created.get("sweep")
        entry = self._entry_of(ref)
        return (entry or {}).get("run_id") or self._created.get(_intent(ref))

    def _run_id(self, ref: Ref) -> str:
        """The MLflow run of ``ref``, when an operation that writes to it is sent: from the map, else (a driver died
        between MLflow creating it and the map recording it) the run its write-ahead token tags."""
        run_id = self._known_run(ref)
        if run_id is None:
            token = self.state.get("intents", {}).get(_intent(ref))
            run_id = self._find_token(token) if token is not None else None
            if run_id is None:
                raise RuntimeError(f"the MLflow run of {_intent(ref)} was never created")
            self._bind(ref, run_id)
        return run_id

    def _find_token(self, token: str) -> str | None:
        found = self.client.search_runs([self._experiment_id()], f"tags.`{TOKEN_TAG}` = '{token}'",
                                        run_view_type=ViewType.ALL, max_results=1)
        return found[0].info.run_id if found else None

    def _bind(self, ref: Ref, run_id: str) -> None:
        """Record a created run: a trial's or seed's in the map at once (before anything else can fail, so that no
        retry ever makes a second one); the sweep's once its params and spec are written (:meth:`start_sweep`)."""
        if ref is None:
            self._created["sweep"] = run_id
        elif isinstance(ref, str):
            self._note(ref, run_id=run_id)
        else:
            self._note(ref[0], ref[1], run_id=run_id)

    def _creating(self, ref: Ref) -> bool:
        """A creation of ``ref``'s run is queued (by this driver or one before it)."""
        ref = list(ref) if isinstance(ref, tuple) else ref
        return any(op["op"] == "create_run" and op["run"] == ref for _, op in self.outbox.queue)

    def _put(self, op: str, ref: Ref, **fields: Any) -> None:
        self.outbox.put({"op": op, "run": ref, **fields})

    def _create_run(self, ref: Ref, run_name: str, tags: Mapping[str, str], tag_refs: Mapping[str, Ref] = {}
                    ) -> None:
        """Create a run exactly once across driver deaths and outages: journal a token, then create the run tagged
        with it; if the journal already holds a token for the run (a driver died after writing it), or a send of
        the creation may have reached the server, the run that token tags, if MLflow made one, is the run."""
        intent = _intent(ref)
        token = self.state.get("intents", {}).get(intent)
        tried = token is not None
        if token is None:
            token = uuid.uuid4().hex
            self._note(intent=intent, token=token)
        self._put("create_run", ref, name=run_name, tags=dict(tags), tag_refs=dict(tag_refs), token=token,
                  tried=tried, start_ms=int(time.time() * 1000))

    # -- sending ----------------------------------------------------------------------------------------------
    def _send(self, op: dict[str, Any]) -> None:
        """Perform one queued operation (the outbox's ``send``)."""
        kind, ref = op["op"], op["run"]
        if kind == "create_run":
            run_id = self._find_token(op["token"]) if op.get("tried") else None
            if run_id is None:
                tags = {**op["tags"], **{k: self._run_id(r) for k, r in op["tag_refs"].items()},
                        TOKEN_TAG: op["token"]}
                run_id = self.client.create_run(self._experiment_id(), start_time=op.get("start_ms"), tags=tags,
                                                run_name=op["name"]).info.run_id
            self._bind(ref, run_id)
            return
        if kind == "bind_sweep":
            self._note(parent_run_id=self._run_id(None))
            return
        run_id = self._run_id(ref)
        if kind == "log_batch":
            params = [Param(k, v) for k, v in op.get("params", ())]
            params += [Param(k, self._run_id(r)) for k, r in op.get("param_refs", {}).items()]
            self.client.log_batch(run_id, metrics=[Metric(k, v, ts, s) for k, v, ts, s in op.get("metrics", ())],
                                  params=params, tags=[RunTag(k, v) for k, v in op.get("tags", ())])
        elif kind == "set_terminated":
            self.client.set_terminated(run_id, status=op["status"], end_time=op.get("end_ms"))
        elif kind == "update_run":
            self.client.update_run(run_id, status=op["status"])
        elif kind == "set_tag":
            self.client.set_tag(run_id, op["key"], op["value"])
        elif kind == "log_text":
            self.client.log_text(run_id, op["text"], op["path"])
        elif kind == "log_artifacts":
            if Path(op["dir"]).is_dir():
                self.client.log_artifacts(run_id, op["dir"])
            else:  # the trial's checkpoint went away while the server was: say so, go on
                print(f"geoadapt sweep: artifacts of {_intent(ref)} not found at {op['dir']}; not logged",
                      file=sys.stderr)
        elif kind == "log_model":
            self._log_model(ref, run_id, op)
        elif kind == "log_inputs":
            self.client.log_inputs(run_id, [DatasetInput(Dataset(**op["dataset"]),
                                                         [InputTag(MLFLOW_DATASET_CONTEXT, "training")])])
        else:
            raise ValueError(f"unknown tracker operation {kind!r}")

    def _log_model(self, ref: Ref, run_id: str, op: dict[str, Any]) -> None:
        """The trial's adapter as the run's LoggedModel (:func:`geoadapt.mlflow.model.log_trial_model`); a trial
        whose files or base-policy store went away is said and skipped, as artifacts are."""
        try:
            log_trial_model(self.tracking_uri, run_id, op["dir"], op.get("step", 0), op.get("metrics"))
        except FileNotFoundError as exc:
            print(f"geoadapt sweep: no model of {_intent(ref)} logged ({exc})", file=sys.stderr)

    def _log_params(self, ref: Ref, params: Mapping[str, str], refs: Mapping[str, Ref] = {}) -> None:
        items = [[k, str(v)[:6000]] for k, v in params.items()]
        for i in range(0, max(len(items), 1), _PARAM_BATCH):
            batch = items[i:i + _PARAM_BATCH]
            extra = dict(refs) if i == 0 else {}
            if batch or extra:
                self._put("log_batch", ref, params=batch, param_refs=extra)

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
                    tags: Mapping[str, str] | None = None, note: str | None = None) -> str | None:
        """Create the parent run (once: a resumed sweep continues it) with the spec as an artifact and ``note``
        (markdown) as the run's description in the UI."""
        if self.state["parent_run_id"] is not None or self._creating(None):
            self._put("update_run", None, status="RUNNING")
            return self.state["parent_run_id"]
        tags = {"geoadapt.sweep": name, "geoadapt.spec_hash": spec_hash, "geoadapt.code_version": code_version().label,
                "geoadapt.role": "sweep", **({NOTE_TAG: note[:5000]} if note else {}), **(tags or {})}
        self._create_run(None, name, tags)
        self._log_params(None, flatten_params(params))
        self._put("log_text", None, text=spec_text, path="spec.yaml")
        self._put("bind_sweep", None)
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
        all_tags = {"geoadapt.trial_key": key, "geoadapt.role": "trial", **(tags or {})}
        if entry is None:
            self._note(key, name=name, status="RUNNING", last_step=-1)
        elif entry["status"] != "RUNNING":
            self._note(key, status="RUNNING")
        self._create_run(key, name, all_tags, {"mlflow.parentRunId": None})
        self._log_params(key, flatten_params(params))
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
                tags = {"geoadapt.trial_key": key, "geoadapt.role": "seed", "geoadapt.seed_index": str(i)}
                if entry is None:
                    self._note(key, i, seed=seed, status="RUNNING", last_step=-1)
                self._create_run(ref, f"{group['name']}-seed{seed}", tags,
                                 {"mlflow.parentRunId": key, "geoadapt.sweep_run_id": None})
                self._log_params(ref, flatten_params({**params, "seed": seed, "seed_index": i}),
                                 {"group_run_id": key})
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

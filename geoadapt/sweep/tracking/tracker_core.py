"""The core of the sweep's MLflow tracker (:class:`TrackerCore`, which :class:`~.mlflow_runs.SweepTracker` builds
on): the trial -> run map and its journal, the outbox every write goes through, runs named by their place in the
map (:data:`Ref`) and resolved to MLflow run ids when an operation is sent, write-ahead run creation, and the
operations themselves (:meth:`TrackerCore._send`, the outbox's ``send``). The module docstring of
:mod:`.mlflow_runs` tells the whole design."""

from __future__ import annotations

import json
import sys
import time
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mlflow.entities import Dataset, DatasetInput, InputTag, Metric, Param, RunTag, ViewType
from mlflow.tracking import MlflowClient
from mlflow.utils.mlflow_tags import MLFLOW_DATASET_CONTEXT

from geoadapt.errors import UsageError
from geoadapt.mlflow.model import dataset_entity, log_trial_model
from geoadapt.mlflow.stores import artifact_location
from geoadapt.mlflow.tags import CREATE_TOKEN, CUSTOM_MODEL_DEVELOPMENT, EXPERIMENT_KIND, view_tag
from geoadapt.mlflow.view import MAX_VIEWS, RunsView, envelope, views_held
from geoadapt.sweep.tracking.journal import RUN_JOURNAL, _apply, replay
from geoadapt.sweep.tracking.outbox import OUTBOX_FILE, Outbox, drop_cut_line

_PARAM_BATCH = 100  # MLflow's limit on params per log_batch call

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


class TrackerCore:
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

    @property
    def outage_s(self) -> float:
        """How long the server has been away while writes wait in the outbox (0: none wait, or nothing has been
        written yet); reads the outbox without loading it, so another thread may ask while the tracker writes."""
        box = self._outbox
        return box.outage_s if box is not None and box.queue else 0.0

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
                exp_id = self.client.create_experiment(name, artifact_location=artifact_location(
                    self.tracking_uri, name), tags={EXPERIMENT_KIND: CUSTOM_MODEL_DEVELOPMENT})
            else:
                exp_id = exp.experiment_id
                if EXPERIMENT_KIND not in exp.tags:  # made by earlier code, or by hand: say what it holds
                    self.client.set_experiment_tag(exp_id, EXPERIMENT_KIND, CUSTOM_MODEL_DEVELOPMENT)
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
        found = self.client.search_runs([self._experiment_id()], f"tags.`{CREATE_TOKEN}` = '{token}'",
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
                        CREATE_TOKEN: op["token"]}
                run_id = self.client.create_run(self._experiment_id(), start_time=op.get("start_ms"), tags=tags,
                                                run_name=op["name"]).info.run_id
            self._bind(ref, run_id)
            return
        if kind == "bind_sweep":
            self._note(parent_run_id=self._run_id(None))
            return
        if kind == "save_view":
            self._save_view(op)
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

    def _save_view(self, op: dict[str, Any]) -> None:
        """The sweep's saved view, an experiment tag (:mod:`geoadapt.mlflow.view`), filtered on the parent run; none
        when the experiment already holds as many views as the UI keeps (it would then save none of the user's)."""
        exp_id = self._experiment_id()
        tag = view_tag(op["key"])
        held = self.client.get_experiment(exp_id).tags
        if tag not in held and views_held(held) >= MAX_VIEWS:
            print(f"geoadapt sweep: experiment {self.state['experiment']!r} holds {MAX_VIEWS} saved views, as many as "
                  "the MLflow UI keeps: none saved for this sweep (geoadapt ui opens its trials unsaved)",
                  file=sys.stderr)
            return
        value = envelope(RunsView.from_dict(op["view"]), self._run_id(None), op["created_ms"])
        self.client.set_experiment_tag(exp_id, tag, value)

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

"""The sweep's trial -> run journal, ``mlflow_runs.jsonl`` (:mod:`.mlflow_runs` writes it): one JSON object a
line, each the fields of the run map that changed; replaying it gives the map. Reading it needs neither MLflow
nor Ray (``sweep list`` / ``status`` read it)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from geoadapt.errors import UsageError

RUN_JOURNAL = "mlflow_runs.jsonl"


def _apply(state: dict[str, Any], record: dict[str, Any]) -> None:
    """One journal record onto the map: ``trial`` (and ``seed``, a seed index) name the entry it updates; a record
    without ``trial`` updates the sweep's own fields."""
    record = dict(record)
    if "intent" in record:  # a run about to be created (SweepTracker._create_run)
        state.setdefault("intents", {})[record["intent"]] = record["token"]
        return
    key, seed = record.pop("trial", None), record.pop("seed_index", None)
    if key is None:
        state.update(record)
        return
    entry = state["trials"].setdefault(key, {})
    if seed is not None:
        entry = entry.setdefault("seeds", {}).setdefault(str(seed), {})
    entry.update(record)


def json_lines(text: str, path: Path, what: str) -> Iterator[dict[str, Any]]:
    """The records of an append-only JSON-lines file's ``text`` (the run journal, the tracker's outbox): a last line
    cut short by a killed writer is dropped, any other unreadable line is a :class:`UsageError` naming ``path``."""
    lines = text.split("\n")
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            yield json.loads(line)
        except json.JSONDecodeError:
            if i >= len(lines) - 2:  # the last line, cut short by a killed writer
                return
            raise UsageError(f"{path}: line {i + 1}: not a {what}") from None


def replay(path: Path) -> dict[str, Any]:
    """The run map a journal records (module docstring)."""
    state: dict[str, Any] = {"trials": {}}
    for record in json_lines(path.read_text(), path, "run-map record"):
        _apply(state, record)
    return state


def read_run_map(sweep_dir: str | Path) -> dict[str, Any]:
    """A sweep's trial -> run map: ``{"tracking_uri", "experiment", "experiment_id", "parent_run_id", "trials":
    {key: {"run_id", "name", "status", "last_step", "seeds": {index: {...}}}}}``."""
    return replay(Path(sweep_dir) / RUN_JOURNAL)

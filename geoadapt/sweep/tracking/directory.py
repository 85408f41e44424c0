"""A sweep's directory, ``<storage>/<name>`` (storage: ``--storage``, the spec's ``storage``, else
``./sweep_runs``): ``sweep.json`` (the spec text, tracking URI, objective, artifact cache, provenance),
``mlflow_runs.jsonl`` (the trial -> run journal, :mod:`.mlflow_runs`), ``done/<key>.json`` (each finished
trial's final metrics and config, written by the driver) and ``tune/`` (Tune's experiment state, trial
directories and checkpoints: Tune syncs its own staged copy over it at the end of a run, so the sweep's own
files live beside it, never inside). Nothing here imports Ray or MLflow."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from geoadapt.errors import UsageError
from geoadapt.files import atomic_write

if TYPE_CHECKING:
    from geoadapt.sweep.spec.model import SweepSpec

DEFAULT_ROOT = "sweep_runs"
SWEEP_FILE = "sweep.json"
TUNE_DIR = "tune"
DONE_DIR = "done"


def sweep_dir_for(spec: SweepSpec, storage: str | Path | None = None) -> Path:
    return (Path(storage or spec.storage or DEFAULT_ROOT) / spec.name).resolve()


def find_sweep(name_or_path: str | Path, root: str | Path | None = None) -> Path:
    """A sweep directory from its path or its name under ``root`` (default ``./sweep_runs``)."""
    root = Path(root) if root is not None else Path(DEFAULT_ROOT)
    for candidate in (Path(name_or_path), root / str(name_or_path)):
        if (candidate / SWEEP_FILE).is_file():
            return candidate.resolve()
    shown = f"./{DEFAULT_ROOT}" if str(root) == DEFAULT_ROOT else str(root)
    raise UsageError(f"{name_or_path}: not a sweep directory or the name of one under {shown} (no {SWEEP_FILE})")


def read_meta(sweep_dir: Path) -> dict[str, Any]:
    return json.loads((sweep_dir / SWEEP_FILE).read_text())


def write_meta(sweep_dir: Path, meta: dict[str, Any]) -> None:
    atomic_write(sweep_dir / SWEEP_FILE, json.dumps(meta, indent=1))


def done_path(sweep_dir: str | Path, key: str) -> Path:
    return Path(sweep_dir) / DONE_DIR / f"{key}.json"


def read_done(sweep_dir: str | Path, key: str) -> dict[str, Any] | None:
    """The finished trial's record, or ``None`` if it has not finished (or was stopped early)."""
    path = done_path(sweep_dir, key)
    return json.loads(path.read_text()) if path.is_file() else None


def write_done(sweep_dir: str | Path, key: str, record: dict[str, Any]) -> None:
    path = done_path(sweep_dir, key)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, json.dumps(record))

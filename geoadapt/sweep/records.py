"""Reading finished sweeps: their specs and versions (``sweep diff``), their best configs as a runnable spec
(``sweep best``), and re-evaluation of those configs on fresh seeds (``sweep best --reevaluate``).

A sweep directory holds ``sweep.json`` (spec text, tracking URI, provenance) and ``done/<key>.json`` (each
finished trial's final metrics and config). Nothing here imports Ray or MLflow except :func:`reevaluate`,
which runs a sweep.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from geoadapt.errors import UsageError
from geoadapt.files import atomic_write
from geoadapt.stats import best_first
from geoadapt.sweep.spec.load import parse_spec
from geoadapt.sweep.spec.model import OPTUNA_ALGORITHMS, SweepSpec
from geoadapt.sweep.tracking.directory import DONE_DIR, SWEEP_FILE, find_sweep
from geoadapt.trial import TrialConfig

ABSENT = "<absent>"


@dataclass(frozen=True)
class Sweep:
    """A sweep on disk: its directory, ``sweep.json`` and the validated spec (store and space not re-checked)."""

    path: Path
    meta: dict[str, Any]
    spec: SweepSpec


def load_sweep(name_or_path: str | Path, storage: str | Path | None = None) -> Sweep:
    """A sweep from its directory, or its name under ``storage`` (default ``./sweep_runs``)."""
    path = find_sweep(name_or_path, storage)
    try:
        meta = json.loads((path / SWEEP_FILE).read_text())
        spec = SweepSpec.model_validate(yaml.safe_load(meta["spec_text"]))
    except (OSError, ValueError, KeyError, TypeError, ValidationError, yaml.YAMLError) as exc:
        raise UsageError(f"{path / SWEEP_FILE}: unreadable sweep record ({exc.__class__.__name__})") from None
    return Sweep(path, meta, spec)


# -- diff ---------------------------------------------------------------------------------------------------------
def flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    """Nested mappings as dotted keys; lists and scalars as leaves (lists as compact JSON)."""
    if isinstance(value, dict):
        if not value and prefix:
            return {prefix: "{}"}
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    if isinstance(value, list | tuple):
        return {prefix: json.dumps(value, separators=(",", ":"))}
    return {prefix: value}


#: A key absent on one side whose other side holds one of these says nothing (``early_stopping: None`` beside a
#: sweep whose early_stopping has fields: those fields are the difference).
_EMPTY = (None, "{}")


def _changes(a: dict[str, Any], b: dict[str, Any]) -> dict[str, list[Any]]:
    out = {}
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k, ABSENT), b.get(k, ABSENT)
        if va == vb or (va == ABSENT and vb in _EMPTY) or (vb == ABSENT and va in _EMPTY):
            continue
        out[k] = [va, vb]
    return out


def sweep_diff(a: str | Path, b: str | Path, storage: str | Path | None = None) -> dict[str, Any]:
    """What differs between two sweeps (each a directory or a name under ``storage``): their specs with every
    default filled in (field by field, flattened), and their recorded code and package versions."""
    sa, sb = load_sweep(a, storage), load_sweep(b, storage)
    spec_a, spec_b = (flatten(s.spec.model_dump(mode="json")) for s in (sa, sb))
    vers_a, vers_b = (flatten(s.meta.get("provenance") or {}) for s in (sa, sb))
    return {"a": str(sa.path), "b": str(sb.path), "spec": _changes(spec_a, spec_b),
            "versions": _changes(vers_a, vers_b)}


def spec_changes(sweep: Sweep, spec: SweepSpec) -> dict[str, list[Any]]:
    """What ``spec`` changes from the spec ``sweep`` was started with, as :func:`sweep_diff`'s spec section
    (``{field: [recorded, given]}``)."""
    return _changes(*(flatten(s.model_dump(mode="json")) for s in (sweep.spec, spec)))


def format_diff(diff: dict[str, Any]) -> str:
    lines = [f"--- {diff['a']}", f"+++ {diff['b']}"]
    for section in ("spec", "versions"):
        lines.append(f"{section}:" + ("" if diff[section] else " identical"))
        lines.extend(f"  {k}: {va} -> {vb}" for k, (va, vb) in diff[section].items())
    return "\n".join(lines)


# -- best ---------------------------------------------------------------------------------------------------------
@dataclass
class RankedConfig:
    """One config of a sweep (its seeds pooled): the estimate the sweep made of it and where it came from."""

    config: dict[str, Any]  # every TrialConfig field (json types)
    value: float
    trials: list[str]
    name: str
    seeds: list[int]


def _full(config: dict[str, Any]) -> dict[str, Any]:
    return TrialConfig.model_validate(config).model_dump(mode="json")


def finished_trials(sweep: Sweep) -> list[dict[str, Any]]:
    """The finished trials' records (``key`` added), in key order; records without a config are skipped."""
    done = sweep.path / DONE_DIR
    out = []
    for path in sorted(done.glob("*.json")) if done.is_dir() else []:
        record = json.loads(path.read_text())
        if record.get("config") is not None:
            out.append({**record, "key": path.stem})
    return out


def rank_configs(sweep: Sweep) -> list[RankedConfig]:
    """The sweep's configs, best first by its metric and mode. Plain repeats (a trial per seed) are pooled per
    config (their mean); a seed-group trial is one config already. Trials whose metric is missing or NaN
    (diverged, stopped early) are not ranked."""
    spec = sweep.spec
    metric = spec.metric
    pooled = spec.repeats > 1 and spec.search.algorithm not in OPTUNA_ALGORITHMS and spec.seeds is None
    groups: dict[str, RankedConfig] = {}
    values: dict[str, list[float]] = {}
    for record in finished_trials(sweep):
        value = record["metrics"].get(metric)
        if value is None or math.isnan(value):
            continue
        cfg = _full(record["config"])
        seed = int(cfg["seed"])
        ident = json.dumps({k: v for k, v in cfg.items() if k != "seed"} if pooled else cfg, sort_keys=True)
        if ident not in groups:
            groups[ident] = RankedConfig(cfg, math.nan, [], record.get("name") or record["key"], [])
            values[ident] = []
        group = groups[ident]
        group.trials.append(record["key"])
        group.seeds.extend(seed + i for i in range(spec.seeds_per_trial))
        values[ident].append(float(value))
        if seed < int(group.config["seed"]):
            group.config = cfg
    for ident, group in groups.items():
        group.value = sum(values[ident]) / len(values[ident])
        group.seeds.sort()
    return sorted(groups.values(), key=lambda g: (best_first(g.value, spec.mode), g.trials[0]))


def best_document(sweep: Sweep, best: list[RankedConfig], name: str | None = None) -> dict[str, Any]:
    """A complete spec for the ``best`` configs: every trial field (common ones in ``fixed``, the rest per entry of
    ``configs``), the sweep's seeds, metric, reductions, resources, tracking and the code version."""
    spec = sweep.spec
    full = [dict(b.config) for b in best]
    for cfg in full:
        cfg.pop("base_policies", None)
        cfg.pop("task", None)  # the spec's own top-level key
    goals = {tuple(cfg["goal"]) for cfg in full}
    common = {k: v for k, v in full[0].items() if all(k in c and c[k] == v for c in full)}
    one_goal = len(goals) == 1
    common.pop("goal", None)
    varying = [{k: v for k, v in cfg.items() if k not in common and (k != "goal" or not one_goal)} for cfg in full]
    prov = sweep.meta.get("provenance") or {}
    commit = prov.get("git_commit")
    dirty = prov.get("git_dirty")
    doc: dict[str, Any] = {
        "name": name or f"{spec.name}-best",
        "description": f"best {len(best)} of sweep {spec.name} by {spec.metric} ({spec.mode}); code version "
                       f"{commit} (dirty: {str(dirty).lower()})",
        "task": spec.task,
        "base_policies": spec.base_policies if spec.base_policies is not None else best[0].config.get("base_policies"),
    }
    if one_goal:
        doc["targets"] = [list(next(iter(goals)))]
    doc["fixed"] = common
    if any(varying):
        doc["configs"] = varying
    plain_repeats = spec.repeats if spec.search.algorithm not in OPTUNA_ALGORITHMS and spec.seeds is None else 1
    doc.update({"search": {"algorithm": "grid", "seed": spec.search.seed}, "repeats": plain_repeats})
    if spec.seeds is not None:
        doc["seeds"] = spec.seeds.model_dump(mode="json")
    elif spec.seeds_per_trial > 1:  # repeats under model-based search averaged seeds in one trial
        doc["seeds"] = {"per_trial": spec.seeds_per_trial, "aggregate": "mean"}
    doc.update({"metric": spec.metric, "mode": spec.mode, "metric_reduction": spec.metric_reduction})
    if spec.early_stopping is not None:
        doc["early_stopping"] = spec.early_stopping.model_dump(mode="json", exclude_none=True)
    tracking = {"experiment": spec.experiment, **({"uri": spec.tracking.uri} if spec.tracking.uri else {})}
    doc.update({"resources": spec.resources.model_dump(mode="json"),
                "max_concurrent_trials": spec.max_concurrent_trials, "failure": spec.failure.model_dump(mode="json"),
                "tracking": tracking,
                "rollouts": spec.rollouts.model_dump(mode="json", exclude_none=True), "trial_fn": spec.trial_fn})
    if spec.storage is not None:
        doc["storage"] = spec.storage
    if doc["base_policies"] is None:
        del doc["base_policies"]
    return doc


def best_text(sweep: Sweep, best: list[RankedConfig], doc: dict[str, Any]) -> str:
    spec = sweep.spec
    prov = sweep.meta.get("provenance") or {}
    head = [f"# Best {len(best)} config(s) of sweep {spec.name} ({sweep.path}) by {spec.metric} ({spec.mode}, "
            f"reduction {spec.metric_reduction}, {spec.seeds_per_trial} seed(s) per trial, {spec.aggregate}),",
            f"# written by `geoadapt sweep best`. Code version: {prov.get('git_commit')} "
            f"(dirty: {str(prov.get('git_dirty')).lower()}).",
            "# The sweep's estimates:"]
    head += [f"#   {i + 1}. {b.name}: {spec.metric} = {b.value:.6g} (trials {', '.join(b.trials)}; seeds "
             f"{', '.join(map(str, b.seeds))})" for i, b in enumerate(best)]
    return "\n".join(head) + "\n" + yaml.safe_dump(doc, sort_keys=False, width=118)


def write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, text)


def reevaluate(sweep: Sweep, best: list[RankedConfig], doc: dict[str, Any], seeds: int, name: str | None = None,
               progress: bool = False) -> dict[str, Any]:
    """Run the ``best`` configs again on ``seeds`` fresh seeds (above every seed the sweep used) as one seed group
    each, at full budget (no early stopping), tracked beside the sweep; their result beside the sweep's estimate."""
    from geoadapt.sweep.run.runner import run_sweep  # noqa: PLC0415 (Ray: only `sweep best --reevaluate` runs one)

    used = max((s for b in best for s in b.seeds), default=-1)
    for entry in doc.get("configs", []):
        entry.pop("seed", None)
    fresh = used + 1
    redo = {**doc, "name": name or f"{doc['name']}-reeval", "repeats": 1,
            "seeds": {"per_trial": seeds, "aggregate": sweep.spec.aggregate}, "fixed": {**doc["fixed"], "seed": fresh}}
    redo.pop("early_stopping", None)
    loaded = parse_spec(yaml.safe_dump(redo, sort_keys=False))
    outcome = run_sweep(loaded, tracking_uri=sweep.meta.get("tracking_uri"), storage=sweep.path.parent,
                        progress=progress)
    metric = sweep.spec.metric
    records = {int(r["key"][1:5]): r for r in finished_trials(load_sweep(outcome.sweep_dir))}
    rows = []
    for i, b in enumerate(best):
        metrics = records.get(i, {}).get("metrics", {})
        value = metrics.get(metric, math.nan)
        rows.append({"rank": i + 1, "name": b.name, "sweep_estimate": b.value, "sweep_seeds": b.seeds,
                     "reevaluated": value, "reevaluated_std": metrics.get(f"{metric}/std", 0.0 if seeds == 1 else None),
                     "gap": value - b.value})
    return {"sweep": str(sweep.path), "reevaluation": str(outcome.sweep_dir), "metric": metric,
            "aggregate": sweep.spec.aggregate, "seeds": list(range(fresh, fresh + seeds)),
            "interrupted": outcome.interrupted, "configs": rows}

"""The plan of a sweep, made once when its spec is loaded: the trial list of a grid or random sweep (every entry
validated once), or the trial count of a model-based one, and the pairs that were skipped.

Grid and random search become an explicit list that Tune runs through its own generator (``tune.grid_search``
over whole entries), so the dry run shows exactly what will run; Optuna samples its trials as results arrive
(:class:`geoadapt.sweep.spec.space.DefineByRun`), so its plan holds only their number.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import ValidationError

from geoadapt.sweep.spec.entry import TrialEntry
from geoadapt.sweep.spec.model import NESTED_FIELDS, OPTUNA_ALGORITHMS, SpecError, SweepSpec
from geoadapt.sweep.spec.space import (
    _enumerate,
    _fixed_goal,
    _holds,
    _order,
    _pair_reason,
    _sample,
    _set,
    base_config,
    config_key,
    make_entry,
    run_name,
    searched,
)

Where = Callable[[tuple], str]
_RESAMPLES = 200  # draws of a sampled class x optimiser pair before a grid point is given up as skipped


@dataclass(frozen=True)
class Plan:
    """``trials``: the entries of a grid or random sweep, in order (``None`` under model-based search); ``total``:
    how many trials the sweep runs; ``skipped``: ``"class x optimiser: reason"`` -> trials not run."""

    total: int
    trials: tuple[TrialEntry, ...] | None = None
    skipped: dict[str, int] = field(default_factory=dict)


def _dotted(loc: tuple) -> str:
    return ".".join(map(str, loc))


def plan_sweep(spec: SweepSpec, where: Where = _dotted) -> Plan:
    """The spec's plan (module docstring); a config the trial model rejects is a :class:`SpecError`."""
    if spec.search.algorithm in OPTUNA_ALGORITHMS:
        return Plan(total=int(spec.search.num_samples or 0))
    return plan_trials(spec, where)


def _points(spec: SweepSpec, order: list[str], cfg0: dict[str, Any]) -> list[dict[str, Any]]:
    """The grid points: every grid combination, of each explicit config (over the fixed fields) where given."""
    points = []
    for entry in spec.configs or [{}]:
        point = copy.deepcopy(cfg0)
        for name, value in entry.items():
            _set(point, name, value)
        points += _enumerate(searched(spec), order, point, lambda p: p.grid)
    return points


def _draw(spec: SweepSpec, order: list[str], point: dict[str, Any], rng: np.random.Generator
          ) -> tuple[dict[str, Any] | None, dict[str, Any], str | None]:
    """The sampled parameters of one grid point: ``(config, None)``, or ``(None, last candidate, reason)`` when no
    applicable class x optimiser pair came out (resampled only when the pair itself is sampled)."""
    space = searched(spec)
    sampled_pair = any(space.get(n) is not None and space[n].grid is None for n in ("target_class", "optimiser"))
    for _attempt in range(_RESAMPLES):
        cand = copy.deepcopy(point)
        for name in order:
            param = space[name]
            if param.grid is None and _holds(param, cand):
                _set(cand, name, _sample(param, rng))
        reason = _pair_reason(cand)
        if reason is None:
            return cand, cand, None
        if not sampled_pair:
            break
    return None, cand, reason


def plan_trials(spec: SweepSpec, where: Where = _dotted) -> Plan:
    """The explicit trial list of a grid or random sweep (repeats over seeds included), each entry validated."""
    order = _order(searched(spec), where)
    cfg0 = base_config(spec)
    _fixed_goal(spec, cfg0)
    samples = spec.search.num_samples or 1
    seed0 = int(cfg0.get("seed", 0))
    skipped: dict[str, int] = {}
    configs: list[dict[str, Any]] = []
    for pi, point in enumerate(_points(spec, order, cfg0)):
        for k in range(samples):
            cfg, cand, reason = _draw(spec, order, point, np.random.default_rng([spec.search.seed, pi, k]))
            if cfg is None:
                label = f"{cand['target_class']} x {cand['optimiser']}: {reason}"
                skipped[label] = skipped.get(label, 0) + spec.repeats
            else:
                configs.append(cfg)
    trials: list[TrialEntry] = []
    for cfg in configs:
        for r in range(spec.repeats):
            c = copy.deepcopy(cfg)
            if spec.repeats > 1:
                c["seed"] = seed0 + r
            trials.append(validated(spec, c, where, key=f"t{len(trials):04d}-{config_key(c)}"))
    return Plan(total=len(trials), trials=tuple(trials), skipped=skipped)


def validated(spec: SweepSpec, cfg: dict[str, Any], where: Where = _dotted, key: str | None = None) -> TrialEntry:
    """The entry of ``cfg``: the one validation of a planned trial config, its errors named by spec field."""
    try:
        return make_entry(cfg, run_name(cfg, spec), key)
    except ValidationError as exc:
        raise _trial_error(spec, exc, cfg, where) from None
    except (TypeError, ValueError) as exc:
        raise SpecError(f"{where(('space',))}: {exc}") from None


def _source(spec: SweepSpec, field_name: str) -> tuple:
    """The spec location that sets trial field ``field_name``."""
    space = searched(spec)
    if field_name in space:
        return ("space", field_name)
    if field_name in NESTED_FIELDS:
        keys = [k for k in space if k.startswith(f"{field_name}.")]
        if keys:
            return ("space", keys[0])
    for i, entry in enumerate(spec.configs or []):
        if field_name in entry:
            return ("configs", i, field_name)
    if field_name in spec.fixed:
        return ("fixed", field_name)
    if field_name == "goal":
        return ("targets",)
    return ("fixed", field_name)


def _trial_error(spec: SweepSpec, exc: ValidationError, cfg: dict[str, Any], where: Where) -> SpecError:
    err = exc.errors()[0]
    msg = err["msg"].removeprefix("Value error, ")
    loc = tuple(err["loc"])
    if loc:
        return SpecError(f"{where(_source(spec, str(loc[0])))}: {msg}")
    # a model-level check: name the first spec field its message mentions
    for name in [*searched(spec), *spec.fixed]:
        if name.split(".")[-1] in msg:
            return SpecError(f"{where(_source(spec, name))}: {msg}")
    summary = ", ".join(f"{k}={v}" for k, v in cfg.items() if k in ("target_class", "optimiser"))
    return SpecError(f"{where(('space',))}: trial {summary}: {msg}")

"""A spec's search space: its parameters in dependency order, their enumeration and sampling, run names, and
Optuna's define-by-run space (the trial list of grid and random search is :mod:`geoadapt.sweep.spec.plan`).

* ``grid``: every combination of the grid parameters (a conditional parameter branches only where its
  ``when`` holds, so nothing is duplicated); ``random``: the grid parameters enumerated and the others sampled
  ``num_samples`` times per grid point with a seeded ``np.random.Generator``. Both become an explicit trial
  list that Tune runs through its own generator (``tune.grid_search`` over whole configs), so the dry run
  shows exactly what will run.
* ``tpe`` / ``cmaes`` / ``gp``: :class:`DefineByRun`, a define-by-run function for Tune's ``OptunaSearch``
  (grid and choice parameters become categorical; no ``tune.grid_search`` ever reaches Optuna).

A target class x optimiser pair that does not apply (:func:`geoadapt.trial.pair_reason`) is skipped, never
run: pruned from the grid, resampled in random search, and excluded from the joint categorical
``target_class+optimiser`` that Optuna samples when both are searched.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
from itertools import product
from typing import Any

import numpy as np

from geoadapt.goals import Goal
from geoadapt.sweep.spec.entry import TrialEntry
from geoadapt.sweep.spec.model import NESTED_FIELDS, Param, SpecError, SweepSpec, nested
from geoadapt.trial import TrialConfig, pair_reason

PAIR = "target_class+optimiser"


def _set(cfg: dict[str, Any], name: str, value: Any) -> None:
    inner = nested(name)
    if inner is not None:
        field_name, key = inner
        cfg[field_name] = {**cfg.get(field_name, {}), key: value}
    elif name == "goal":
        cfg["goal"] = tuple(value)
    elif name in NESTED_FIELDS and isinstance(value, dict):  # a whole mapping, over the fixed settings
        cfg[name] = {**cfg.get(name, {}), **value}
    else:
        cfg[name] = value


def _get(cfg: dict[str, Any], name: str) -> Any:
    inner = nested(name)
    if inner is not None:
        return cfg.get(inner[0], {}).get(inner[1], _MISSING)
    return cfg.get(name, _MISSING)


_MISSING = object()


def _holds(param: Param, cfg: dict[str, Any]) -> bool:
    for dep, allowed in param.condition().items():
        value = _get(cfg, dep)
        if value is _MISSING or value not in allowed:
            return False
    return True


def _order(space: dict[str, Param], where) -> list[str]:
    """Parameters in an order where every ``when`` dependency comes first (cycles are a spec error)."""
    order: list[str] = []
    state: dict[str, int] = {}

    def visit(name: str, stack: tuple[str, ...]) -> None:
        if state.get(name) == 2:
            return
        if state.get(name) == 1:
            raise SpecError(f"{where(('space', name, 'when'))}: conditions form a cycle ({' -> '.join(stack)})")
        state[name] = 1
        for dep in space[name].condition():
            if dep in space:
                visit(dep, (*stack, dep))
        state[name] = 2
        order.append(name)

    for name in space:
        visit(name, (name,))
    return order


def base_config(spec: SweepSpec) -> dict[str, Any]:
    cfg = copy.deepcopy(dict(spec.fixed))
    cfg["task"] = spec.task
    if spec.base_policies is not None:
        cfg["base_policies"] = spec.base_policies
    return cfg


def searched(spec: SweepSpec) -> dict[str, Param]:
    """The space with the targets added as a grid over ``goal`` when more than one is given."""
    space = dict(spec.space or {})
    if spec.targets is not None and len(spec.targets) > 1:
        # the goals themselves, exact (a grid of scalars cannot hold a pair: built past the model's checks)
        space = {"goal": Param.model_construct(grid=[tuple(float(v) for v in g) for g in spec.targets]), **space}
    return space


def goal_label(goal: Goal) -> str:
    """A goal as an Optuna categorical choice (Optuna takes scalars only): ``repr`` of each coordinate, so that
    :func:`_set` gets back the exact floats."""
    return ",".join(repr(v) for v in goal)


def _fixed_goal(spec: SweepSpec, cfg: dict[str, Any]) -> None:
    if spec.targets is not None and len(spec.targets) == 1:
        cfg["goal"] = tuple(spec.targets[0])


def _enumerate(space: dict[str, Param], order: list[str], cfg: dict[str, Any], branch) -> list[dict[str, Any]]:
    """All assignments of the parameters ``branch(param)`` returns values for, honouring conditions."""
    out: list[dict[str, Any]] = []

    def rec(i: int, cur: dict[str, Any]) -> None:
        if i == len(order):
            out.append(cur)
            return
        name = order[i]
        param = space[name]
        values = branch(param)
        if values is None or not _holds(param, cur):
            rec(i + 1, cur)
            return
        for v in values:
            nxt = copy.deepcopy(cur)
            _set(nxt, name, v)
            rec(i + 1, nxt)

    rec(0, copy.deepcopy(cfg))
    return out


def _sample(param: Param, rng: np.random.Generator) -> Any:
    kind = param.kind
    if kind in ("grid", "choice"):
        values = param.values
        return values[int(rng.integers(len(values)))]
    low, high = getattr(param, kind)
    if kind == "uniform":
        return float(rng.uniform(low, high))
    if kind == "loguniform":
        return float(math.exp(rng.uniform(math.log(low), math.log(high))))
    return int(rng.integers(low, high + 1))


def _pair_reason(cfg: dict[str, Any]) -> str | None:
    return pair_reason(cfg["target_class"], cfg["optimiser"])


def config_key(cfg: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True, default=str).encode()).hexdigest()[:10]


def run_name(cfg: dict[str, Any], spec: SweepSpec) -> str:
    """A readable run name from the config: class, optimiser, the searched fields, the seed."""
    parts = [str(cfg.get("target_class")), str(cfg.get("optimiser"))]
    listed = [k for entry in spec.configs or [] for k in entry]
    for name in dict.fromkeys([*searched(spec), *listed]):
        if name in ("target_class", "optimiser", "seed"):
            continue
        value = _get(cfg, name)
        if value is _MISSING:
            continue
        short = name.split(".")[-1]
        if isinstance(value, float):
            value = f"{value:.3g}"
        elif isinstance(value, tuple):
            value = ",".join(f"{v:g}" for v in value)
        elif isinstance(value, dict):
            value = ",".join(f"{k}:{v:.3g}" if isinstance(v, float) else f"{k}:{v}" for k, v in value.items()) \
                or "default"
        parts.append(f"{short}={value}")
    parts.append(f"s{cfg.get('seed', 0)}")
    return "-".join(parts)


class DefineByRun:
    """Optuna define-by-run space over the spec (picklable: Tune snapshots the searcher with it).

    Returns the trial's :class:`TrialEntry` as Tune config (:meth:`TrialEntry.to_tune`, the grid's shape too);
    the sampled Optuna params (``target_class+optimiser``, ``optim.lr``, ...) sit beside it.
    """

    def __init__(self, spec: SweepSpec) -> None:
        self.spec = spec
        self.space = searched(spec)
        self.order = _order(self.space, lambda loc: ".".join(map(str, loc)))
        self.pairs = applicable_pairs(spec)

    def __call__(self, trial: Any) -> dict[str, Any]:
        cfg = base_config(self.spec)
        _fixed_goal(self.spec, cfg)
        if self.pairs is not None:
            pair = trial.suggest_categorical(PAIR, [f"{c}+{o}" for c, o in self.pairs])
            cfg["target_class"], cfg["optimiser"] = pair.split("+")
        for name in self.order:
            param = self.space[name]
            if self.pairs is not None and name in ("target_class", "optimiser"):
                continue
            if not _holds(param, cfg):
                continue
            kind = param.kind
            if name == "goal" or (kind in ("grid", "choice") and any(isinstance(v, dict) for v in param.values)):
                # the targets' goals, a whole env mapping: Optuna takes scalars only, so a categorical over exact
                # labels, mapped back to the values
                label = goal_label if name == "goal" else (lambda v: json.dumps(v, sort_keys=True))
                labels = {label(v): v for v in param.values}
                value = labels[trial.suggest_categorical(name, list(labels))]
            elif kind in ("grid", "choice"):
                value = trial.suggest_categorical(name, param.values)
            elif kind == "randint":
                value = trial.suggest_int(name, *param.randint)
            else:
                value = trial.suggest_float(name, *getattr(param, kind), log=kind == "loguniform")
            _set(cfg, name, value)
        return make_entry(cfg, run_name(cfg, self.spec)).to_tune()


def make_entry(config: dict[str, Any], name: str, key: str | None = None) -> TrialEntry:
    """The entry of ``config``, validated here (raises pydantic's ``ValidationError``): the one validation of a
    trial config in a sweep, for the plan and for Optuna's samples alike."""
    trial = TrialConfig.model_validate(config)
    return TrialEntry(name, config, trial.resolved(), key, tuple(trial.defaulted()))


def applicable_pairs(spec: SweepSpec) -> list[tuple[str, str]] | None:
    """When target class and optimiser are both searched: the applicable pairs Optuna samples jointly."""
    space = searched(spec)
    if "target_class" not in space or "optimiser" not in space:
        return None
    classes, optimisers = space["target_class"].values, space["optimiser"].values
    return [(c, o) for c, o in product(classes, optimisers) if pair_reason(c, o) is None]



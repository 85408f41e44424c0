"""Compiling a spec's search space: checks, the trial list (grid, random) and Optuna's define-by-run space.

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
from dataclasses import dataclass, field
from itertools import product
from typing import Any

import numpy as np
from pydantic import ValidationError

from geoadapt.errors import UsageError
from geoadapt.sweep.spec import OPTUNA_ALGORITHMS, RESERVED_FIELDS, LoadedSpec, Param, SpecError, SweepSpec

PAIR = "target_class+optimiser"
_MAX_CHECKED = 512  # representative configs validated for model-based search


@dataclass(frozen=True)
class PlannedTrial:
    """One trial of a grid/random sweep: a stable key (the MLflow run map's key) and its full config."""

    key: str
    config: dict[str, Any]
    name: str


@dataclass
class Plan:
    trials: list[PlannedTrial] = field(default_factory=list)
    skipped: dict[str, int] = field(default_factory=dict)  # "class x optimiser: reason" -> count


def _trial_module():
    from geoadapt import trial

    return trial


def _set(cfg: dict[str, Any], name: str, value: Any) -> None:
    if name.startswith("optim."):
        cfg.setdefault("optim", {})
        cfg["optim"] = {**cfg["optim"], name[len("optim."):]: value}
    elif name == "goal":
        cfg["goal"] = tuple(value) if not isinstance(value, str) else tuple(float(v) for v in value.split(","))
    else:
        cfg[name] = value


def _get(cfg: dict[str, Any], name: str) -> Any:
    if name.startswith("optim."):
        return cfg.get("optim", {}).get(name[len("optim."):], _MISSING)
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
    if spec.base_policies is not None:
        cfg["base_policies"] = spec.base_policies
    return cfg


def searched(spec: SweepSpec) -> dict[str, Param]:
    """The space with the targets added as a grid over ``goal`` when more than one is given."""
    space = dict(spec.space or {})
    if spec.targets is not None and len(spec.targets) > 1:
        space = {"goal": Param(grid=[f"{x:g},{y:g}" for x, y in spec.targets]), **space}
    return space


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
    return _trial_module().pair_reason(cfg["target_class"], cfg["optimiser"])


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
        parts.append(f"{short}={value}")
    parts.append(f"s{cfg.get('seed', 0)}")
    return "-".join(parts)


def plan_trials(spec: SweepSpec, where=None) -> Plan:
    """The explicit trial list of a grid or random sweep (repeats over seeds included)."""
    where = where or (lambda loc: ".".join(map(str, loc)))
    space = searched(spec)
    order = _order(space, where)
    cfg0 = base_config(spec)
    _fixed_goal(spec, cfg0)
    if spec.configs is not None:  # an explicit trial list, each entry over the fixed fields
        points = []
        for entry in spec.configs:
            point = copy.deepcopy(cfg0)
            for name, value in entry.items():
                _set(point, name, value)
            points.append(point)
    else:
        points = _enumerate(space, order, cfg0, lambda p: p.grid)
    plan = Plan()
    samples = spec.search.num_samples or 1
    seed0 = int(cfg0.get("seed", 0))
    configs: list[dict[str, Any]] = []
    for pi, point in enumerate(points):
        for k in range(samples):
            rng = np.random.default_rng([spec.search.seed, pi, k])
            cfg = None
            for _attempt in range(200):
                cand = copy.deepcopy(point)
                for name in order:
                    param = space[name]
                    if param.grid is None and _holds(param, cand):
                        _set(cand, name, _sample(param, rng))
                reason = _pair_reason(cand)
                if reason is None:
                    cfg = cand
                    break
                sampled_pair = any(space.get(n) is not None and space[n].grid is None
                                   for n in ("target_class", "optimiser"))
                if not sampled_pair:
                    break
            if cfg is None:
                label = f"{cand['target_class']} x {cand['optimiser']}: {reason}"
                plan.skipped[label] = plan.skipped.get(label, 0) + spec.repeats
                continue
            configs.append(cfg)
    for cfg in configs:
        for r in range(spec.repeats):
            c = copy.deepcopy(cfg)
            if spec.repeats > 1:
                c["seed"] = seed0 + r
            index = len(plan.trials)
            plan.trials.append(PlannedTrial(key=f"t{index:04d}-{config_key(c)}", config=c, name=run_name(c, spec)))
    return plan


class DefineByRun:
    """Optuna define-by-run space over the spec (picklable: Tune snapshots the searcher with it).

    Returns ``{"trial": config, "name": run name}``; the sampled Optuna params (``target_class+optimiser``,
    ``optim.lr``, ...) sit beside it in the Tune config.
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
            if kind in ("grid", "choice"):
                value = trial.suggest_categorical(name, param.values)
            elif kind == "randint":
                value = trial.suggest_int(name, *param.randint)
            else:
                value = trial.suggest_float(name, *getattr(param, kind), log=kind == "loguniform")
            _set(cfg, name, value)
        return {"trial": cfg, "name": run_name(cfg, self.spec)}


def applicable_pairs(spec: SweepSpec) -> list[tuple[str, str]] | None:
    """When target class and optimiser are both searched: the applicable pairs Optuna samples jointly."""
    space = searched(spec)
    if "target_class" not in space or "optimiser" not in space:
        return None
    classes, optimisers = space["target_class"].values, space["optimiser"].values
    return [(c, o) for c, o in product(classes, optimisers) if _trial_module().pair_reason(c, o) is None]


def _representative(spec: SweepSpec, where) -> list[dict[str, Any]]:
    """Configs covering every categorical combination, numeric parameters at both bounds (model-based search)."""
    space = searched(spec)
    order = _order(space, where)
    cfg0 = base_config(spec)
    _fixed_goal(spec, cfg0)

    def branch(p: Param) -> list[Any] | None:
        if p.values is not None:
            return p.values
        return list(getattr(p, p.kind))

    out = []
    for cfg in _enumerate(space, order, cfg0, branch):
        if _pair_reason(cfg) is None:
            out.append(cfg)
        if len(out) >= _MAX_CHECKED:
            break
    return out


def _source(spec: SweepSpec, field_name: str) -> tuple:
    space = searched(spec)
    if field_name in space:
        return ("space", field_name)
    if field_name == "optim":
        optim_keys = [k for k in space if k.startswith("optim.")]
        if optim_keys:
            return ("space", optim_keys[0])
    for i, entry in enumerate(spec.configs or []):
        if field_name in entry:
            return ("configs", i, field_name)
    if field_name in spec.fixed:
        return ("fixed", field_name)
    if field_name == "goal":
        return ("targets",)
    return ("fixed", field_name)


def _trial_error(spec: SweepSpec, exc: ValidationError, cfg: dict[str, Any], where) -> SpecError:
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


def _check_configs(spec: SweepSpec, fields: set[str], where) -> None:
    """``configs``: an explicit trial list for the grid algorithm, no space beside it, trial fields only."""
    if spec.space is not None:
        raise SpecError(f"{where(('configs',))}: configs (an explicit trial list) and space both given; use one")
    if spec.search.algorithm != "grid":
        raise SpecError(f"{where(('configs',))}: configs run with the grid algorithm, not {spec.search.algorithm}")
    if spec.targets is not None and len(spec.targets) > 1:
        raise SpecError(f"{where(('configs',))}: configs with several targets; give each config its goal")
    for i, entry in enumerate(spec.configs or []):
        for key, value in entry.items():
            loc = ("configs", i, key)
            if key == "base_policies":
                raise SpecError(f"{where(loc)}: set with the top-level key 'base_policies'")
            if key.startswith("optim."):
                continue
            if key not in fields:
                raise SpecError(f"{where(loc)}: unknown trial field (known: {', '.join(sorted(fields))})")
            if key == "seed" and (spec.repeats > 1 or spec.seeds is not None):
                raise SpecError(f"{where(loc)}: seed in a config and repeats/seeds; use one of them")
            if key == "goal" and (not isinstance(value, list) or len(value) != 2):
                raise SpecError(f"{where(loc)}: goal is [x, y] (got {value!r})")


def check_space(loaded: LoadedSpec) -> None:
    """Everything about the space that needs the trial's fields and names, before anything runs."""
    spec, where = loaded.spec, loaded.where
    trial = _trial_module()
    fields = set(trial.TrialConfig.model_fields)
    for key in spec.fixed:
        if key in RESERVED_FIELDS:
            raise SpecError(f"{where(('fixed', key))}: set with the top-level key {RESERVED_FIELDS[key]!r}")
        if key not in fields:
            known = sorted(fields - set(RESERVED_FIELDS))
            raise SpecError(f"{where(('fixed', key))}: unknown trial field (known: {', '.join(known)})")
    if spec.trial_fn == "run_trial":
        from geoadapt.policies.store import default_store_path, read_manifest

        try:
            read_manifest(spec.base_policies if spec.base_policies is not None else default_store_path())
        except UsageError as exc:
            loc = ("base_policies",) if spec.base_policies is not None else ()
            raise SpecError(f"{where(loc)}: base-policy store: {exc}") from None
    if spec.space is not None and not spec.space:
        raise SpecError(f"{where(('space',))}: empty search space; give at least one parameter or drop 'space'")
    space = spec.space or {}
    for name in space:
        loc = ("space", name)
        if name.startswith("optim."):
            if "optim" not in fields:
                raise SpecError(f"{where(loc)}: unknown trial field 'optim'")
            if not name[len("optim."):]:
                raise SpecError(f"{where(loc)}: name the optimiser setting after 'optim.'")
            if name[len("optim."):] in (spec.fixed.get("optim") or {}):
                raise SpecError(f"{where(loc)}: also set in fixed.optim; give it in one place")
            continue
        if name in RESERVED_FIELDS:
            raise SpecError(f"{where(loc)}: set with the top-level key {RESERVED_FIELDS[name]!r}")
        if name not in fields or name == "optim":
            hint = " (search optimiser settings as optim.NAME)" if name == "optim" else ""
            known = sorted(fields - {"optim"} - set(RESERVED_FIELDS))
            raise SpecError(f"{where(loc)}: unknown trial field{hint} (known: {', '.join(known)}, optim.NAME)")
        if name in spec.fixed:
            raise SpecError(f"{where(loc)}: also set in fixed; give it in one place")
        if name == "seed" and spec.repeats > 1:
            raise SpecError(f"{where(loc)}: seed is searched and repeats > 1; use one of them")
        if name == "seed" and spec.seeds is not None:
            raise SpecError(f"{where(loc)}: seed is searched and seeds groups them; use one of them")
    if spec.seeds is not None and spec.repeats > 1:
        raise SpecError(f"{where(('seeds',))}: seeds (a seed group per trial) and repeats > 1 (a trial per seed) "
                        "both given; use one of them")
    if spec.configs is not None:
        _check_configs(spec, fields, where)
    names = {"target_class": trial.target_classes(), "optimiser": trial.optimisers()}
    for name, known in names.items():
        if name in space:
            param = space[name]
            if param.values is None:
                raise SpecError(f"{where(('space', name))}: {param.kind} is numeric; {name} takes grid or choice")
            for i, v in enumerate(param.values):
                if v not in known:
                    raise SpecError(f"{where(('space', name, param.kind, i))}: unknown {name} {v!r} "
                                    f"(known: {', '.join(known)})")
            if param.when is not None:
                raise SpecError(f"{where(('space', name, 'when'))}: {name} cannot be conditional")
        elif name in spec.fixed:
            if spec.fixed[name] not in known:
                raise SpecError(f"{where(('fixed', name))}: unknown {name} {spec.fixed[name]!r} "
                                f"(known: {', '.join(known)})")
        elif spec.configs is not None and all(name in c for c in spec.configs):
            for i, c in enumerate(spec.configs):
                if c[name] not in known:
                    raise SpecError(f"{where(('configs', i, name))}: unknown {name} {c[name]!r} "
                                    f"(known: {', '.join(known)})")
        else:
            raise SpecError(f"{where(('fixed',))}: {name} is required (in fixed or space)")
    for name, param in space.items():
        for dep, allowed in param.condition().items():
            loc = ("space", name, "when", dep)
            if dep == name:
                raise SpecError(f"{where(loc)}: a parameter cannot depend on itself")
            if dep in space:
                if space[dep].values is None:
                    raise SpecError(f"{where(loc)}: conditions take grid or choice parameters, {dep} is "
                                    f"{space[dep].kind}")
                possible = space[dep].values
            elif dep in spec.fixed:
                possible = [spec.fixed[dep]]
            else:
                raise SpecError(f"{where(loc)}: {dep} is neither searched nor fixed")
            for v in allowed:
                if v not in possible:
                    raise SpecError(f"{where(loc)}: {v!r} is never a value of {dep} (values: {possible})")
    _order(space, where)
    if "target_class" in spec.fixed and "optimiser" in spec.fixed:
        reason = _pair_reason(spec.fixed)
        if reason is not None:
            raise SpecError(f"{where(('fixed', 'optimiser'))}: {reason}")
    algorithm = spec.search.algorithm
    if algorithm == "grid":
        for name, param in space.items():
            if param.grid is None:
                raise SpecError(f"{where(('space', name))}: {param.kind} needs a sampling algorithm "
                                "(search.algorithm random, tpe, cmaes or gp); the grid algorithm takes grid only")
        if spec.search.num_samples not in (None, 1):
            raise SpecError(f"{where(('search', 'num_samples'))}: the grid algorithm runs each grid point once; "
                            "use repeats for seeds")
    if algorithm in OPTUNA_ALGORITHMS:
        if spec.search.num_samples is None:
            raise SpecError(f"{where(('search',))}: search.num_samples is required for {algorithm}")
        if not searched(spec):
            raise SpecError(f"{where(('search', 'algorithm'))}: {algorithm} needs a search space")
        if applicable_pairs(spec) == []:
            raise SpecError(f"{where(('space', 'optimiser'))}: no target_class x optimiser pair applies")
        configs = _representative(spec, where)
    else:
        plan = plan_trials(spec, where)
        configs = [t.config for t in plan.trials]
    if not configs:
        raise SpecError(f"{where(('space',))}: no trial left: every target_class x optimiser pair is skipped")
    for cfg in configs:
        try:
            trial.TrialConfig(**cfg)
        except ValidationError as exc:
            raise _trial_error(spec, exc, cfg, where) from None
        except (TypeError, ValueError) as exc:
            raise SpecError(f"{where(('space',))}: {exc}") from None

"""Everything about a spec that needs the trial's fields and names, checked before anything runs; the result is
the sweep's :class:`~geoadapt.sweep.spec.plan.Plan` (made here, once)."""

from __future__ import annotations

from typing import Any

from geoadapt import trial
from geoadapt.errors import UsageError
from geoadapt.policies.store import read_manifest
from geoadapt.suggest import did_you_mean, name_hint
from geoadapt.sweep.spec.model import (
    NESTED_FIELDS,
    OPTUNA_ALGORITHMS,
    RESERVED_FIELDS,
    Param,
    SpecError,
    SweepSpec,
    nested,
)
from geoadapt.sweep.spec.plan import Plan, Where, plan_sweep, validated
from geoadapt.sweep.spec.space import (
    _enumerate,
    _fixed_goal,
    _order,
    _pair_reason,
    applicable_pairs,
    base_config,
    searched,
)
from geoadapt.tasks import get_task

_MAX_CHECKED = 512  # representative configs validated for model-based search

#: The sweep trainable's own times, beside the trial function's metrics (geoadapt.sweep.run.trainable).
_TRAINABLE_TIMES = ("time/trial_fn_s", "time/bases_s")
#: The final metrics a trial reports, by ``trial_fn``: :func:`geoadapt.trial.run_trial`'s (its evaluation,
#: :data:`geoadapt.trial.EVAL_METRICS`, and its data/, train/ and time/ keys) and the no-op trial's.
FINAL_METRICS: dict[str, tuple[str, ...]] = {
    "run_trial": (*trial.EVAL_METRICS, "data/demo_timesteps", "data/demo_episodes", "data/env_steps", "train/loss",
                  "train/iterations",
                  "time/fit_s", "time/wall_s", *_TRAINABLE_TIMES),
    "noop": ("eval/success_rate", "train/loss", "time/wall_s", *_TRAINABLE_TIMES),
}
#: The per-iteration metrics the optimisers report (``FitContext.emit``), with ``eval_every``'s evaluations.
ITERATION_METRICS: dict[str, tuple[str, ...]] = {
    "run_trial": ("train/loss", "train/iteration", "train/lr", "train/elite_loss", "train/sigma_mean",
                  "train/mean_weight", "train/value_loss", "train/policy_loss", "train/entropy", "train/approx_kl",
                  "train/clip_frac", "train/explained_variance", "train/grad_norm", "train/episodes",
                  "train/episode_return", "train/episode_length", "train/success_rate", "train/env_steps",
                  "train/env_steps_per_s", "train/rollout_s", "train/early_stop", "train/skipped_nonfinite",
                  "eval/success_rate", "eval/switch_rate"),
    "noop": ("train/loss",),
}
_SEED_STATS = ("mean", "std", "min", "max")  # a seed group's statistics of a metric (geoadapt.sweep.run.seeds)


def known_metrics(spec: SweepSpec, per_iteration: bool = False) -> list[str]:
    """The metrics the spec's trials report: final ones (the sweep's ``metric``), and with ``per_iteration`` the
    per-iteration ones too (``early_stopping.metric``). A seed group adds each metric's statistics over its seeds
    (``eval/success_rate/std``) and ``seeds/n``."""
    names = list(FINAL_METRICS[spec.trial_fn])
    if per_iteration:
        names += [m for m in ITERATION_METRICS[spec.trial_fn] if m not in names]
    if spec.seeds_per_trial > 1:
        names += [f"{m}/{s}" for m in list(names) for s in _SEED_STATS] + ["seeds/n"]
    return names


def _check_metrics(spec: SweepSpec, where: Where) -> None:
    """``metric`` and ``early_stopping.metric`` name metrics the trials report (a typo would rank nothing)."""
    final = known_metrics(spec)
    if spec.metric not in final:
        shown = ", ".join(FINAL_METRICS[spec.trial_fn])
        raise SpecError(f"{where(('metric',))}: no trial reports {spec.metric!r} (known: {shown})")
    es = spec.early_stopping
    if es is not None and es.metric is not None and es.metric not in known_metrics(spec, per_iteration=True):
        shown = ", ".join(dict.fromkeys((*FINAL_METRICS[spec.trial_fn], *ITERATION_METRICS[spec.trial_fn])))
        raise SpecError(f"{where(('early_stopping', 'metric'))}: no trial reports {es.metric!r} (known: {shown})")


def check_space(spec: SweepSpec, where: Where) -> Plan:
    """Check the spec against the trial's fields, names and pairs; return its plan (module docstring)."""
    fields = set(trial.TrialConfig.model_fields)
    _check_metrics(spec, where)
    _check_fixed(spec, fields, where)
    _check_env_values(spec, where)
    if spec.trial_fn == "run_trial":
        try:
            task = get_task(spec.task)
        except UsageError as exc:
            raise SpecError(f"{where(('task',))}: {exc}{name_hint('task', spec.task)}") from None
        for i, goal in enumerate(spec.targets or ()):
            try:
                task.check_goal(goal)
            except ValueError as exc:
                raise SpecError(f"{where(('targets', i))}: {exc}") from None
        try:
            store = spec.base_policies if spec.base_policies is not None else task.store_path()
            if store is None:
                raise UsageError(f"task {task.name} ships no base-policy store; set base_policies")
            read_manifest(store)
        except UsageError as exc:
            loc = ("base_policies",) if spec.base_policies is not None else ()
            raise SpecError(f"{where(loc)}: base-policy store: {exc}") from None
    if spec.space is not None and not spec.space:
        raise SpecError(f"{where(('space',))}: empty search space; give at least one parameter or drop 'space'")
    space = spec.space or {}
    for name in space:
        _check_space_field(spec, name, fields, where)
    if spec.seeds is not None and spec.repeats > 1:
        raise SpecError(f"{where(('seeds',))}: seeds (a seed group per trial) and repeats > 1 (a trial per seed) "
                        "both given; use one of them")
    if spec.configs is not None:
        _check_configs(spec, fields, where)
    _check_names(spec, where)
    _check_conditions(spec, where)
    if "target_class" in spec.fixed and "optimiser" in spec.fixed:
        reason = _pair_reason(spec.fixed)
        if reason is not None:
            raise SpecError(f"{where(('fixed', 'optimiser'))}: {reason}")
    return _check_search(spec, where)


def _check_fixed(spec: SweepSpec, fields: set[str], where: Where) -> None:
    for key in spec.fixed:
        if key in RESERVED_FIELDS:
            raise SpecError(f"{where(('fixed', key))}: set with the top-level key {RESERVED_FIELDS[key]!r}")
        if key not in fields:
            known = sorted(fields - set(RESERVED_FIELDS))
            raise SpecError(f"{where(('fixed', key))}: unknown trial field (known: {', '.join(known)})"
                            f"{did_you_mean(key, known)}")


def _env_values(spec: SweepSpec):
    """``(location, value)`` of every task parameter the spec sets (``env`` / ``eval_env``, in fixed, the space or
    the configs)."""
    for field in ("env", "eval_env"):
        fixed = spec.fixed.get(field)
        for key, v in (fixed.items() if isinstance(fixed, dict) else ()):
            yield ("fixed", field, key), v
        for name, param in (spec.space or {}).items():
            for i, value in enumerate(param.values or ()):
                if name == field and isinstance(value, dict):
                    yield from ((("space", name, param.kind, i, k), v) for k, v in value.items())
                elif nested(name) is not None and nested(name)[0] == field:
                    yield ("space", name, param.kind, i), value
        for i, config in enumerate(spec.configs or ()):
            for name, value in config.items():
                if name == field and isinstance(value, dict):
                    yield from ((("configs", i, name, k), v) for k, v in value.items())
                elif nested(name) is not None and nested(name)[0] == field:
                    yield ("configs", i, name), value


def _check_env_values(spec: SweepSpec, where: Where) -> None:
    """Task parameters are numbers (the task's model checks their ranges): anything else is named where it is set,
    in the project's words rather than the trial model's type union."""
    for loc, value in _env_values(spec):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise SpecError(f"{where(loc)}: must be a number (a task parameter), got {value!r}")


def _check_space_field(spec: SweepSpec, name: str, fields: set[str], where: Where) -> None:
    loc = ("space", name)
    inner = nested(name)
    if inner is not None:
        field_name, key = inner
        if field_name not in fields:
            raise SpecError(f"{where(loc)}: unknown trial field {field_name!r}")
        if not key:
            raise SpecError(f"{where(loc)}: name the setting after '{field_name}.'")
        if key in (spec.fixed.get(field_name) or {}):
            raise SpecError(f"{where(loc)}: also set in fixed.{field_name}; give it in one place")
        return
    if name in RESERVED_FIELDS:
        raise SpecError(f"{where(loc)}: set with the top-level key {RESERVED_FIELDS[name]!r}")
    mappings = [v for v in spec.space[name].values or () if isinstance(v, dict)]
    if name in NESTED_FIELDS and mappings:
        _check_mapping_field(spec, name, mappings, where)
        return
    if mappings:
        raise SpecError(f"{where(loc)}: {name} takes single values, not mappings (only "
                        f"{', '.join(NESTED_FIELDS)} take whole mappings)")
    if name not in fields or name in NESTED_FIELDS:
        hint = f" (search its settings as {name}.NAME)" if name in NESTED_FIELDS else ""
        known = sorted(fields - set(NESTED_FIELDS) - set(RESERVED_FIELDS))
        dotted = ", ".join(f"{n}.NAME" for n in NESTED_FIELDS)
        raise SpecError(f"{where(loc)}: unknown trial field{hint} (known: {', '.join(known)}, {dotted})"
                        f"{did_you_mean(name, known) if not hint else ''}")
    if name in spec.fixed:
        raise SpecError(f"{where(loc)}: also set in fixed; give it in one place")
    if name == "seed" and spec.repeats > 1:
        raise SpecError(f"{where(loc)}: seed is searched and repeats > 1; use one of them")
    if name == "seed" and spec.seeds is not None:
        raise SpecError(f"{where(loc)}: seed is searched and seeds groups them; use one of them")


def _check_mapping_field(spec: SweepSpec, name: str, mappings: list[dict], where: Where) -> None:
    """A whole ``env`` (``eval_env``, ``optim``) searched as mappings: every value one, its keys in no other place."""
    loc = ("space", name)
    param = spec.space[name]
    if len(mappings) != len(param.values):
        raise SpecError(f"{where(loc)}: every value of {name} is a mapping of its settings ({{}} for the defaults)")
    dotted = [k for k in spec.space if nested(k) is not None and nested(k)[0] == name]
    if dotted:
        raise SpecError(f"{where(loc)}: searched as a whole and as {dotted[0]}; give its settings in one place")
    fixed = set(spec.fixed.get(name) or {})
    for i, mapping in enumerate(mappings):
        both = sorted(fixed & set(mapping))
        if both:
            raise SpecError(f"{where((*loc, param.kind, i))}: {both[0]} also set in fixed.{name}; give it in one "
                            "place")


def _check_configs(spec: SweepSpec, fields: set[str], where: Where) -> None:
    """``configs``: an explicit trial list for the grid algorithm, trial fields only; a ``space`` beside it is
    crossed with every config, so no config sets a field the space searches."""
    searched_fields = {nested(k)[0] if nested(k) else k for k in searched(spec)}
    if spec.search.algorithm != "grid":
        raise SpecError(f"{where(('configs',))}: configs run with the grid algorithm, not {spec.search.algorithm}")
    for i, entry in enumerate(spec.configs or []):
        for key, value in entry.items():
            loc = ("configs", i, key)
            if key == "base_policies":
                raise SpecError(f"{where(loc)}: set with the top-level key 'base_policies'")
            field_name = nested(key)[0] if nested(key) is not None else key
            if field_name in searched_fields:
                other = "given by the targets" if key == "goal" else "searched in space"
                raise SpecError(f"{where(loc)}: also {other}, which every config is crossed with; give it in one "
                                "place")
            if nested(key) is not None:
                continue
            if key not in fields:
                raise SpecError(f"{where(loc)}: unknown trial field (known: {', '.join(sorted(fields))})"
                                f"{did_you_mean(key, fields)}")
            if key == "seed" and (spec.repeats > 1 or spec.seeds is not None):
                raise SpecError(f"{where(loc)}: seed in a config and repeats/seeds; use one of them")
            if key == "goal" and (not isinstance(value, list) or len(value) not in (2, 3)):
                raise SpecError(f"{where(loc)}: goal is [x, y] or [x, y, z] (got {value!r})")


def _check_names(spec: SweepSpec, where: Where) -> None:
    """``target_class`` and ``optimiser``: known names, given in fixed, the space (categorical, unconditional) or
    every explicit config."""
    space = spec.space or {}
    for name, known in {"target_class": trial.target_classes(), "optimiser": trial.optimisers()}.items():
        if name in space:
            param = space[name]
            if param.values is None:
                raise SpecError(f"{where(('space', name))}: {param.kind} is numeric; {name} takes grid or choice")
            for i, v in enumerate(param.values):
                if v not in known:
                    raise SpecError(f"{where(('space', name, param.kind, i))}: unknown {name} {v!r} "
                                    f"(known: {', '.join(known)}){name_hint(name, v)}")
            if param.when is not None:
                raise SpecError(f"{where(('space', name, 'when'))}: {name} cannot be conditional")
        elif name in spec.fixed:
            if spec.fixed[name] not in known:
                raise SpecError(f"{where(('fixed', name))}: unknown {name} {spec.fixed[name]!r} "
                                f"(known: {', '.join(known)}){name_hint(name, spec.fixed[name])}")
        elif spec.configs is not None and all(name in c for c in spec.configs):
            for i, c in enumerate(spec.configs):
                if c[name] not in known:
                    raise SpecError(f"{where(('configs', i, name))}: unknown {name} {c[name]!r} "
                                    f"(known: {', '.join(known)}){name_hint(name, c[name])}")
        else:
            raise SpecError(f"{where(('fixed',))}: {name} is required (in fixed or space)")


def _check_conditions(spec: SweepSpec, where: Where) -> None:
    """Every ``when`` names a categorical searched field or a fixed one, with values it can take; no cycles."""
    space = spec.space or {}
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
            elif any(dep in c for c in spec.configs or ()):
                possible = [c[dep] for c in spec.configs if dep in c]
            else:
                raise SpecError(f"{where(loc)}: {dep} is neither searched, fixed nor set by the configs")
            for v in allowed:
                if v not in possible:
                    raise SpecError(f"{where(loc)}: {v!r} is never a value of {dep} (values: {possible})")
    _order(space, where)


def _check_search(spec: SweepSpec, where: Where) -> Plan:
    """The search algorithm against the space; the plan, with every planned (or representative) config valid."""
    space = spec.space or {}
    algorithm = spec.search.algorithm
    if algorithm == "grid":
        for name, param in space.items():
            if param.grid is None:
                raise SpecError(f"{where(('space', name))}: {param.kind} needs a sampling algorithm "
                                "(search.algorithm random, tpe, cmaes or gp); the grid algorithm takes grid only")
        if spec.search.num_samples not in (None, 1):
            raise SpecError(f"{where(('search', 'num_samples'))}: the grid algorithm runs each grid point once; "
                            "use repeats for seeds")
    if algorithm not in OPTUNA_ALGORITHMS:
        plan = plan_sweep(spec, where)
        if not plan.trials:
            raise SpecError(f"{where(('space',))}: no trial left: every target_class x optimiser pair is skipped")
        return plan
    if spec.search.num_samples is None:
        raise SpecError(f"{where(('search',))}: search.num_samples is required for {algorithm}")
    if not searched(spec):
        raise SpecError(f"{where(('search', 'algorithm'))}: {algorithm} needs a search space")
    if applicable_pairs(spec) == []:
        raise SpecError(f"{where(('space', 'optimiser'))}: no target_class x optimiser pair applies")
    configs = _representative(spec, where)
    if not configs:
        raise SpecError(f"{where(('space',))}: no trial left: every target_class x optimiser pair is skipped")
    for cfg in configs:
        validated(spec, cfg, where)
    return plan_sweep(spec, where)


def _representative(spec: SweepSpec, where: Where) -> list[dict[str, Any]]:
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

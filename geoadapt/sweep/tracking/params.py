"""What a trial's MLflow run records as its params: the trial's validated config (``TrialEntry.params``) with what
the trial actually uses written out, so that every trial run of a sweep has the same param columns and a user can
group by any of them (``mlflow.search_runs`` gives no NaN for a nominal trial beside a shifted one).

* ``env`` and ``eval_env``: every key that any trial of the sweep sets (:func:`sweep_env_keys`) on every trial, with
  the value it ran with: its own where it sets it, else the task's default (:meth:`geoadapt.tasks.Task.env_defaults`;
  ``eval_env``: what the evaluation used, the trial's ``env`` value over the default);
* ``iterations`` and ``env_steps``: the budget of each ensemble member, the optimiser's defaults filled in
  (:meth:`geoadapt.optim.base.Optimiser.resolved_budget`; None stays where the optimiser has no such budget);
* ``base_policies``: the store the trial's bases come from (``none``: the class uses no base).

Each value filled in is named in the returned list, which the run's ``geoadapt.defaulted`` tag carries with the
class's defaults: the report leaves such values out of a configuration's name and of its task condition.

:func:`trial_record` is what the tracking callback logs of a trial, and :func:`swept_params` names the columns of
the sweep's saved view in MLflow's UI (:mod:`geoadapt.mlflow.view`) from the same records, flattened by the same
function the runs' params are (:func:`~geoadapt.sweep.tracking.mlflow_runs.trial_params`): a param renamed in the
record is renamed in the view.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

from geoadapt.mlflow.run_config import RUN_CONFIG_PARAM, UNSET
from geoadapt.mlflow.tags import LAYOUT_PARAMS
from geoadapt.mlflow.view import VIEW_METRICS, RunsView
from geoadapt.sweep.tracking.mlflow_runs import trial_params

if TYPE_CHECKING:
    from geoadapt.sweep.spec.entry import TrialEntry
    from geoadapt.sweep.spec.model import SweepSpec
    from geoadapt.sweep.spec.plan import Plan

#: A parameter the task states no default of (a plugin's env): recorded as this.
UNSTATED_DEFAULT = "default"
ENV_FIELDS = ("env", "eval_env")


def sweep_env_keys(entries: Iterable[Any] | None) -> dict[str, frozenset[str]]:
    """The ``env`` and ``eval_env`` keys any of the planned entries (``TrialEntry``) sets; empty under Optuna, whose
    trials are sampled as the sweep runs (each run then records its own keys)."""
    keys: dict[str, set[str]] = {f: set() for f in ENV_FIELDS}
    for entry in entries or ():
        for f in ENV_FIELDS:
            keys[f].update(entry.params.get(f) or {})
    return {f: frozenset(v) for f, v in keys.items()}


def _env_used(params: Mapping[str, Any], keys: Mapping[str, frozenset[str]], defaults: Mapping[str, Any]
              ) -> tuple[dict[str, dict[str, Any]], list[str]]:
    env, eval_env = dict(params.get("env") or {}), dict(params.get("eval_env") or {})
    filled: list[str] = []
    used_env = {}
    for k in sorted(keys.get("env", frozenset()) | set(env)):
        used_env[k] = env[k] if k in env else defaults.get(k, UNSTATED_DEFAULT)
        if k not in env:
            filled.append(f"env.{k}")
    used_eval = {}
    for k in sorted(keys.get("eval_env", frozenset()) | set(eval_env)):
        used_eval[k] = eval_env[k] if k in eval_env else env[k] if k in env else defaults.get(k, UNSTATED_DEFAULT)
        if k not in eval_env:
            filled.append(f"eval_env.{k}")
    return {"env": used_env, "eval_env": used_eval}, filled


def used_config(params: Mapping[str, Any], keys: Mapping[str, frozenset[str]]) -> tuple[dict[str, Any], list[str]]:
    """``params`` (a validated trial config as JSON values) with what the trial uses written out (module
    docstring), and the names of the values filled in."""
    from geoadapt.adapters import ADAPTERS
    from geoadapt.optim import OPTIMISERS
    from geoadapt.optim.base import Budget
    from geoadapt.tasks import DEFAULT_TASK, get_task

    out = dict(params)
    task_name = params.get("task") or DEFAULT_TASK
    task = get_task(task_name)
    envs, filled = _env_used(params, keys, task.env_defaults())
    out.update(envs)
    optimiser = OPTIMISERS.get(params.get("optimiser", ""))
    if optimiser is not None:
        budget = Budget(env_steps=params.get("env_steps"), iterations=params.get("iterations"))
        for name, value in optimiser(params.get("optim") or {}).resolved_budget(budget, task_name).items():
            if params.get(name) is None and value is not None:
                out[name] = value
                filled.append(name)
    if params.get("base_policies") is None:
        cls = ADAPTERS.get(params.get("target_class", ""))
        store = task.store_path() if cls is not None and cls.uses_bases else None
        out["base_policies"] = str(store) if store is not None else "none"
        filled.append("base_policies")
    return out, filled


def trial_record(entry: TrialEntry, keys: Mapping[str, frozenset[str]]) -> tuple[dict[str, Any], list[str]]:
    """What a trial's run records of its config: :func:`used_config` of the entry's params, and the names of the
    values in it that came from defaults (the class's, ``entry.defaulted``, then those written out here), which the
    run's ``geoadapt.defaulted`` tag carries."""
    config, filled = used_config(entry.params, keys)
    return config, [*entry.defaulted, *filled]


def swept_params(entries: Sequence[TrialEntry]) -> list[str]:
    """The params the sweep's trial runs log (named as :func:`trial_params` names them) that the sweep varies: their
    value differs between the trials, and at least one trial sets it itself rather than taking a default (of the
    class, the task or the optimiser) or leaving it unset. So ``epsilon`` given to some trials and None in the rest
    is one, and so is ``env.friction`` set in some trials and the task's default in the rest; ``iterations`` filled
    in by each optimiser's defaults, or ``alpha`` the class default of some classes and unset in the others, are
    not. In the order the runs log them; the layout's params (``trial_key``, ...) and the config's JSON are not
    among them."""
    keys = sweep_env_keys(entries)
    values: dict[str, set[str]] = {}
    set_by_trials: set[str] = set()
    for entry in entries:
        config, defaulted = trial_record(entry, keys)
        for name, value in trial_params(config).items():
            if name == RUN_CONFIG_PARAM or name in LAYOUT_PARAMS:
                continue
            values.setdefault(name, set()).add(value)
            if name not in defaulted and value not in UNSET:
                set_by_trials.add(name)
    return [name for name, seen in values.items() if len(seen) > 1 and name in set_by_trials]


def _entries(spec: SweepSpec, plan: Plan) -> Sequence[TrialEntry]:
    """The planned trials; under model-based search, whose trials are sampled as it runs, the representative
    configs its spec check validates (every categorical combination, numeric ranges at both ends)."""
    if plan.trials:
        return plan.trials
    from geoadapt.sweep.spec.check import _representative
    from geoadapt.sweep.spec.plan import validated

    return [validated(spec, cfg) for cfg in _representative(spec, lambda loc: ".".join(map(str, loc)))]


def sweep_view(spec: SweepSpec, plan: Plan) -> RunsView:
    """The sweep's view of MLflow's runs table: its swept params and its metric, then those of
    :data:`~geoadapt.mlflow.view.VIEW_METRICS` its trials report, sorted by its metric."""
    from geoadapt.sweep.spec.check import known_metrics

    reported = known_metrics(spec)
    metrics = [spec.metric, *(m for m in VIEW_METRICS if m != spec.metric and m in reported)]
    entries = _entries(spec, plan)
    return RunsView(f"Sweep {spec.name}", tuple(swept_params(entries)), tuple(metrics), spec.metric, spec.mode,
                    max((len(e.name) for e in plan.trials or ()), default=0))

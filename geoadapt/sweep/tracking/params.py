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
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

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

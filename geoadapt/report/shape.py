"""The report's shaping of runs: groups, curves, task conditions and labels (pure functions of the runs)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

from geoadapt.adapters.soft_switch import DEFAULT_ALPHA
from geoadapt.report.runs import NON_CONFIG_PARAMS, QUIET_DEFAULTS, SUCCESS, THRESHOLD, TrialRun, _is_condition


def mean_ci(values: Sequence[float], seed: int = 0) -> tuple[float, float, float]:
    """Mean and its 95% bootstrap confidence interval across seeds (the interval is the mean for n < 2)."""
    x = np.asarray(values, dtype=float)
    mean = float(x.mean())
    if len(x) < 2 or np.all(x == x[0]):
        return mean, mean, mean
    from scipy.stats import bootstrap

    res = bootstrap((x,), np.mean, confidence_level=0.95, n_resamples=2000, method="percentile",
                    rng=np.random.default_rng(seed))
    return mean, float(res.confidence_interval.low), float(res.confidence_interval.high)


def _group(trials: Iterable[TrialRun], key) -> dict[Any, list[TrialRun]]:
    groups: dict[Any, list[TrialRun]] = defaultdict(list)
    for t in trials:
        groups[key(t)].append(t)
    return dict(groups)


def sample_efficiency(trials: Sequence[TrialRun]) -> dict[str, list[tuple[int, float, float, float, int]]]:
    """Per method: ``(demo_timesteps, mean, ci_low, ci_high, n_seeds)`` sorted by demo timesteps (the runs whose
    optimiser learns from demos)."""
    out: dict[str, list] = {}
    demo_users = [t for t in trials if t.learns_from_demos]
    with_goal = _varies(demo_users, "goal")
    for method, runs in sorted(_group(demo_users, lambda t: _curve_label(t, with_goal)).items()):
        points = []
        for demos, group in sorted(_group(runs, _demo_size).items()):
            mean, lo, hi = mean_ci([t.metrics[SUCCESS] for t in group])
            points.append((demos, mean, lo, hi, len(group)))
        out[method] = points
    return out


#: what a curve's x is, and fields that are the same experiment whatever their value
_CURVE_FREE = NON_CONFIG_PARAMS | {"demo_timesteps", "demo_episodes", "target_class", "optimiser", "goal", "task"}


#: the name of the task condition nothing is changed in, in every figure and table
NOMINAL = "nominal"


def condition_text(condition: Sequence[tuple[str, str]]) -> str:
    """``goal (15, 26); friction=0.4, mass=1800; eval start_radius=15``; ``nominal`` when nothing is set."""
    goal = [v for k, v in condition if k == "goal"]
    env = [f"{k.removeprefix('env.')}={v}" for k, v in condition if k.startswith("env.")]
    evaluation = [f"eval {k.removeprefix('eval_env.')}={v}" for k, v in condition if k.startswith("eval_env.")]
    parts = [f"goal ({', '.join(f'{float(c):.3g}' for c in goal[0].split(','))})"] if goal else []
    parts += [", ".join(env)] if env else []
    parts += [", ".join(evaluation)] if evaluation else []
    return "; ".join(parts) or NOMINAL


def _conditions(trials: Iterable[TrialRun]) -> list[tuple[tuple[str, str], ...]]:
    """The distinct task conditions of the runs, in order: those that differ from run to run only (a goal every run
    shares is no condition)."""
    trials = list(trials)
    varying = {k for k in {k for t in trials for k, _ in t.condition} if _varies(trials, k)}
    return sorted({tuple((k, v) for k, v in t.condition if k in varying) for t in trials})


def _varies(trials: Sequence[TrialRun], key: str) -> bool:
    """Whether ``key`` differs between the runs: an env setting given in some and not in others does (they ran at
    the default); a goal only where two runs name different ones (runs logged without it ran on the default)."""
    values = {dict(t.condition).get(key) for t in trials}
    return len(values - {None}) > 1 if key == "goal" else len(values) > 1


def _condition_of(t: TrialRun, conditions: Sequence[tuple[tuple[str, str], ...]]) -> tuple[tuple[str, str], ...]:
    keys = {k for c in conditions for k, _ in c}
    return tuple((k, v) for k, v in t.condition if k in keys)


def _demo_size(t: TrialRun) -> int:
    """A run's x on a sample-efficiency curve: its demo episodes, else its demo timesteps."""
    return int(t.number("demo_episodes") or t.number("demo_timesteps") or 0)


def _data_size(t: TrialRun) -> str:
    """A run's demo size for a table's cell; for a run that learns from no demos, none, and its env steps."""
    if t.learns_from_demos:
        return str(_demo_size(t))
    return f"none ({int(t.metrics.get('data/env_steps', 0)):,} env steps)"


def _curve_label(t: TrialRun, with_goal: bool = False, method_only: bool = False) -> str:
    """``class + optimiser``, with the run's other given settings (``ε=0.1, α=0.5``, ...) when it has any: runs
    that differ in anything but the demo size and the seed are separate curves, never pooled. ``with_goal``: the
    goal too (an experiment over several); ``method_only``: none of the task's settings (a table by condition)."""
    free = _CURVE_FREE - ({"goal"} if with_goal and not method_only else set())
    extra = {k: v for k, v in t.params.items() if k not in free and k not in t.defaulted
             and QUIET_DEFAULTS.get(k) != v
             and not (method_only and _is_condition(k))}
    label = t.method + (" (episodes)" if t.number("demo_episodes") else "")
    return label + (f" ({', '.join(f'{k}={v}' for k, v in sorted(extra.items()))})" if extra else "")


def _fmt_mean_ci(values: Sequence[float]) -> str:
    """``mean [low, high]`` over seeds; one seed has no interval and says so."""
    mean, lo, hi = mean_ci(values)
    return f"{mean:.3f} [{lo:.3f}, {hi:.3f}]" if len(values) > 1 else f"{mean:.3f} (1 seed: no interval)"


def demos_needed(curve: Sequence[tuple[int, float, float, float, int]], threshold: float = THRESHOLD) -> int | None:
    """The smallest demo count whose mean success reaches ``threshold`` (None if none does)."""
    hits = [d for d, mean, *_ in curve if mean >= threshold]
    return min(hits) if hits else None


def _alpha(t: TrialRun) -> float:
    """The switching loss's alpha: the param (recorded since the values used are), else the class's default (older
    runs recorded None for it)."""
    value = t.number("alpha")
    if value is not None:
        return value
    cls = t.adapter_class
    default = cls.fields_model.model_fields["alpha"].default if t.has_field("alpha") and cls else DEFAULT_ALPHA
    return float(default)


def _by_epsilon(trials: Iterable[TrialRun], alpha: float | None = DEFAULT_ALPHA) -> dict[float, list[TrialRun]]:
    """The runs of the classes with an epsilon (hard switching) by epsilon, at one alpha (None: all alphas)."""
    runs = [t for t in trials if t.has_field("epsilon") and (alpha is None or _alpha(t) == alpha)]
    return dict(sorted(_group(runs, lambda t: t.number("epsilon") or 0.0).items()))




# -- what varies, for figures' labels --------------------------------------------------------------------------
def run_settings(t: TrialRun, with_goal: bool = False, conditions: bool = True) -> tuple[tuple[str, str], ...]:
    """The settings a run was given beyond its class, optimiser, demo size and seed (what :func:`_curve_label`
    names): runs that differ in any of them are separate lines. ``conditions``: the task's (``env.*``) too."""
    free = _CURVE_FREE - ({"goal"} if with_goal else set())
    return tuple(sorted((k, v) for k, v in t.params.items() if k not in free and k not in t.defaulted
                        and QUIET_DEFAULTS.get(k) != v
                        and (conditions or not _is_condition(k))))


def varying(trials: Iterable[TrialRun], setting: Callable[[TrialRun], Sequence[tuple[str, str]]]) -> set[str]:
    """The names of the settings whose value differs between the runs (a setting some runs lack differs)."""
    given = [dict(setting(t)) for t in trials]
    return {k for k in {k for d in given for k in d} if len({d.get(k) for d in given}) > 1}


def labeller(trials: Sequence[TrialRun], head: Callable[[TrialRun], str],
             setting: Callable[[TrialRun], Sequence[tuple[str, str]]],
             scope: Callable[[TrialRun], Any] | None = None) -> Callable[[TrialRun], str]:
    """A run's line label: ``head`` (e.g. its class) and only the settings that vary between the runs of its
    ``scope`` (default: of its head; Fig. 1's is class and optimiser, whose settings, ``optim.*``, differ anyway); a
    setting every run of it shares is no part of the label. Runs with one label in one scope share every setting."""
    scope = scope or head
    keys = {s: varying(group, setting) for s, group in _group(trials, scope).items()}

    def label(t: TrialRun) -> str:
        shown = [f"{k}={v}" for k, v in setting(t) if k in keys.get(scope(t), ())]
        return head(t) + (f" ({', '.join(shown)})" if shown else "")

    return label


def seed_stats(group: Sequence[TrialRun], metric: str = SUCCESS) -> tuple[float, float, float, int]:
    """``(mean, ci_low, ci_high, n)`` of ``metric`` over a group of seeds."""
    return (*mean_ci([t.metrics[metric] for t in group]), len(group))

"""``results.md``: the best configuration per class, the demos each method needs, hard switching per epsilon, and
the runs that are missing or incomplete (the comparisons across methods and task conditions: :mod:`.comparisons`)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from geoadapt.report.comparisons import _condition_table, _geometry_table, _trust_table, geometry_applies
from geoadapt.report.runs import NON_CONFIG_PARAMS, QUIET_DEFAULTS, SUCCESS, SWITCH_RATE, THRESHOLD, SweepRuns, TrialRun
from geoadapt.report.shape import (
    _alpha,
    _by_epsilon,
    _condition_of,
    _conditions,
    _data_size,
    _demo_size,
    _fmt_mean_ci,
    _group,
    condition_text,
    demos_needed,
    sample_efficiency,
)
from geoadapt.stats import iqm


def _fmt_config(trial: TrialRun) -> str:
    """The trial's config as given, as ``k=v`` pairs (no class default filled in); demo timesteps as the trial used
    them (an optimiser that learns from no demos uses none)."""
    params = dict(trial.params)
    used = trial.metrics.get("data/demo_timesteps")
    if used is not None:
        if used:
            params["demo_timesteps"] = str(int(used))
        else:
            params.pop("demo_timesteps", None)
    keep = {k: v for k, v in params.items() if k not in NON_CONFIG_PARAMS | {"target_class", "goal", "task"}
            and k not in trial.defaulted and QUIET_DEFAULTS.get(k) != v}
    return ", ".join(f"{k}={v}" for k, v in sorted(keep.items()))


def results_table(runs: SweepRuns) -> str:
    """The results of one experiment; an experiment over several tasks gets one table per task, never pooled."""
    if len(runs.tasks) > 1:
        head = f"# Results: experiment `{runs.experiment}`"
        return "\n".join(_task_table(runs.of_task(task)).replace(head, f"{head}, task `{task}`", 1)
                         for task in runs.tasks)
    return _task_table(runs)


@dataclass(frozen=True)
class TableSection:
    """One part of ``results.md``: whether it applies to the runs at hand, and its lines when it does."""

    name: str
    applies: Callable[[SweepRuns], bool]
    render: Callable[[SweepRuns], list[str]]


def _from_demos(runs: SweepRuns) -> list[TrialRun]:
    return [t for t in runs.complete if t.learns_from_demos]


def _online(runs: SweepRuns) -> list[TrialRun]:
    """Runs that learn from env steps and no demos: another kind of data, ranked apart."""
    return [t for t in runs.complete if not t.learns_from_demos]


def _scratch_ppo(runs: SweepRuns) -> list[TrialRun]:
    return [t for t in runs.complete if t.from_scratch_online]


def _ppo_line(runs: SweepRuns) -> list[str]:
    scratch = _scratch_ppo(runs)
    steps = int(np.mean([t.metrics.get("data/env_steps", 0) for t in scratch]))
    return ["", f"PPO from scratch (no demos): success {_fmt_mean_ci([t.metrics[SUCCESS] for t in scratch])} "
                f"after {steps:,} env steps."]


def _missing_table(runs: SweepRuns) -> list[str]:
    lines = ["", "## Missing or incomplete runs", ""]
    if not runs.incomplete:
        return lines + ["None: every trial run finished with its metrics."]
    lines += ["| run | status | config | seed |", "| --- | --- | --- | ---: |"]
    for t in sorted(runs.incomplete, key=lambda t: t.name):
        lines.append(f"| {t.name} | {t.status} | {t.method}, {_fmt_config(t)} | {t.params.get('seed')} |")
    return lines


#: ``results.md``, in order; each section says whether it applies (a table with no row is never written)
TABLES: list[TableSection] = [
    TableSection("best", lambda r: bool(_from_demos(r)),
                 lambda r: _best_table("Best configuration per target class", _from_demos(r))),
    TableSection("online", lambda r: bool(_online(r)),
                 lambda r: _best_table("Learning from the target's reward alone (env steps, no demos)", _online(r))),
    TableSection("needed", lambda r: bool(_from_demos(r)), lambda r: _needed_table(r.complete)),
    # over several task conditions PPO from scratch is a row per condition, in the table by task condition
    TableSection("ppo", lambda r: bool(_scratch_ppo(r)) and len(_conditions(_scratch_ppo(r))) == 1, _ppo_line),
    TableSection("epsilon", lambda r: any(t.has_field("epsilon") for t in r.complete),
                 lambda r: _epsilon_table(r.complete)),
    TableSection("conditions", lambda r: len(_conditions(r.complete)) > 1, lambda r: _condition_table(r.complete)),
    TableSection("geometry", lambda r: geometry_applies(r.complete), lambda r: _geometry_table(r.complete)),
    TableSection("trust", lambda r: bool(_from_demos(r)), lambda r: _trust_table(r.complete)),
    TableSection("missing", lambda r: True, _missing_table),
]


def _task_table(runs: SweepRuns) -> str:
    complete = runs.complete
    lines = [f"# Results: experiment `{runs.experiment}`", "",
             f"{len(runs.trials)} trial runs: {len(complete)} complete, {len(runs.incomplete)} missing or incomplete."]
    for section in TABLES:
        if section.applies(runs):
            lines += section.render(runs)
    return "\n".join(lines) + "\n"


def _best_table(title: str, trials: Sequence[TrialRun]) -> list[str]:
    """Each class's best configuration on each task condition (the goal, ``env``, ``eval_env``): a condition is
    what a method is tested on, not one of its settings, so the best is chosen within a condition; a column of
    conditions only where the runs hold several."""
    conditions = _conditions(trials)
    several = len(conditions) > 1
    lines = ["", f"## {title}", "",
             f"| class |{' task condition |' if several else ''} best configuration | seeds | "
             "success (mean [95% CI]) | IQM | switch rate |",
             f"| --- |{' --- |' if several else ''} --- | ---: | --- | ---: | ---: |"]
    for cls, group in sorted(_group(trials, lambda t: t.target_class).items()):
        for cond, runs in sorted(_group(group, lambda t: _condition_of(t, conditions)).items()):
            configs = _group(runs, lambda t: t.config_key())
            best = max(configs.values(), key=lambda g: (np.mean([t.metrics[SUCCESS] for t in g]), len(g)))
            values = [t.metrics[SUCCESS] for t in best]
            switch = np.mean([t.metrics.get(SWITCH_RATE, 0.0) for t in best])
            where = f" {condition_text(cond)} |" if several else ""
            lines.append(f"| {cls} |{where} {_fmt_config(best[0])} | {len(best)} | {_fmt_mean_ci(values)} | "
                         f"{iqm(values):.3f} | {switch:.4f} |")
    return lines


def _needed_table(trials: Sequence[TrialRun]) -> list[str]:
    lines = ["", f"## Demo timesteps needed for >= {THRESHOLD:.0%} mean success", "",
             "| class + optimiser | demo timesteps tried | success at each (mean over seeds) | seeds | needed |",
             "| --- | --- | --- | --- | ---: |"]
    for method, curve in sample_efficiency(trials).items():
        needed = demos_needed(curve)
        tried = ", ".join(str(p[0]) for p in curve)
        rates = ", ".join(f"{p[1]:.2f}" for p in curve)
        seeds = ", ".join(str(p[4]) for p in curve)
        lines.append(f"| {method} | {tried} | {rates} | {seeds} | {needed if needed is not None else 'not reached'} |")
    return lines


def _epsilon_table(trials: Sequence[TrialRun]) -> list[str]:
    """Hard switching per ε, α, optimiser and demo size (one row per experiment, never averaged over them)."""
    groups = _by_epsilon(trials, alpha=None)
    if not groups:
        return []
    lines = ["", "## Hard switching against ε", "",
             "| ε | α | optimiser | demo timesteps | runs | success | switch rate |",
             "| ---: | --- | --- | ---: | ---: | ---: | ---: |"]
    for eps, group in groups.items():
        by_setting = _group(group, lambda t: (f"{_alpha(t):g}", t.optimiser, _demo_size(t) if t.learns_from_demos
                                              else -1, _data_size(t)))
        for (alpha, opt, _, demos), sub in sorted(by_setting.items()):
            success = np.mean([t.metrics[SUCCESS] for t in sub])
            rates = [t.metrics[SWITCH_RATE] for t in sub if SWITCH_RATE in t.metrics]
            switch = f"{np.mean(rates):.4f}" if len(rates) == len(sub) else "-"  # a run that reported none: no mean
            lines.append(f"| {eps:g} | {alpha} | {opt} | {demos} | {len(sub)} | {success:.3f} | {switch} |")
    return lines



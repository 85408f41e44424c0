"""``geoadapt report``: the paper's figures and a results table, read from a sweep's MLflow runs.

Every number comes from an MLflow trial run (tag ``geoadapt.role = trial``) of the experiment; runs that
failed, were killed or lack a final metric are listed as such in the table, never silently dropped.

* ``fig1_sample_efficiency.png``: success rate against demo timesteps, one line per class x optimiser, the mean
  across seeds with a 95% bootstrap confidence band (``scipy.stats.bootstrap``), PPO from scratch marked at its
  env-step count (the paper's Fig. 1).
* ``fig2_cargoal.png``: a CarGoal frame with the base goals, the target goal and one adapted trajectory (Fig. 2).
* ``fig3_switching_training.png``: hard-switching success over training for each epsilon (Fig. 3).
* ``fig4_switch_rate.png``: switch rate (switches per step) against epsilon, soft switching for reference (Fig. 4).
* ``fig5_generalisation.png`` (an experiment over several task conditions: goals, ``env``, ``eval_env``): a panel
  per condition, a line per method against the demo size.
* ``results.md``: the best configuration per class, the demo timesteps each class x optimiser needs for >= 90%
  success, which method to trust (pairs at each demo size), and the runs that are missing or incomplete; over
  several task conditions, each method on each task, and geometry against learning from scratch on each, methods
  only ever compared on the same task.
"""

from __future__ import annotations

import json
import math
import tempfile
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from itertools import product
from pathlib import Path
from typing import Any

import numpy as np

from geoadapt.adapters import ADAPTERS, Adapter
from geoadapt.adapters.soft_switch import DEFAULT_ALPHA
from geoadapt.errors import UsageError
from geoadapt.files import atomic_open
from geoadapt.goals import Goal
from geoadapt.optim import OPTIMISERS, Optimiser
from geoadapt.stats import compare, iqm
from geoadapt.tasks import DEFAULT_TASK, TaskError, get_task

SUCCESS = "eval/success_rate"
SWITCH_RATE = "eval/switch_rate"
THRESHOLD = 0.9
#: Trial params that do not define a configuration (seeds are what a configuration is repeated over).
NON_CONFIG_PARAMS = {"seed", "eval_episodes", "train_eval_episodes", "base_policies", "trial_key", "name"}
#: Trial fields shown only when set to other than their default (``selection``'s is ``states``; runs logged before
#: the field existed, which have no such param, selected by ``train`` and say so nowhere).
QUIET_DEFAULTS = {"selection": "states"}
#: Tag of a trial run listing the params its class's defaults filled in (``TrialConfig.defaulted``): the table
#: shows a configuration as it was given, so those are left out as the ``None`` of older runs are.
DEFAULTED_TAG = "geoadapt.defaulted"


@dataclass
class TrialRun:
    """One trial's MLflow run, reduced to what the report reads."""

    run_id: str
    name: str
    status: str
    params: dict[str, str]
    metrics: dict[str, float]
    history: dict[str, list[tuple[int, float]]] = field(default_factory=dict)
    defaulted: frozenset[str] = frozenset()
    """params filled in from the class's defaults (not given in the trial's config)"""

    @property
    def task(self) -> str:
        """The task the trial ran on (runs logged before tasks were named ran on CarGoal)."""
        return self.params.get("task", DEFAULT_TASK)

    @property
    def target_class(self) -> str:
        return self.params.get("target_class", "?")

    @property
    def optimiser(self) -> str:
        return self.params.get("optimiser", "?")

    @property
    def method(self) -> str:
        return f"{self.target_class} + {self.optimiser}"

    # -- traits of the run's class and optimiser, looked up in the registries by the params' names ---------------
    @property
    def adapter_class(self) -> type[Adapter] | None:
        """The run's target class (None: a name no longer registered)."""
        return ADAPTERS.get(self.target_class)

    @property
    def optimiser_class(self) -> type[Optimiser] | None:
        return OPTIMISERS.get(self.optimiser)

    def has_field(self, name: str) -> bool:
        """Whether the run's class has the trial field ``name`` of its own (e.g. ``epsilon``)."""
        cls = self.adapter_class
        return cls is not None and name in cls.fields_model.model_fields

    @property
    def learns_from_demos(self) -> bool:
        """The run's optimiser learns from demos (an unknown one is counted as if it did)."""
        opt = self.optimiser_class
        return opt is None or opt.learns_from_demos

    @property
    def drawn_first(self) -> bool:
        """Fig. 2 draws a trajectory of the classes that ask for it first (``Adapter.report_trajectory_first``)."""
        cls = self.adapter_class
        return cls is not None and cls.report_trajectory_first

    @property
    def geometric(self) -> bool:
        """The run's class is one of the geometric classes (``Adapter.geometric``)."""
        cls = self.adapter_class
        return cls is not None and cls.geometric

    @property
    def condition(self) -> tuple[tuple[str, str], ...]:
        """The task the method was tested on, the method aside: the goal and the env and eval_env settings given."""
        return tuple(sorted((k, v) for k, v in self.params.items() if _is_condition(k) and k not in self.defaulted
                            and v not in ("None", "{}", "")))

    @property
    def from_scratch_online(self) -> bool:
        """A class with no base trained by an optimiser with an env-step budget and no demos (PPO from scratch):
        the reference line of Fig. 1."""
        cls, opt = self.adapter_class, self.optimiser_class
        return cls is not None and opt is not None and not cls.uses_bases and opt.uses_env and not opt.learns_from_demos

    def number(self, key: str) -> float | None:
        value = self.params.get(key)
        if value in (None, "None", ""):
            return None
        try:
            return float(value)
        except ValueError:
            return None

    @property
    def complete(self) -> bool:
        value = self.metrics.get(SUCCESS)
        return self.status == "FINISHED" and value is not None and math.isfinite(value)

    def config_key(self) -> tuple[tuple[str, str], ...]:
        """The configuration, seeds aside; the task as :attr:`task` reads it (absent in runs before tasks)."""
        return tuple(sorted([(k, v) for k, v in self.params.items() if k not in NON_CONFIG_PARAMS | {"task"}
                             and QUIET_DEFAULTS.get(k) != v] + [("task", self.task)]))


@dataclass
class SweepRuns:
    experiment: str
    experiment_id: str
    parent_run_ids: list[str]
    trials: list[TrialRun]

    @property
    def complete(self) -> list[TrialRun]:
        return [t for t in self.trials if t.complete]

    @property
    def incomplete(self) -> list[TrialRun]:
        return [t for t in self.trials if not t.complete]

    @property
    def tasks(self) -> list[str]:
        return sorted({t.task for t in self.trials})

    def of_task(self, task: str) -> SweepRuns:
        """The runs of one task: a table never pools trials of unlike tasks."""
        return SweepRuns(self.experiment, self.experiment_id, self.parent_run_ids,
                         [t for t in self.trials if t.task == task])


def load_sweep_runs(client: Any, experiment: str) -> SweepRuns:
    """Read the experiment's trial runs (and hard-switching success histories) through ``MlflowClient``."""
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        raise UsageError(f"--experiment: no MLflow experiment named {experiment!r} at this tracking URI")
    runs = client.search_runs([exp.experiment_id], max_results=50000)
    parents = [r.info.run_id for r in runs if r.data.tags.get("geoadapt.role") == "sweep"]
    trials = []
    for r in runs:
        if r.data.tags.get("geoadapt.role") != "trial":
            continue
        trial = TrialRun(
            run_id=r.info.run_id,
            name=r.info.run_name or r.info.run_id,
            status=r.info.status,
            params=dict(r.data.params),
            metrics=dict(r.data.metrics),
            defaulted=frozenset(n for n in r.data.tags.get(DEFAULTED_TAG, "").split(",") if n),
        )
        if trial.has_field("epsilon"):  # Fig. 3: success over training, per epsilon
            trial.history[SUCCESS] = [(m.step, m.value) for m in client.get_metric_history(trial.run_id, SUCCESS)]
        trials.append(trial)
    if not trials:
        raise UsageError(f"--experiment: experiment {experiment!r} has no trial runs (has its sweep run?)")
    return SweepRuns(experiment, exp.experiment_id, parents, trials)


# -- statistics -------------------------------------------------------------------------------------------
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


def _is_condition(key: str) -> bool:
    """A param of the task a method is tested on (the goal, ``env.*``, ``eval_env.*``), not of the method."""
    return key == "goal" or key.startswith(("env.", "eval_env."))


def condition_text(condition: Sequence[tuple[str, str]]) -> str:
    """``goal (15, 26); friction=0.4, mass=1800; eval start_radius=15``; ``default`` when nothing is set."""
    goal = [v for k, v in condition if k == "goal"]
    env = [f"{k.removeprefix('env.')}={v}" for k, v in condition if k.startswith("env.")]
    evaluation = [f"eval {k.removeprefix('eval_env.')}={v}" for k, v in condition if k.startswith("eval_env.")]
    parts = [f"goal ({', '.join(f'{float(c):.3g}' for c in goal[0].split(','))})"] if goal else []
    parts += [", ".join(env)] if env else []
    parts += [", ".join(evaluation)] if evaluation else []
    return "; ".join(parts) or "default"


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
             and v not in ("None", "{}", "") and QUIET_DEFAULTS.get(k) != v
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


# -- figures ------------------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    _plt().close(fig)
    return path


def fig_sample_efficiency(trials: Sequence[TrialRun], path: Path) -> Path:
    """One panel per optimiser, one line per target class (the same colour in every panel), 95% bands."""
    plt = _plt()
    curves = sample_efficiency(trials)
    by_opt: dict[str, dict[str, list]] = {}
    for method, points in curves.items():
        cls, _, rest = method.partition(" + ")
        opt, _, extra = rest.partition(" (")  # a curve's own settings stay on its line, not on its panel
        by_opt.setdefault(opt, {})[f"{cls} ({extra}" if extra else cls] = points
    classes = sorted({cls for panel in by_opt.values() for cls in panel})
    palette = plt.get_cmap("tab10").colors
    colours = {c: palette[i % len(palette)] for i, c in enumerate(classes)}
    # lines that coincide (several classes at 1.0) stay visible: own marker and dash, and a small offset in x
    styles = {c: ("osD^vPX*"[i % 8], ["-", "--", "-.", ":"][i % 4], 1.0 + 0.035 * (i - (len(classes) - 1) / 2))
              for i, c in enumerate(classes)}
    n = max(1, len(by_opt))
    fig, axes = plt.subplots(1, n, figsize=(2.6 * n + 2.2, 3.8), sharey=True, squeeze=False)
    scratch_ppo = [t for t in trials if t.from_scratch_online]
    ppo_mean = mean_ci([t.metrics[SUCCESS] for t in scratch_ppo])[0] if scratch_ppo else None
    ticks = sorted({p[0] for points in curves.values() for p in points if p[0] > 0})
    for ax, (opt, panel) in zip(axes[0], sorted(by_opt.items()), strict=False):
        for cls, points in sorted(panel.items()):
            marker, dash, shift = styles[cls]
            x = [p[0] * shift for p in points]
            ax.plot(x, [p[1] for p in points], marker=marker, markersize=3.5, linestyle=dash, label=cls,
                    color=colours[cls])
            ax.fill_between(x, [p[2] for p in points], [p[3] for p in points], alpha=0.15, color=colours[cls])
        if ppo_mean is not None:
            ax.axhline(ppo_mean, color="k", linestyle="--", linewidth=1)
        ax.set_xscale("log")
        if ticks:
            ax.set_xticks(ticks, [str(t) for t in ticks], fontsize=7)
            ax.minorticks_off()
        ax.set_title(opt, fontsize=10)
        ax.set_xlabel("demo timesteps", fontsize=8)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("success rate")
    handles = [plt.Line2D([], [], color=colours[c], marker=styles[c][0], linestyle=styles[c][1], markersize=3.5,
                          label=c) for c in classes]
    if ppo_mean is not None:
        steps = int(np.mean([t.metrics.get("data/env_steps", 0) for t in scratch_ppo]))
        handles.append(plt.Line2D([], [], color="k", linestyle="--", label=f"PPO from scratch:\n{ppo_mean:.0%} after "
                                  f"{steps:,}\nenv steps"))
    fig.legend(handles=handles, loc="center right", fontsize=8, frameon=False)
    fig.suptitle("Success against demonstration data (mean, 95% bootstrap CI over seeds)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1 - 2.0 / (2.6 * n + 2.2), 1))
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def fig_generalisation(trials: Sequence[TrialRun], path: Path) -> Path | None:
    """An experiment over several task conditions: one panel per condition (a row per goal where goals vary), one
    line per method against the demo size (mean, 95% band over seeds), a method that learns from env steps alone
    as a dashed level; None when the experiment has one condition."""
    conditions = _conditions(trials)
    if len(conditions) < 2:
        return None
    plt = _plt()
    goals = sorted({dict(c).get("goal") for c in conditions}, key=str)
    rests = sorted({tuple(kv for kv in c if kv[0] != "goal") for c in conditions})
    methods = sorted({_curve_label(t, method_only=True) for t in trials})
    short = {_curve_label(t, method_only=True): t.method for t in trials}  # the legend's names, where unambiguous
    if len(set(short.values())) < len(methods):
        short = {m: m for m in methods}
    palette = plt.get_cmap("tab10").colors
    colours = {m: palette[i % len(palette)] for i, m in enumerate(methods)}
    markers = {m: "osD^vPX*"[i % 8] for i, m in enumerate(methods)}
    sizes = sorted({_demo_size(t) for t in trials if t.learns_from_demos and _demo_size(t) > 0})
    fig, axes = plt.subplots(len(goals), len(rests), figsize=(2.4 * len(rests) + 2.6, 2.3 * len(goals) + 0.8),
                             sharex=True, sharey=True, squeeze=False)
    panels = _group(trials, lambda t: (dict(c := _condition_of(t, conditions)).get("goal"),
                                       tuple(kv for kv in c if kv[0] != "goal")))
    for (i, goal), (j, rest) in product(enumerate(goals), enumerate(rests)):
        ax = axes[i][j]
        runs = panels.get((goal, rest), [])
        for k, (method, group) in enumerate(sorted(_group(runs, lambda t: _curve_label(t, method_only=True)).items())):
            demo = [t for t in group if t.learns_from_demos]
            if not demo:
                ax.axhline(mean_ci([t.metrics[SUCCESS] for t in group])[0], color=colours[method], linestyle="--",
                           linewidth=1)
                continue
            points = [(size, *mean_ci([t.metrics[SUCCESS] for t in g]))
                      for size, g in sorted(_group(demo, _demo_size).items())]
            x = [p[0] * (1.0 + 0.03 * (k - len(methods) / 2)) for p in points]  # equal lines stay visible
            ax.plot(x, [p[1] for p in points], marker=markers[method], markersize=3, linewidth=1,
                    color=colours[method])
            ax.fill_between(x, [p[2] for p in points], [p[3] for p in points], alpha=0.1, color=colours[method])
        ax.set_xscale("log")
        ax.set_xticks(sizes, [str(v) for v in sizes], fontsize=7)
        ax.minorticks_off()
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.set_title(condition_text(rest) if rest else "nominal", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("expert episodes" if any(t.number("demo_episodes") for t in trials) else "demo timesteps",
                      fontsize=8)
    for row, goal in zip(axes, goals, strict=True):
        row[0].set_ylabel(f"{condition_text((('goal', goal),)) if goal else ''}\nsuccess rate", fontsize=8)
    handles = [plt.Line2D([], [], color=colours[m], marker=markers[m], markersize=3, label=short[m])
               for m in methods]
    fig.legend(handles=handles, loc="center right", fontsize=6, frameon=False)
    fig.suptitle("Success on each task condition (mean, 95% bootstrap CI over seeds; dashed: no demos)", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1 - 2.5 / (2.4 * len(rests) + 2.6), 0.97))
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def fig_task(task: str, trajectory: Sequence[Sequence[float]] | None, goal: Sequence[float] | None, path: Path,
             label: str = "") -> Path:
    """A task's adapted trajectory: on the task's own scene where it draws one (``Task.trajectory_frame``:
    CarGoal's arena), else seen from above; the base goals and the target with it."""
    try:
        spec = get_task(task, require=False)
    except TaskError:
        spec = None
    drawn = spec.trajectory_frame(trajectory, goal) if spec is not None and goal is not None else None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.2, 5.4))
    if drawn is not None:
        ax.imshow(drawn[0], extent=drawn[1])
    else:
        if trajectory:
            path_xy = np.asarray(trajectory, dtype=float)[:, :2]
            ax.plot(path_xy[:, 0], path_xy[:, 1], color="k", lw=1.2, label="adapted policy")
            ax.plot(*path_xy[0], "ko", ms=4)
        for g in spec.base_goals if spec is not None else ():
            ax.plot(g[0], g[1], "o", color="tab:blue", ms=9)
        if goal is not None:
            ax.plot(goal[0], goal[1], "o", color="tab:green", ms=11)
        ax.set_aspect("equal")
    ax.set_title(f"{task}: base goals (blue), target (green)\n{label}", fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    return _save(fig, path)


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


def fig_switching_training(trials: Sequence[TrialRun], path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    drawn = 0
    for eps, runs in _by_epsilon(trials).items():
        # runs evaluated during training only (eval_every): a run's final score alone is no training curve, and
        # optimisers (whose iterations differ) are lines of their own
        for opt, group in sorted(_group([t for t in runs if len(t.history.get(SUCCESS, [])) > 2],
                                        lambda t: t.optimiser).items()):
            histories = [t.history[SUCCESS] for t in group]
            steps = sorted({s for h in histories for s, _ in h})
            means = [np.mean([v for h in histories for s, v in h if s == step]) for step in steps]
            ax.plot(steps, means, marker=".", label=f"ε = {eps:g} ({opt}, {len(group)} runs)")
            drawn += 1
    if not drawn:
        ax.text(0.5, 0.5, "no evaluation during training logged (eval_every unset)", ha="center", va="center",
                transform=ax.transAxes)
    ax.set_xlabel("training iteration")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"Hard switching (α = {DEFAULT_ALPHA:g}): success during training, per ε (mean over seeds)",
                 fontsize=10)
    if drawn:
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def fig_switch_rate(trials: Sequence[TrialRun], path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    groups = _by_epsilon(trials)
    eps = list(groups)
    stats = [mean_ci([t.metrics[SWITCH_RATE] for t in groups[e]]) for e in eps]
    if eps:
        ax.errorbar(eps, [s[0] for s in stats], yerr=[[s[0] - s[1] for s in stats], [s[2] - s[0] for s in stats]],
                    marker="o", capsize=3, label="hard switching")
    # the reference: switching classes with no hysteresis (soft switching acts with the argmax)
    soft = [t.metrics[SWITCH_RATE] for t in trials if t.adapter_class is not None and t.adapter_class.multi_base
            and not t.has_field("epsilon") and SWITCH_RATE in t.metrics]
    if soft:
        ax.axhline(float(np.mean(soft)), color="gray", linestyle="--", label="soft switching (argmax)")
    ax.set_xlabel("ε (hysteresis)")
    ax.set_ylabel("switches per step")
    ax.set_title(f"Switch rate against ε, α = {DEFAULT_ALPHA:g} (mean, 95% CI over seeds)", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


# -- the table --------------------------------------------------------------------------------------------
def _fmt_config(trial: TrialRun) -> str:
    """The trial's config as given, as ``k=v`` pairs (no class default filled in); demo timesteps as the trial used
    them (an optimiser that learns from no demos uses none)."""
    params = dict(trial.params)
    used = trial.metrics.get("data/demo_timesteps")
    if used is not None and "demo_timesteps" in params:
        params["demo_timesteps"] = str(int(used)) if used else "None"
    keep = {k: v for k, v in params.items() if k not in NON_CONFIG_PARAMS | {"target_class", "goal", "task"}
            and k not in trial.defaulted and v not in ("None", "{}") and QUIET_DEFAULTS.get(k) != v}
    return ", ".join(f"{k}={v}" for k, v in sorted(keep.items()))


def results_table(runs: SweepRuns) -> str:
    """The results of one experiment; an experiment over several tasks gets one table per task, never pooled."""
    if len(runs.tasks) > 1:
        head = f"# Results: experiment `{runs.experiment}`"
        return "\n".join(_task_table(runs.of_task(task)).replace(head, f"{head}, task `{task}`", 1)
                         for task in runs.tasks)
    return _task_table(runs)


def _task_table(runs: SweepRuns) -> str:
    complete = runs.complete
    lines = [f"# Results: experiment `{runs.experiment}`", "",
             f"{len(runs.trials)} trial runs: {len(complete)} complete, {len(runs.incomplete)} missing or incomplete."]
    from_demos = [t for t in complete if t.learns_from_demos]
    online = [t for t in complete if not t.learns_from_demos]
    lines += _best_table("Best configuration per target class", from_demos)
    if online:  # env steps and no demos: another kind of data, ranked apart
        lines += _best_table("Learning from the target's reward alone (env steps, no demos)", online)
    lines += _needed_table(complete)
    scratch_ppo = [t for t in complete if t.from_scratch_online]
    if scratch_ppo and len(_conditions(scratch_ppo)) == 1:  # else by condition, in the table by task condition
        steps = int(np.mean([t.metrics.get("data/env_steps", 0) for t in scratch_ppo]))
        lines += ["", f"PPO from scratch (no demos): success {_fmt_mean_ci([t.metrics[SUCCESS] for t in scratch_ppo])} "
                      f"after {steps:,} env steps."]
    lines += _epsilon_table(complete)
    lines += _condition_table(complete)
    lines += _geometry_table(complete)
    lines += _trust_table(complete)
    lines += ["", "## Missing or incomplete runs", ""]
    if runs.incomplete:
        lines += ["| run | status | config | seed |", "| --- | --- | --- | ---: |"]
        for t in sorted(runs.incomplete, key=lambda t: t.name):
            lines.append(f"| {t.name} | {t.status} | {t.method}, {_fmt_config(t)} | {t.params.get('seed')} |")
    else:
        lines.append("None: every trial run finished with its metrics.")
    return "\n".join(lines) + "\n"


def _best_table(title: str, trials: Sequence[TrialRun]) -> list[str]:
    lines = ["", f"## {title}", "",
             "| class | best configuration | seeds | success (mean [95% CI]) | IQM | switch rate |",
             "| --- | --- | ---: | --- | ---: | ---: |"]
    for cls, group in sorted(_group(trials, lambda t: t.target_class).items()):
        configs = _group(group, lambda t: t.config_key())
        best = max(configs.values(), key=lambda g: (np.mean([t.metrics[SUCCESS] for t in g]), len(g)))
        values = [t.metrics[SUCCESS] for t in best]
        switch = np.mean([t.metrics.get(SWITCH_RATE, 0.0) for t in best])
        lines.append(f"| {cls} | {_fmt_config(best[0])} | {len(best)} | {_fmt_mean_ci(values)} | "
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


#: methods compared pairwise at each demo size in the trust table (the best by IQM; all pairs of them), and in
#: each task condition of an experiment over several
TRUST_TOP, TRUST_TOP_BY_CONDITION = 6, 3


def _trust_table(trials: Sequence[TrialRun]) -> list[str]:
    """Which method to trust: at each demo size (in each task condition, where the experiment has several: methods
    are compared on the same task only), every pair of the best methods (by IQM, with >= 2 seeds) with the
    probability of improvement and the IQM difference, each with its 95% stratified-bootstrap CI
    (:func:`geoadapt.stats.compare`). Methods with one seed are named, not compared (n = 1)."""
    demo = [t for t in trials if t.learns_from_demos]
    conditions = _conditions(demo)
    several = len(conditions) > 1
    cells: dict[tuple, dict[str, list[float]]] = defaultdict(dict)
    for (cond, method, size), group in _group(demo, lambda t: (_condition_of(t, conditions),
                                                             _curve_label(t, method_only=several),
                                                             _demo_size(t))).items():
        cells[(cond, size)][method] = [t.metrics[SUCCESS] for t in group]
    if not cells:
        return []
    top = TRUST_TOP_BY_CONDITION if several else TRUST_TOP
    task_head, task_rule = ("| task ", "| --- ") if several else ("", "")
    lines = ["", "## Which method to trust", "",
             f"At each demo size{', on each task,' if several else ','} every pair of the {top} best methods by IQM "
             "(>= 2 seeds each): the probability that a run of the first beats a run of the second, and the "
             "difference in IQM, with 95% stratified-bootstrap CIs over seeds.", "",
             f"{task_head}| demo size | method A | method B | P(A > B) [95% CI] | IQM(A) - IQM(B) [95% CI] |",
             f"{task_rule}| ---: | --- | --- | --- | --- |"]
    header = len(lines)
    single: list[str] = []
    for (cond, size), methods in sorted(cells.items()):
        many = {m: v for m, v in methods.items() if len(v) >= 2}
        where = f" ({condition_text(cond)})" if several else ""
        single += [f"{m} at {size}{where}" for m, v in sorted(methods.items()) if len(v) < 2]
        ranked = sorted(many, key=lambda m: (-iqm(many[m]), m))[:top]
        task = f"| {condition_text(cond)} " if several else ""
        for i, a in enumerate(ranked):
            for b in ranked[i + 1:]:
                lines.append(f"{task}| {size} | {a} | {b} | {_fmt_compare(compare(many[a], many[b]))} |")
    if len(lines) == header:  # no pair had two seeds on each side: no table
        lines = lines[:2]
    if single:
        lines += ["", f"Not compared (n = 1, no interval): {', '.join(single)}."]
    return lines


def _fmt_compare(c: dict[str, float]) -> str:
    return (f"{c['poi']:.2f} [{c['poi_low']:.2f}, {c['poi_high']:.2f}] | "
            f"{c['iqm_diff']:+.3f} [{c['iqm_diff_low']:+.3f}, {c['iqm_diff_high']:+.3f}]")


def _fmt_cell(values: Sequence[float]) -> str:
    """A table cell: ``mean [low, high]`` over seeds, or the mean and ``n = 1``."""
    if not values:
        return ""
    mean, lo, hi = mean_ci(values)
    return f"{mean:.2f} [{lo:.2f}, {hi:.2f}]" if len(values) > 1 else f"{mean:.2f} (n = 1)"


def _condition_table(trials: Sequence[TrialRun]) -> list[str]:
    """An experiment over several task conditions: each method's success on each, at each demo size (mean and 95%
    CI over seeds); the methods that learn from env steps alone in a column of their own."""
    conditions = _conditions(trials)
    if len(conditions) < 2:
        return []
    sizes = sorted({_demo_size(t) for t in trials if t.learns_from_demos})
    episodes = any(t.number("demo_episodes") for t in trials)
    lines = ["", "## By task condition", "",
             f"Success (mean [95% CI] over seeds) at each demo size ({'expert episodes' if episodes else 'timesteps'});"
             " methods that learn from the target's reward alone under \"no demos\", with their env steps.", "",
             "| task | method | " + " | ".join(str(s) for s in sizes) + " | no demos |",
             "| --- | --- | " + " | ".join("---:" for _ in sizes) + " | ---: |"]
    for cond in conditions:
        runs = [t for t in trials if _condition_of(t, conditions) == cond]
        for method, group in sorted(_group(runs, lambda t: _curve_label(t, method_only=True)).items()):
            by_size = _group([t for t in group if t.learns_from_demos], _demo_size)
            cells = [_fmt_cell([t.metrics[SUCCESS] for t in by_size.get(size, [])]) for size in sizes]
            online = [t for t in group if not t.learns_from_demos]
            steps = int(np.mean([t.metrics.get("data/env_steps", 0) for t in online])) if online else 0
            cells.append(f"{_fmt_cell([t.metrics[SUCCESS] for t in online])} ({steps:,} env steps)" if online else "")
            lines.append(f"| {condition_text(cond)} | {method} | " + " | ".join(cells) + " |")
    return lines


def _geometry_table(trials: Sequence[TrialRun]) -> list[str]:
    """Where geometry wins: on each task condition and demo size, the best geometric class (by IQM) against the
    best method with no base that learns from the same demos (BC from scratch), with 95% stratified-bootstrap CIs."""
    demo = [t for t in trials if t.learns_from_demos]
    conditions = _conditions(demo)
    if len(conditions) < 2:
        return []
    lines = ["", "## Geometry against learning from scratch", "",
             "On each task and demo size: the best geometric class by IQM (picked on these same seeds, so the "
             "comparison leans its way) against the best demo learner with no base policy; P(geometry > scratch) and "
             "the IQM difference with 95% stratified-bootstrap CIs over seeds.", "",
             "| task | demo size | best geometric | IQM | from scratch | IQM | P(geo > scratch) [95% CI] | "
             "IQM diff [95% CI] |", "| --- | ---: | --- | ---: | --- | ---: | --- | --- |"]
    for (cond, size), group in sorted(_group(demo, lambda t: (_condition_of(t, conditions), _demo_size(t))).items()):
        sides = []
        for side in (lambda t: t.geometric, lambda t: t.adapter_class is not None and not t.adapter_class.uses_bases):
            methods = {m: [t.metrics[SUCCESS] for t in g] for m, g in
                       _group([t for t in group if side(t)], lambda t: _curve_label(t, method_only=True)).items()}
            methods = {m: v for m, v in methods.items() if len(v) >= 2}
            sides.append(max(sorted(methods.items()), key=lambda kv: iqm(kv[1])) if methods else None)
        if None in sides:
            continue
        (geo, g), (ref, r) = sides
        lines.append(f"| {condition_text(cond)} | {size} | {geo} | {iqm(g):.2f} | {ref} | {iqm(r):.2f} | "
                     f"{_fmt_compare(compare(g, r))} |")
    return lines if len(lines) > 6 else []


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
            switch = np.mean([t.metrics[SWITCH_RATE] for t in sub])
            lines.append(f"| {eps:g} | {alpha} | {opt} | {demos} | {len(sub)} | {success:.3f} | {switch:.4f} |")
    return lines


# -- the command's work -----------------------------------------------------------------------------------
def _trajectory_of(client: Any, trials: Sequence[TrialRun]) -> tuple[list | None, TrialRun | None]:
    """The evaluation trajectory artifact of the best complete run that has one (the classes that ask to be drawn
    first, ``Adapter.report_trajectory_first``: the alignments)."""
    ranked = sorted(trials, key=lambda t: (not t.drawn_first, -t.metrics.get(SUCCESS, 0.0)))
    for trial in ranked[:20]:
        try:
            names = {a.path for a in client.list_artifacts(trial.run_id)}
            if "trajectory.json" not in names:
                continue
            with tempfile.TemporaryDirectory() as tmp:
                local = client.download_artifacts(trial.run_id, "trajectory.json", tmp)
                return json.loads(Path(local).read_text()), trial
        except Exception:  # noqa: BLE001 - an unreadable artifact only means no trajectory to draw
            continue
    return None, None


def _drawn_goal(task: str, traj_run: TrialRun | None) -> Goal | None:
    """The goal of the drawn trajectory's run, else the task's default target (None: a task that does not load
    here, and no goal logged)."""
    if traj_run is not None and traj_run.params.get("goal"):
        return tuple(float(v) for v in traj_run.params["goal"].split(","))
    try:
        return get_task(task, require=False).target_goal
    except TaskError:
        return None


def write_report(client: Any, experiment: str, out: Path, log_to_parent: bool = True) -> dict[str, Any]:
    """Read the experiment, write the figures and ``results.md`` into ``out``, log them to the parent run(s)."""
    runs = load_sweep_runs(client, experiment)
    out.mkdir(parents=True, exist_ok=True)
    trajectory, traj_run = _trajectory_of(client, runs.complete)
    task = traj_run.task if traj_run is not None else runs.tasks[0]
    complete = runs.of_task(task).complete  # the figures show one task (the tables every task, apart)
    goal = _drawn_goal(task, traj_run)
    label = f"{traj_run.method} ({traj_run.name})" if traj_run is not None else "no trajectory logged"
    files = [
        fig_sample_efficiency(complete, out / "fig1_sample_efficiency.png"),
        fig_task(task, trajectory, goal, out / f"fig2_{task.replace(':', '_').replace('.', '_')}.png", label),
        fig_switching_training(complete, out / "fig3_switching_training.png"),
        fig_switch_rate(complete, out / "fig4_switch_rate.png"),
    ]
    generalisation = fig_generalisation(complete, out / "fig5_generalisation.png")
    files += [generalisation] if generalisation is not None else []
    table = out / "results.md"
    with atomic_open(table) as f:
        f.write(results_table(runs))
    files.append(table)
    if log_to_parent:
        for parent in runs.parent_run_ids:
            for path in files:
                client.log_artifact(parent, str(path), artifact_path="report")
    return {"experiment": experiment, "out": str(out), "files": [str(f) for f in files],
            "trials": len(runs.trials), "complete": len(complete), "incomplete": len(runs.incomplete),
            "parent_runs": runs.parent_run_ids}

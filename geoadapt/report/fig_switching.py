"""Figs. 3 and 4: hard switching, success during training per epsilon and the switch rate against epsilon, soft
switching for reference. Each is drawn only where its runs exist; runs that differ in anything but the seed (the
optimiser, the demo size, alpha, any setting given) are lines of their own, never pooled."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from geoadapt.report.draw import (
    DASHES,
    MARKERS,
    _plt,
    category_axis,
    colours,
    dodge,
    interval_note,
    legend_below,
    legend_height,
    points,
    save,
    subplots,
    wrap,
)
from geoadapt.report.runs import SUCCESS, SWITCH_RATE, TrialRun
from geoadapt.report.shape import _alpha, _data_size, _group, mean_ci, run_settings, seed_stats, varying

WIDTH = 6.5
_SHOWN = {"epsilon": "ε", "alpha": "α"}


def _setting(t: TrialRun) -> tuple[tuple[str, str], ...]:
    """What a switching run's line is, the epsilon aside: its optimiser, demo size, alpha (the class's default
    where an older run logged None) and every other setting it was given."""
    rest = tuple(kv for kv in run_settings(t) if kv[0] not in ("epsilon", "alpha"))
    return (("optimiser", t.optimiser), ("demo size", _data_size(t)), ("alpha", f"{_alpha(t):g}"), *rest)


def _labels(runs: Sequence[TrialRun], setting, fallback: str) -> dict[tuple, str]:
    """Each setting's label: only the keys that vary between ``runs`` (``fallback`` where none does)."""
    keys = varying(runs, setting)
    return {s: ", ".join(f"{_SHOWN.get(k, k)}={v}" for k, v in s if k in keys) or fallback
            for s in {setting(t) for t in runs}}


def _fixed_alpha(runs: Sequence[TrialRun]) -> str:
    alphas = {_alpha(t) for t in runs}
    return f" (α = {alphas.pop():g})" if len(alphas) == 1 else ""


def _hard(trials: Sequence[TrialRun]) -> list[TrialRun]:
    return [t for t in trials if t.has_field("epsilon")]


def _trained(trials: Sequence[TrialRun]) -> list[TrialRun]:
    """Hard-switching runs evaluated during training (``eval_every``): a final score alone is no training curve."""
    return [t for t in _hard(trials) if len(t.history.get(SUCCESS, [])) > 2]


def applies_training(trials: Sequence[TrialRun]) -> bool:
    return bool(_trained(trials))


def applies_switch_rate(trials: Sequence[TrialRun]) -> bool:
    return any(SWITCH_RATE in t.metrics for t in _hard(trials))


def _epsilon_setting(t: TrialRun) -> tuple[tuple[str, str], ...]:
    return (("epsilon", f"{t.number('epsilon') or 0.0:g}"), *_setting(t))


def figure_switching_training(trials: Sequence[TrialRun]):
    """Success over training iterations, a line per epsilon and setting (mean over seeds; a 95% CI band where a
    step has n > 1)."""
    runs = _trained(trials)
    labels = _labels(runs, _epsilon_setting, "hard switching")
    names = [wrap(n, WIDTH * 0.9, 7.5) for n in sorted(set(labels.values()))]
    fig, axes = subplots(1, 1, WIDTH, 3.6 + legend_height(names, WIDTH))
    ax, counts = axes[0][0], []
    groups = sorted(_group(runs, _epsilon_setting).items(), key=lambda kv: (float(kv[0][0][1]), kv[0]))
    palette = colours([str(s) for s, _ in groups]).values()
    for i, (colour, (setting, group)) in enumerate(zip(palette, groups, strict=True)):
        per_run = [dict(t.history[SUCCESS]) for t in group]  # a step logged twice (the final metric) counts once
        steps = sorted({s for h in per_run for s in h})
        at = [[h[step] for h in per_run if step in h] for step in steps]
        stats = [(*mean_ci(v), len(v)) for v in at]
        counts += [len(v) for v in at]
        ax.plot(steps, [s[0] for s in stats], marker=MARKERS[i % len(MARKERS)], markersize=4, color=colour,
                linestyle=DASHES[i % len(DASHES)], label=wrap(labels[setting], WIDTH * 0.9, 7.5))  # equal lines show
        many = np.array([s[3] > 1 for s in stats])
        if many.any():
            ax.fill_between(steps, [s[1] for s in stats], [s[2] for s in stats], where=many, alpha=0.15,
                            color=colour, linewidth=0)
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("training iteration", fontsize=8)
    ax.set_ylabel("success rate", fontsize=8)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    legend_below(fig, ax.get_lines(), WIDTH)
    note = interval_note(counts).replace("bars", "band")
    fig.suptitle(wrap(f"Hard switching{_fixed_alpha(runs)}: success during training\n{note}", WIDTH, 10),
                 fontsize=10)
    return fig


def _soft(trials: Sequence[TrialRun]) -> list[TrialRun]:
    """The reference: switching classes with no hysteresis (soft switching acts with the argmax)."""
    return [t for t in trials if t.adapter_class is not None and t.adapter_class.multi_base
            and not t.has_field("epsilon") and SWITCH_RATE in t.metrics]


def figure_switch_rate(trials: Sequence[TrialRun]):
    """Switches per step against epsilon, a line per setting dodged within each epsilon's slot, 95% CI bars only
    where n > 1; soft switching as a dashed level per setting, in its hard counterpart's colour."""
    plt = _plt()
    hard = [t for t in _hard(trials) if SWITCH_RATE in t.metrics]
    soft = _soft(trials)
    labels = _labels(hard + soft, _setting, "")
    colour = colours(sorted({_setting(t) for t in hard}, key=str))
    epsilons = sorted({t.number("epsilon") or 0.0 for t in hard})
    lines = sorted(_group(hard, _setting).items(), key=lambda kv: str(kv[0]))
    soft_lines = sorted(_group(soft, _setting).items(), key=lambda kv: str(kv[0]))
    names = [wrap(f"hard switching{', ' if labels[s] else ''}{labels[s]}", WIDTH * 0.9, 7.5) for s, _ in lines]
    names += [wrap(f"soft switching (argmax){', ' if labels[s] else ''}{labels[s]}", WIDTH * 0.9, 7.5)
              for s, _ in soft_lines]
    fig, axes = subplots(1, 1, WIDTH, 3.6 + legend_height(names, WIDTH))
    ax, counts = axes[0][0], []
    for i, (setting, group) in enumerate(lines):
        by_eps = sorted(_group(group, lambda t: t.number("epsilon") or 0.0).items())
        stats = [seed_stats(g, SWITCH_RATE) for _, g in by_eps]
        counts += [s[3] for s in stats]
        points(ax, [epsilons.index(e) + dodge(i, len(lines)) for e, _ in by_eps], stats, colour[setting],
               MARKERS[i % len(MARKERS)], label=names[i])
    for j, (setting, group) in enumerate(soft_lines):
        ax.axhline(float(np.mean([t.metrics[SWITCH_RATE] for t in group])), color=colour.get(setting, "gray"),
                   linestyle=DASHES[1 + j % 3], linewidth=1, label=names[len(lines) + j])
    category_axis(ax, epsilons, "ε (hysteresis)")
    ax.set_ylabel("switches per step", fontsize=8)
    top = max(t.metrics[SWITCH_RATE] for t in hard + soft)  # a mean's bootstrap interval lies below its largest
    ax.set_ylim(0, max(0.01, 1.15 * top))
    ax.grid(alpha=0.3)
    drawn = [line for line in ax.get_lines() if not line.get_label().startswith("_")]
    legend_below(fig, [plt.Line2D([], [], **_style(line)) for line in drawn], WIDTH)
    fig.suptitle(wrap(f"Switch rate against ε{_fixed_alpha(hard + soft)}\n{interval_note(counts)}", WIDTH, 10),
                 fontsize=10)
    return fig


def _style(line) -> dict:
    return {"color": line.get_color(), "marker": line.get_marker(), "linestyle": line.get_linestyle(),
            "label": line.get_label()}


def fig_switching_training(trials: Sequence[TrialRun], path: Path) -> Path | None:
    """Fig. 3 saved to ``path``; None (nothing written) where no hard-switching run was evaluated in training."""
    return save(figure_switching_training(trials), path) if applies_training(trials) else None


def fig_switch_rate(trials: Sequence[TrialRun], path: Path) -> Path | None:
    """Fig. 4 saved to ``path``; None (nothing written) where there is no hard-switching run."""
    return save(figure_switch_rate(trials), path) if applies_switch_rate(trials) else None

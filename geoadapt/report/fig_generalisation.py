"""Fig. 5: an experiment over several task conditions, a panel per condition, a line per method."""

from __future__ import annotations

from collections.abc import Sequence
from itertools import product
from pathlib import Path

from geoadapt.report.draw import _plt
from geoadapt.report.runs import SUCCESS, TrialRun
from geoadapt.report.shape import _condition_of, _conditions, _curve_label, _demo_size, _group, condition_text, mean_ci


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



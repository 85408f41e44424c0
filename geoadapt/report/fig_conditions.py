"""Fig. 5: an experiment over several task conditions, a panel per condition, a line per method."""

from __future__ import annotations

from collections.abc import Sequence
from itertools import product
from pathlib import Path

from geoadapt.report.draw import (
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
from geoadapt.report.fig_efficiency import size_label
from geoadapt.report.runs import SUCCESS, TrialRun
from geoadapt.report.shape import (
    _condition_of,
    _conditions,
    _demo_size,
    _group,
    condition_text,
    labeller,
    mean_ci,
    run_settings,
    seed_stats,
)

PANEL_WIDTH, PANEL_HEIGHT = 2.6, 2.3


def applies(trials: Sequence[TrialRun]) -> bool:
    """Fig. 5 is an experiment's over several task conditions (goals, ``env``, ``eval_env``)."""
    return len(_conditions(trials)) > 1


def _method_label(trials: Sequence[TrialRun]):
    """A run's line: its class and optimiser and the settings that vary between that method's runs (the task's
    settings aside: they are the panels)."""
    mixed = size_label(trials).startswith("demo size")

    def head(t: TrialRun) -> str:
        return t.method + (" (episodes)" if mixed and t.number("demo_episodes") else "")

    return labeller(trials, head, lambda t: run_settings(t, conditions=False))


def _draw_panel(ax, runs: Sequence[TrialRun], label, colour, marker, sizes) -> list[int]:
    """One condition's lines (a method with no demos as a dashed level); the seeds behind each point."""
    counts = []
    lines = sorted(_group(runs, label).items())
    for k, (method, group) in enumerate(lines):
        demo = [t for t in group if t.learns_from_demos]
        if not demo:
            ax.axhline(mean_ci([t.metrics[SUCCESS] for t in group])[0], color=colour[method], linestyle="--",
                       linewidth=1)
            continue
        by_size = sorted(_group(demo, _demo_size).items())
        stats = [seed_stats(g) for _, g in by_size]
        counts += [s[3] for s in stats]
        points(ax, [sizes.index(s) + dodge(k, len(lines)) for s, _ in by_size], stats, colour[method], marker[method])
    return counts


def figure_generalisation(trials: Sequence[TrialRun]):
    """One panel per condition (a row per goal where goals vary; a condition no run has gets no panel), one line
    per method against the demo size, dodged within each size's slot; 95% CI bars only where n > 1."""
    plt = _plt()
    conditions = _conditions(trials)
    goals = sorted({dict(c).get("goal") for c in conditions}, key=str)
    rests = sorted({tuple(kv for kv in c if kv[0] != "goal") for c in conditions})
    label = _method_label(trials)
    methods = sorted({label(t) for t in trials})
    colour = colours(methods)
    marker = {m: MARKERS[i % len(MARKERS)] for i, m in enumerate(methods)}
    sizes = sorted({_demo_size(t) for t in trials if t.learns_from_demos})
    width = max(5.6, PANEL_WIDTH * len(rests) + 0.8)
    names = [wrap(m, width * 0.9, 7.5) for m in methods]
    fig, axes = subplots(len(goals), len(rests), width, PANEL_HEIGHT * len(goals) + 0.9 + legend_height(names, width),
                         sharex=True, sharey=True)
    panels = _group(trials, lambda t: (dict(c := _condition_of(t, conditions)).get("goal"),
                                       tuple(kv for kv in c if kv[0] != "goal")))
    counts, labelled = [], set()
    for (i, goal), (j, rest) in product(enumerate(goals), enumerate(rests)):
        ax, runs = axes[i][j], panels.get((goal, rest), [])
        counts += _draw_panel(ax, runs, label, colour, marker, sizes)
        category_axis(ax, sizes, size_label(trials) if i == len(goals) - 1 else "")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.set_title(wrap(condition_text(rest), PANEL_WIDTH, 8), fontsize=8)
        if runs and i not in labelled:  # the row's goal beside its first panel that is drawn
            labelled.add(i)
            ax.set_ylabel(f"{condition_text((('goal', goal),)) if goal else ''}\nsuccess rate".strip(), fontsize=8)
    handles = [plt.Line2D([], [], color=colour[m], marker=marker[m], markersize=4, label=n)
               for m, n in zip(methods, names, strict=True)]
    legend_below(fig, handles, width)
    dashed = "; dashed: no demos" if any(not t.learns_from_demos for t in trials) else ""
    fig.suptitle(wrap(f"Success on each task condition\n{interval_note(counts)}{dashed}", width, 9), fontsize=9)
    return fig


def fig_generalisation(trials: Sequence[TrialRun], path: Path) -> Path | None:
    """Fig. 5 saved to ``path``; None (nothing written) when the experiment has one condition."""
    return save(figure_generalisation(trials), path) if applies(trials) else None

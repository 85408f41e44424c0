"""Fig. 1: success against demonstration data, a panel per optimiser, a line per target class (and per setting that
varies between its runs), PPO from scratch as a level at its env-step count (the paper's Fig. 1)."""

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
from geoadapt.report.runs import SUCCESS, TrialRun
from geoadapt.report.shape import _demo_size, _group, _varies, labeller, mean_ci, run_settings, seed_stats


def applies(trials: Sequence[TrialRun]) -> bool:
    """Fig. 1 needs runs that learn from demos (its x is their amount)."""
    return any(t.learns_from_demos for t in trials)


def size_label(trials: Sequence[TrialRun]) -> str:
    """The size axis' name: expert episodes, demo timesteps, or both where runs give either."""
    episodes = {bool(t.number("demo_episodes")) for t in trials if t.learns_from_demos}
    return {frozenset({True}): "expert episodes", frozenset({False}): "demo timesteps"}.get(
        frozenset(episodes), "demo size (episodes or timesteps)")


def _line_label(demo: Sequence[TrialRun]):
    """A run's line: its class, with ``(episodes)`` where sizes mix units, and the settings that vary among its
    class's runs (all of a run's settings tell its line apart, so no two configurations are pooled)."""
    with_goal = _varies(demo, "goal")
    mixed = size_label(demo).startswith("demo size")

    def head(t: TrialRun) -> str:
        return t.target_class + (" (episodes)" if mixed and t.number("demo_episodes") else "")

    return labeller(demo, head, lambda t: run_settings(t, with_goal), scope=lambda t: (head(t), t.optimiser))


def _scratch_levels(trials: Sequence[TrialRun]) -> list[tuple[str, float]]:
    """PPO from scratch (no demos): one level per configuration, never pooled, labelled with its env steps."""
    scratch = [t for t in trials if t.from_scratch_online]
    label = labeller(scratch, lambda t: "PPO from scratch", run_settings)
    levels = []
    for name, group in sorted(_group(scratch, label).items()):
        mean = mean_ci([t.metrics[SUCCESS] for t in group])[0]
        steps = int(np.mean([t.metrics.get("data/env_steps", 0) for t in group]))
        levels.append((f"{name}: {mean:.0%} after {steps:,} env steps", mean))
    return levels


def figure_sample_efficiency(trials: Sequence[TrialRun]):
    """One panel per optimiser, one line per target class (the same colour and marker in every panel); the points
    of a size dodged between the panel's lines within that size's slot; 95% CI bars only where n > 1."""
    plt = _plt()
    demo = [t for t in trials if t.learns_from_demos]
    label = _line_label(demo)
    sizes = sorted({_demo_size(t) for t in demo})
    names = sorted({label(t) for t in demo})
    colour = colours(names)
    style = {n: (MARKERS[i % len(MARKERS)], DASHES[i % len(DASHES)]) for i, n in enumerate(names)}
    levels = _scratch_levels(trials)
    panels = sorted(_group(demo, lambda t: t.optimiser).items())
    width = max(5.6, 2.9 * len(panels) + 1.0)
    labels = [wrap(n, width * 0.9, 7.5) for n in names] + [wrap(n, width * 0.9, 7.5) for n, _ in levels]
    fig, axes = subplots(1, len(panels), width, 3.4 + legend_height(labels, width), sharey=True)
    counts = []
    for ax, (opt, runs) in zip(axes[0], panels, strict=True):
        lines = sorted(_group(runs, label).items())
        for i, (name, group) in enumerate(lines):
            by_size = sorted(_group(group, _demo_size).items())
            stats = [seed_stats(g) for _, g in by_size]
            counts += [s[3] for s in stats]
            points(ax, [sizes.index(s) + dodge(i, len(lines)) for s, _ in by_size], stats, colour[name],
                   *style[name])
        for j, (_, mean) in enumerate(levels):
            ax.axhline(mean, color="k", linestyle=DASHES[(j + 1) % len(DASHES)], linewidth=1)
        category_axis(ax, sizes, size_label(demo))
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        if len(panels) > 1:
            ax.set_title(opt, fontsize=9)
    axes[0][0].set_ylabel("success rate", fontsize=8)
    handles = [plt.Line2D([], [], color=colour[n], marker=style[n][0], linestyle=style[n][1], markersize=4,
                          label=lbl) for n, lbl in zip(names, labels, strict=False)]
    handles += [plt.Line2D([], [], color="k", linestyle=DASHES[(j + 1) % len(DASHES)], label=labels[len(names) + j])
                for j in range(len(levels))]
    legend_below(fig, handles, width)
    single = f" ({panels[0][0]})" if len(panels) == 1 else ""
    fig.suptitle(wrap(f"Success against demonstration data{single}\n{interval_note(counts)}", width, 10),
                 fontsize=10)
    return fig


def fig_sample_efficiency(trials: Sequence[TrialRun], path: Path) -> Path | None:
    """Fig. 1 saved to ``path`` (None, nothing written, where no run learns from demos)."""
    return save(figure_sample_efficiency(trials), path) if applies(trials) else None

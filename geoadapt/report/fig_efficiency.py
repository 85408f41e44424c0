"""Fig. 1: success against demonstration data, a panel per optimiser, a line per target class."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from geoadapt.report.draw import _plt
from geoadapt.report.runs import SUCCESS, TrialRun
from geoadapt.report.shape import mean_ci, sample_efficiency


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



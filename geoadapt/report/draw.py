"""What every figure of the report shares: matplotlib without a display, a layout that keeps titles and legends on
the canvas, points dodged between methods on a categorical size axis, intervals only where there are seeds to
make one, and no empty figure ever saved."""

from __future__ import annotations

import textwrap
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

MARKERS = "osD^vPX*"
DASHES = ["-", "--", "-.", ":"]
#: the half-width of a category's slot on a categorical axis that dodged points may use (slots are 1 apart)
DODGE_SPAN = 0.2


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def subplots(nrows: int, ncols: int, width: float, height: float, **kwargs: Any):
    """A figure whose constrained layout keeps the suptitle, the panels' titles and the legend below on the canvas."""
    return _plt().subplots(nrows, ncols, figsize=(width, height), squeeze=False, layout="constrained", **kwargs)


def colours(names: Sequence[str]) -> dict[str, tuple]:
    palette = _plt().get_cmap("tab10").colors
    return {n: palette[i % len(palette)] for i, n in enumerate(names)}


def dodge(index: int, count: int) -> float:
    """The offset of the ``index``-th of ``count`` methods drawn at one category: within the category's own slot,
    so a dodged point never reads as another size (or epsilon)."""
    if count < 2:
        return 0.0
    step = min(2 * DODGE_SPAN / (count - 1), 0.08)
    return (index - (count - 1) / 2) * step


def category_axis(ax, values: Sequence[Any], label: str) -> None:
    """An x axis with one tick per value (demo sizes, epsilons) at 0, 1, ... and nothing in between."""
    ax.set_xticks(range(len(values)), [f"{v:g}" if isinstance(v, float) else str(v) for v in values], fontsize=7)
    ax.set_xlim(-0.5, len(values) - 0.5)
    ax.set_xlabel(label, fontsize=8)


def points(ax, x: Sequence[float], stats: Sequence[tuple[float, float, float, int]], colour, marker: str,
           dash: str = "-", label: str | None = None) -> None:
    """A line through ``(mean, low, high, n)`` at ``x``; an error bar (95% CI) only at the points with n > 1."""
    ax.plot(x, [s[0] for s in stats], marker=marker, markersize=4, linestyle=dash, linewidth=1.2, color=colour,
            label=label, gid="points")
    bars = [(xi, s) for xi, s in zip(x, stats, strict=True) if s[3] > 1]
    if bars:
        ax.errorbar([b[0] for b in bars], [b[1][0] for b in bars],
                    yerr=[[b[1][0] - b[1][1] for b in bars], [b[1][2] - b[1][0] for b in bars]],
                    fmt="none", ecolor=colour, elinewidth=1, capsize=2.5)


def interval_note(counts: Sequence[int]) -> str:
    """What the figure's bars are, in its title: intervals only exist where a point has several seeds."""
    if not counts or max(counts) < 2:
        return "one seed per point: no interval"
    if min(counts) < 2:
        return "mean over seeds; bars: 95% bootstrap CI where n > 1"
    return f"mean over {min(counts)}{'+' if max(counts) > min(counts) else ''} seeds, bars: 95% bootstrap CI"


def _text_width(label: str, fontsize: float) -> float:
    """Inches a legend entry takes: its longest line, the handle and the gap to the next column."""
    return (max(len(line) for line in label.split("\n")) * fontsize * 0.6 + 40) / 72


def _columns(labels: Sequence[str], ncol: int) -> list[Sequence[str]]:
    """``labels`` split into legend columns as matplotlib fills them: the first ``n % ncol`` columns one longer."""
    rows, large = divmod(len(labels), ncol)
    sizes = [rows + 1] * large + [rows] * (ncol - large)
    starts = [sum(sizes[:c]) for c in range(ncol)]
    return [labels[a:a + n] for a, n in zip(starts, sizes, strict=True) if n]


def legend_columns(labels: Sequence[str], width: float, fontsize: float = 7.5) -> int:
    """The most legend columns of ``labels`` that fit side by side in a figure ``width`` inches wide."""
    for ncol in range(len(labels), 1, -1):
        if sum(max(_text_width(lbl, fontsize) for lbl in col) for col in _columns(labels, ncol)) <= width * 0.95:
            return ncol
    return 1


def legend_height(labels: Sequence[str], width: float, fontsize: float = 7.5) -> float:
    """The inches the legend under the panels takes: the figure grows by it, so the panels keep their size."""
    if not labels:
        return 0.0
    columns = _columns(labels, legend_columns(labels, width, fontsize))
    lines = [max(col[r].count("\n") + 1 for col in columns if r < len(col)) for r in range(len(columns[0]))]
    return sum(lines) * fontsize * 1.5 / 72 + 0.15


def legend_below(fig, handles: Sequence[Any], width: float, fontsize: float = 7.5) -> None:
    """The legend under the panels, outside every data region, as many columns as the figure's width holds."""
    if handles:
        ncol = legend_columns([h.get_label() for h in handles], width, fontsize)
        fig.legend(handles=handles, loc="outside lower center", ncol=ncol, fontsize=fontsize, frameon=False)


def wrap(text: str, width: float, fontsize: float = 9) -> str:
    """``text`` broken into lines that fit a figure ``width`` inches wide at ``fontsize`` points."""
    return "\n".join(textwrap.fill(line, max(20, int(width * 72 / (fontsize * 0.6)))) for line in text.split("\n"))


def has_data(ax) -> bool:
    return bool(ax.lines or ax.collections or ax.images)


def drop_empty_axes(fig) -> None:
    """Panels with nothing drawn (a condition no run has) go: no empty panel is shown."""
    for ax in list(fig.axes):
        if not has_data(ax):
            fig.delaxes(ax)


def save(fig, path: Path, dpi: int = 90, inspect: Callable[[Any], None] | None = None) -> Path | None:
    """Save ``fig`` (closed after) unless nothing is drawn in it: an empty figure is never written (None).
    ``inspect(fig)``: called with the figure as it is about to be written."""
    plt = _plt()
    drop_empty_axes(fig)
    if not fig.axes:
        plt.close(fig)
        return None
    if inspect is not None:
        inspect(fig)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _save(fig, path: Path) -> Path:
    """Save a figure that always has something drawn (Fig. 2)."""
    saved = save(fig, path)
    if saved is None:
        raise ValueError(f"{path.name}: nothing drawn")
    return saved

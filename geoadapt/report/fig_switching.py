"""Figs. 3 and 4: hard switching, success during training per epsilon and the switch rate against epsilon."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from geoadapt.adapters.soft_switch import DEFAULT_ALPHA
from geoadapt.report.draw import _plt, _save
from geoadapt.report.runs import SUCCESS, SWITCH_RATE, TrialRun
from geoadapt.report.shape import _by_epsilon, _group, mean_ci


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



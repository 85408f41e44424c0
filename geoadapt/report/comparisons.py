"""The tables that compare methods: which to trust at each demo size, each on each task condition, and geometry
against learning from scratch; methods are only ever compared on the same task."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence

import numpy as np

from geoadapt.report.runs import SUCCESS, TrialRun
from geoadapt.report.shape import (
    _condition_of,
    _conditions,
    _curve_label,
    _demo_size,
    _group,
    condition_text,
    mean_ci,
)
from geoadapt.stats import compare, iqm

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


def _from_scratch(t: TrialRun) -> bool:
    """A demo learner with no base policy (BC from scratch): what geometry is set against."""
    return t.adapter_class is not None and not t.adapter_class.uses_bases


def geometry_applies(trials: Sequence[TrialRun]) -> bool:
    """The geometry table needs several task conditions, and geometric and from-scratch runs learning from demos."""
    demo = [t for t in trials if t.learns_from_demos]
    return (len(_conditions(demo)) > 1 and any(t.geometric for t in demo)
            and any(_from_scratch(t) for t in demo))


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
        for side in (lambda t: t.geometric, _from_scratch):
            methods = {m: [t.metrics[SUCCESS] for t in g] for m, g in
                       _group([t for t in group if side(t)], lambda t: _curve_label(t, method_only=True)).items()}
            methods = {m: v for m, v in methods.items() if len(v) >= 2}
            sides.append(max(sorted(methods.items()), key=lambda kv: iqm(kv[1])) if methods else None)
        if None in sides:
            continue
        (geo, g), (ref, r) = sides
        lines.append(f"| {condition_text(cond)} | {size} | {geo} | {iqm(g):.2f} | {ref} | {iqm(r):.2f} | "
                     f"{_fmt_compare(compare(g, r))} |")
    return lines if len(lines) > 7 else []  # a header with no row is no table



"""A trial's seeds run in lock step, one thread each (a seed group, ``seeds: {per_trial: N}``, or ``repeats``
under model-based search; one seed is a group of one).

Iteration ``s`` is reported once every running seed has passed it, aggregated over the seeds
(:mod:`geoadapt.sweep.run.seeds`), so an early-stopping scheduler acts on the aggregate; the final report carries
the group's aggregate under the sweep metric (and its spread), so the searcher sees one value per config. A seed
group also reports each seed's rows and finals for its seed runs in MLflow. The group checkpoints each seed as it
finishes (``state``), so a retry reruns only unfinished seeds. ``run_trial`` has no mid-run resume, so a retried
seed reruns from its start (deterministic: same seed, same numbers). Nothing here imports Ray: the trainable
hands in ``report(TrialReport, checkpoint: bool)``.
"""

from __future__ import annotations

import math
import queue
import shutil
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from geoadapt.sweep.run.seeds import reduce_evaluations, step_metrics
from geoadapt.sweep.spec.model import Objective
from geoadapt.sweep.tracking.report import TrialReport

SeedGroupReport = Callable[[TrialReport, bool], None]  # (report, with the trial's checkpoint)


class Fault(Protocol):
    """A deliberate fault that tests and drills hand a sweep (``run_sweep(..., faults=...)``; the tests'
    ``FaultPlan``): for a seed whose config it ``applies`` to, it ``diverges`` (NaN losses and scores,
    ``diverged`` in the info, as ``run_trial`` reports a diverged fit) or, after each report from the
    ``after_reports``-th on, ``fire``s (raises, ends the worker process, or sleeps). It travels to the trials'
    workers with the sweep's context, pickled."""

    after_reports: int

    @property
    def diverges(self) -> bool: ...

    def applies(self, cfg: dict[str, Any]) -> bool: ...

    def fire(self, key: str) -> None: ...


class _Stopped(Exception):
    """Raised inside a seed's thread when its group stops (another seed failed)."""


class SeedGroup:
    """The seeds of one trial (module docstring). ``state`` is the trial's checkpointed state (``seeds``: finished
    seeds' metrics, ``infos``, ``rows``: their per-iteration rows, ``emitted``: the last reported iteration);
    ``workdir`` the checkpoint directory, where the first seed's artifacts end up."""

    def __init__(self, cfg: dict[str, Any], key: str, objective: Objective, trial_fn: Callable[..., Any],
                 trial_kwargs: dict[str, Any], faults: tuple[Fault, ...], state: dict[str, Any],
                 workdir: Path, report: SeedGroupReport) -> None:
        self.cfg, self.key, self.objective, self.trial_fn = cfg, key, objective, trial_fn
        self.trial_kwargs, self.faults, self.state, self.workdir, self.report = (
            trial_kwargs, faults, state, workdir, report)
        n = objective.seeds_per_trial
        seed0 = int(cfg.get("seed", 0))
        self.seeds = [seed0 + i for i in range(n)]
        self.pending = [i for i in range(n) if str(i) not in state["seeds"]]
        self.events: queue.Queue = queue.Queue()
        self.stop = threading.Event()
        self.scratch = Path(tempfile.mkdtemp(prefix="geoadapt-seeds-"))
        self.rows: dict[int, dict[int, dict[str, float]]] = {int(i): {int(s): r for s, r in v.items()}
                                                             for i, v in state["rows"].items()}
        self.high = {i: -1 for i in self.pending}
        self.live = set(self.pending)

    # -- one seed, in its thread ------------------------------------------------------------------------------
    def _run_seed(self, i: int) -> None:
        unit_cfg = {**self.cfg, "seed": self.seeds[i]} if len(self.seeds) > 1 else self.cfg
        faults = [f for f in self.faults if f.applies(unit_cfg)]
        diverge = any(f.diverges for f in faults)
        count = 0

        def report(metrics: dict[str, float], step: int) -> None:
            nonlocal count
            if self.stop.is_set():
                raise _Stopped()
            self.events.put(("report", i, int(step), {k: (math.nan if diverge else float(v))
                                                      for k, v in metrics.items()}))
            count += 1
            for fault in faults:
                if count >= fault.after_reports:
                    fault.fire(self.key)

        # the first seed's artifacts stand for the trial (no GIF rendered for the others); written outside the
        # checkpointed directory, which only the trial's own thread changes
        artifacts = self.scratch / "unit0" if i == 0 else None
        try:
            result = self.trial_fn(unit_cfg, report=report, artifacts_dir=artifacts, **self.trial_kwargs)
            if diverge:
                result.metrics.update({k: math.nan for k in result.metrics if k.startswith(("eval/", "train/"))})
                result.info["diverged"] = True
            self.events.put(("done", i, result))
        except _Stopped:
            self.events.put(("stopped", i, None))
        except BaseException as exc:  # handed to the trial's thread, which fails the trial with it
            self.events.put(("error", i, exc))

    # -- the trial's thread -----------------------------------------------------------------------------------
    def run(self) -> list[dict[str, float]]:
        """Run the pending seeds to the end; every seed's final metrics, by seed index."""
        threads = [threading.Thread(target=self._run_seed, args=(i,), daemon=True, name=f"seed{i}")
                   for i in self.pending]
        for t in threads:
            t.start()
        try:
            while self.live:
                kind, i, *rest = self.events.get()
                if kind == "report":
                    step, metrics = rest
                    self.rows.setdefault(i, {})[step] = metrics
                    self.high[i] = max(self.high[i], step)
                    self._emit_ready()
                elif kind == "done":
                    self._seed_done(i, rest[0])
                elif kind == "error":
                    raise rest[0]
        finally:
            self.stop.set()
            for t in threads:
                t.join()
            shutil.rmtree(self.scratch, ignore_errors=True)
        return [self.state["seeds"][str(i)] for i in range(len(self.seeds))]

    def _emit_ready(self) -> None:
        """Report every iteration all running seeds have passed, aggregated over the seeds that reported it."""
        obj = self.objective
        bound = min((self.high[i] for i in self.live), default=math.inf)
        steps = sorted({s for r in self.rows.values() for s in r if self.state["emitted"] < s <= bound})
        for s in steps:
            per = {i: r[s] for i, r in sorted(self.rows.items()) if s in r}
            seeds = {str(i): v for i, v in per.items()} if obj.seed_runs else None
            self.report(TrialReport(step=s, metrics=step_metrics(per, obj.step_metric, obj.aggregate, obj.step_mode),
                                    seeds=seeds), False)
            self.state["emitted"] = s

    def _seed_done(self, i: int, result: Any) -> None:
        obj = self.objective
        metrics = {k: float(v) for k, v in result.metrics.items()}
        evaluations = [r[obj.metric] for _, r in sorted(self.rows.get(i, {}).items()) if obj.metric in r]
        if obj.metric in metrics:
            evaluations.append(metrics[obj.metric])
        if obj.metric_reduction != "last" and evaluations:
            metrics[f"{obj.metric}/last"] = evaluations[-1]
            metrics[obj.metric] = reduce_evaluations(evaluations, obj.metric_reduction, obj.mode)
        if i == 0 and (self.scratch / "unit0").is_dir():  # the first seed's artifacts stand for the trial
            shutil.move(str(self.scratch / "unit0"), str(self.workdir / "artifacts"))
        self.state["seeds"][str(i)] = metrics
        self.state["infos"][str(i)] = result.info
        self.state["rows"][str(i)] = {str(s): r for s, r in self.rows.get(i, {}).items()}
        self.live.discard(i)
        self._emit_ready()
        if self.live:  # a retry resumes with this seed done
            self.report(TrialReport(step=max(self.state["emitted"], 0), checkpoint_only=True,
                                    metrics={"seeds/done": float(len(self.state["seeds"]))}), True)

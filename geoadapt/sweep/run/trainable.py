"""The Tune trainable: a thin ``config -> run_trial -> report`` wrapper.

Tune hands it the trial's :class:`~geoadapt.sweep.spec.entry.TrialEntry` (in its config) and the sweep's
:class:`SweepContext` (bound with ``tune.with_parameters``). Every iteration's metrics go to ``tune.report`` as a
:class:`~geoadapt.sweep.tracking.report.TrialReport` (the driver's tracking callback logs them to MLflow in
batches). Each ``tune.report`` waits on the driver, so where no scheduler acts on single iterations the rows of
up to :data:`COALESCE_S` seconds travel in one report (:class:`Coalesced`): the same rows, each with its step, reach
MLflow. The last report carries the final metrics and a checkpoint holding the trial's artifacts
(adapter.npz, config.json, episode.gif) and ``state.json``. The seeds of a trial run in lock step
(:mod:`geoadapt.sweep.run.group`).

A trial the driver already recorded as finished (``<sweep>/done/<key>.json``, written by the driver) only
reports that result again: after a resume, no finished trial is rerun.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import ray
from ray import tune
from ray.tune import Checkpoint

from geoadapt.exiting import freeze_at_exit
from geoadapt.files import atomic_write
from geoadapt.results import TrialResult
from geoadapt.sweep.run.actors import PoolEvaluator, frozen_bases
from geoadapt.sweep.run.group import Fault, SeedGroup
from geoadapt.sweep.run.seeds import group_metrics
from geoadapt.sweep.spec.entry import TrialEntry
from geoadapt.sweep.spec.model import Objective
from geoadapt.sweep.tracking.directory import read_done
from geoadapt.sweep.tracking.report import TrialReport

# Every trial actor imports this module and must come up fast (Tune starts one per concurrent trial): torch and the
# training stack are imported by the first real trial (:func:`sweep_run_trial`), so a sweep of no-op trials never
# loads them (~1.3 s of each actor's start here).
STATE = "state.json"
freeze_at_exit()  # imported by every trial actor: Tune waits for each to exit at the end of a sweep

#: Without a scheduler, iteration rows are sent to Tune at most this often (the rest ride in the next report).
COALESCE_S = 0.5


@dataclasses.dataclass(frozen=True)
class SweepContext:
    """What every trial of a sweep shares (passed with ``tune.with_parameters``)."""

    sweep_dir: str
    store: str | None
    rollout_workers: tuple[str, ...]
    planned: tuple[TrialEntry, ...] | ray.ObjectRef | None = None  # the plan's entries (grid, random), or their ref
    objective: Objective = Objective()
    trial_fn: str = "run_trial"
    faults: tuple[Fault, ...] = ()
    cache_dir: str | None = None  # the artifact cache of every trial (run_trial's cache_dir)
    coalesce_s: float = 0.0  # iteration rows sent at most this often (0: each on its own, for a scheduler)


def sweep_run_trial(config: dict[str, Any], **kwargs: Any) -> TrialResult:
    """:func:`geoadapt.trial.run_trial` as a trial actor runs it: on one torch thread (the actor holds one CPU)."""
    import torch  # noqa: PLC0415 (module comment)

    from geoadapt.trial import run_trial  # noqa: PLC0415 (module comment)

    torch.set_num_threads(1)
    return run_trial(config, **kwargs)


def noop_trial(config: dict[str, Any], *, bases=None, report=None, evaluator=None, artifacts_dir=None, cache_dir=None):
    """A trial that does no adaptation (``trial_fn: noop``): it reports its iterations and returns at once.
    Used to measure the sweep service's own per-trial overhead and to test the service on a budget of nothing;
    it runs on the config as validated when the sweep was planned (the entry's params, every default spelled
    out), so a spec that spells them (``sweep best``) scores the same. Its loss at iteration ``s`` is
    ``(1 + seed mod 3) / (s + 1)``; ``info["cache_dir"]`` is the artifact cache the trial was given."""
    start = time.perf_counter()
    seed = int(config.get("seed", 0))
    iterations = config.get("iterations") or 1
    for step in range(iterations):
        if report is not None:
            report({"train/loss": (1.0 + seed % 3) / (step + 1)}, step)
    if artifacts_dir is not None:
        Path(artifacts_dir).mkdir(parents=True, exist_ok=True)
        (Path(artifacts_dir) / "config.json").write_text(json.dumps({"config": config}))
    return TrialResult(metrics={"eval/success_rate": noop_score(config), "train/loss": (1.0 + seed % 3) / iterations,
                                "time/wall_s": time.perf_counter() - start},
                       info={"noop": True, "cache_dir": cache_dir})


def noop_score(config: dict[str, Any]) -> float:
    """The no-op trial's ``eval/success_rate``: a pseudo-score in [0, 1) from a hash of the config it runs on (the
    validated one, seed included), so that searchers, seed aggregates and ``sweep best`` have distinct,
    reproducible values to rank."""
    digest = hashlib.sha256(json.dumps(config, sort_keys=True).encode()).digest()
    return int.from_bytes(digest[:4], "big") / 2**32


@dataclasses.dataclass(frozen=True)
class TrialFunction:
    """A spec's ``trial_fn``: what each seed of a trial runs, whether it needs the frozen bases, and whether it is
    given the validated config (the entry's params) rather than the config as planned."""

    run: Callable[..., TrialResult]
    uses_bases: bool
    validated: bool


#: By the spec's ``trial_fn``.
TRIAL_FUNCTIONS = {"run_trial": TrialFunction(sweep_run_trial, uses_bases=True, validated=False),
                   "noop": TrialFunction(noop_trial, uses_bases=False, validated=True)}


_PLANS: dict[str, tuple[TrialEntry, ...]] = {}  # by object ref: a worker process fetches a sweep's plan once


def plan_entries(planned: tuple[TrialEntry, ...] | ray.ObjectRef | None) -> tuple[TrialEntry, ...] | None:
    """The plan's entries. A sweep puts its plan in Ray's object store and hands its trials the reference
    (:attr:`SweepContext.planned`): Tune gives every trial the context again, and a plan of 2,048 entries takes
    ~20 ms to unpickle, so each worker process fetches it once."""
    if not isinstance(planned, ray.ObjectRef):
        return planned
    key = planned.hex()
    if key not in _PLANS:
        _PLANS[key] = ray.get(planned)
    return _PLANS[key]


def _restore(workdir: Path) -> dict[str, Any]:
    """The trial's state from its last checkpoint (a retry), else a fresh one."""
    checkpoint = tune.get_checkpoint()
    if checkpoint is not None:
        checkpoint.to_directory(str(workdir))
        if (workdir / STATE).is_file():
            state = json.loads((workdir / STATE).read_text())
            if "units" in state:  # a checkpoint written before the finished seeds' key was named for them
                state["seeds"] = state.pop("units")
            return state
    return {"seeds": {}, "infos": {}, "rows": {}, "emitted": -1}


class TuneWriter:
    """The sweep's Tune writer (a :class:`geoadapt.metrics.MetricsWriter`): every write is one ``tune.report`` of a
    :class:`TrialReport`. :meth:`send` reports a whole report (a seed group's aggregate with its seeds' rows, or the
    final one), with the trial's checkpoint (``state.json`` beside the artifacts) when asked."""

    def __init__(self, workdir: Path, state: dict[str, Any]) -> None:
        self.workdir, self.state = workdir, state

    def write(self, metrics: dict[str, float], step: int) -> None:
        self.send(TrialReport(step=int(step), metrics=dict(metrics)))

    def send(self, report: TrialReport, checkpoint: bool = False) -> None:
        if not checkpoint:
            tune.report(report.to_tune())
            return
        atomic_write(self.workdir / STATE, json.dumps(self.state, default=str))
        tune.report(report.to_tune(), checkpoint=Checkpoint.from_directory(str(self.workdir)))

    def close(self) -> None:
        """Nothing buffered: every report went to Tune when it was written."""


class Coalesced:
    """A group's reporter that sends iteration rows at most every ``interval`` seconds: the rows in between ride in
    the next report (``TrialReport.earlier``). A checkpoint or a final report first sends what is pending, so a
    checkpoint never runs ahead of the rows it follows."""

    def __init__(self, send: Any, interval: float) -> None:
        self.send, self.interval = send, interval
        self.pending: list[TrialReport] = []
        self.last = -math.inf

    def __call__(self, report: TrialReport, checkpoint: bool = False) -> None:
        if report.done or report.checkpoint_only or checkpoint:
            self.flush()
            self.send(report, checkpoint)
            return
        self.pending.append(report)
        if time.monotonic() - self.last >= self.interval:
            self.flush()

    def flush(self) -> None:
        if self.pending:
            *earlier, last = self.pending
            self.pending = []
            self.send(dataclasses.replace(last, earlier=tuple(earlier)), False)
        self.last = time.monotonic()


def sweep_trainable(config: dict[str, Any], ctx: SweepContext) -> None:
    """Run one trial (module docstring)."""
    entry = TrialEntry.from_tune(config, plan_entries(ctx.planned))
    key = entry.key_for(tune.get_context().get_trial_id())
    record = read_done(ctx.sweep_dir, key)
    if record is not None:  # finished before a resume: report it again, run nothing
        tune.report(TrialReport(step=record["step"], metrics=record["metrics"], done=True, replayed=True).to_tune())
        return
    workdir = Path(tempfile.mkdtemp(prefix="geoadapt-trial-"))
    state = _restore(workdir)
    report = TuneWriter(workdir, state).send
    if ctx.coalesce_s > 0:
        report = Coalesced(report, ctx.coalesce_s)
    obj = ctx.objective
    if state.get("final") is None:  # else finished before the worker died: report it again
        setup_start = time.perf_counter()
        function = TRIAL_FUNCTIONS[ctx.trial_fn]
        bases = frozen_bases(ctx.store) if function.uses_bases else None
        setup_s = time.perf_counter() - setup_start
        evaluator = PoolEvaluator(ctx.rollout_workers) if ctx.rollout_workers else None
        start = time.perf_counter()
        trial_kwargs = {"bases": bases, "evaluator": evaluator, "cache_dir": ctx.cache_dir}
        group = SeedGroup(entry.params if function.validated else entry.config, key, obj, function.run, trial_kwargs,
                          ctx.faults, state, workdir, report)
        per_seed = group.run()
        state["final"] = {**group_metrics(per_seed, obj.metric, obj.aggregate, obj.mode),
                          "time/trial_fn_s": time.perf_counter() - start, "time/bases_s": setup_s}
    report(TrialReport(step=max(state["emitted"], 0), metrics=state["final"], done=True,
                       info=state["infos"].get("0", {}), seeds=state["seeds"] if obj.seed_runs else None), True)
    shutil.rmtree(workdir, ignore_errors=True)  # report() has persisted the checkpoint to the sweep's storage

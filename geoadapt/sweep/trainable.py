"""The Tune trainable: a thin ``config -> run_trial -> tune.report`` wrapper.

Every iteration's metrics go to ``tune.report`` with their ``step`` (the driver's tracking callback logs them to
MLflow in batches); the last report carries the final metrics, ``trial_done`` and a checkpoint holding the
trial's artifacts (adapter.npz, config.json, episode.gif) and ``state.json``.

A trial that runs several seeds (a seed group, ``seeds: {per_trial: N}``, or ``repeats`` under model-based
search) runs them in lock step, one thread each: iteration ``s`` is reported once every running seed has passed
it, aggregated over the seeds (:mod:`geoadapt.sweep.seeds`), so an early-stopping scheduler acts on the
aggregate; the final report carries the group's aggregate under the sweep metric (and its spread), so the
searcher sees one value per config. A seed group also reports each seed's rows (``seed_rows``, ``seed_finals``)
for its seed runs in MLflow. The trial checkpoints each seed as it finishes, so a retry reruns only unfinished
seeds. ``run_trial`` has no mid-run resume, so a retried seed reruns from its start (deterministic: same seed,
same numbers).

A trial the driver already recorded as finished (``<sweep>/done/<key>.json``, written by the driver) only
reports that result again: after a resume, no finished trial is rerun.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import queue
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

STATE = "state.json"
DONE_DIR = "done"


@dataclass(frozen=True)
class FaultPlan:
    """Deliberate faults for tests and drills: a trial whose config matches ``match`` fails ``times`` times (per
    key) after ``after_reports`` per-iteration reports, by raising (``raise``) or by its worker process dying
    (``exit``); ``nan`` makes it diverge instead (NaN losses and scores, ``diverged`` in its info, as
    ``run_trial`` reports a diverged fit). ``marker_dir`` counts the failures so far."""

    match: dict[str, Any]
    marker_dir: str
    mode: str = "raise"
    after_reports: int = 1
    times: int = 1

    def applies(self, cfg: dict[str, Any]) -> bool:
        return all(cfg.get(k) == v for k, v in self.match.items())

    def fire(self, key: str) -> None:
        if self.mode == "nan":
            return
        marker = Path(self.marker_dir) / f"{key}.{self.mode}.failed"
        count = int(marker.read_text()) if marker.exists() else 0
        if count >= self.times:
            return
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text(str(count + 1))
        if self.mode == "exit":
            os._exit(17)
        raise RuntimeError(f"injected fault in trial {key}")


@dataclass(frozen=True)
class SweepContext:
    """What every trial of a sweep shares (passed with ``tune.with_parameters``)."""

    sweep_dir: str
    store: str | None
    rollout_workers: tuple[str, ...]
    repeats_in_trial: int = 1  # seeds per trial (a seed group, or repeats under model-based search)
    trial_fn: str = "run_trial"
    faults: tuple[FaultPlan, ...] = ()
    metric: str = "eval/success_rate"
    mode: str = "max"
    aggregate: str = "mean"  # over a trial's seeds (geoadapt.sweep.seeds)
    metric_reduction: str = "last"  # over one seed's evaluations of the metric
    step_metric: str | None = None  # the scheduler's per-iteration metric (aggregated like the sweep metric)
    step_mode: str = "max"
    seed_runs: bool = False  # per-seed rows for the seed runs in MLflow (seed groups)
    cache_dir: str | None = None  # GEOADAPT_CACHE_DIR of every trial


def payload(config: dict[str, Any]) -> dict[str, Any]:
    """``{"key", "name", "trial"}`` of a Tune config: grid/random sweeps put it under ``t`` (one
    ``tune.grid_search`` over whole trial entries), Optuna's define-by-run returns ``trial`` and ``name``."""
    return config["t"] if "t" in config else config


def noop_trial(config: dict[str, Any], *, bases=None, report=None, evaluator=None, artifacts_dir=None):
    """A trial that does no adaptation (``trial_fn: noop``): it reports its iterations and returns at once.
    Used to measure the sweep service's own per-trial overhead and to test the service on a budget of nothing;
    Its loss at iteration ``s`` is ``(1 + seed mod 3) / (s + 1)``; ``info["cache_dir"]`` is the artifact cache the
    trial was given."""
    from geoadapt.trial import TrialConfig, TrialResult

    cfg = TrialConfig.model_validate(config)
    start = time.perf_counter()
    iterations = cfg.iterations or 1
    for step in range(iterations):
        if report is not None:
            report({"train/loss": (1.0 + cfg.seed % 3) / (step + 1)}, step)
    if artifacts_dir is not None:
        Path(artifacts_dir).mkdir(parents=True, exist_ok=True)
        (Path(artifacts_dir) / "config.json").write_text(json.dumps({"config": cfg.model_dump(mode="json")}))
    return TrialResult(metrics={"eval/success_rate": noop_score(cfg.model_dump(mode="json")),
                                "train/loss": (1.0 + cfg.seed % 3) / iterations,
                                "time/wall_s": time.perf_counter() - start},
                       info={"noop": True, "cache_dir": os.environ.get("GEOADAPT_CACHE_DIR")})


def noop_score(config: dict[str, Any]) -> float:
    """The no-op trial's ``eval/success_rate``: a pseudo-score in [0, 1) from a hash of its config (seed included),
    so that searchers, seed aggregates and ``sweep best`` have distinct, reproducible values to rank."""
    digest = hashlib.sha256(json.dumps(config, sort_keys=True).encode()).digest()
    return int.from_bytes(digest[:4], "big") / 2**32


def _trial_fn(name: str):
    if name == "noop":
        return noop_trial
    from geoadapt.trial import run_trial

    return run_trial


class _Stopped(Exception):
    """Raised inside a seed's thread when its group stops (another seed failed)."""


def sweep_trainable(config: dict[str, Any], ctx: SweepContext) -> None:
    """Run one trial (module docstring)."""
    import torch
    from ray import tune
    from ray.tune import Checkpoint

    from geoadapt.sweep.actors import PoolEvaluator, frozen_bases
    from geoadapt.sweep.seeds import group_metrics, reduce_evaluations, step_metrics

    torch.set_num_threads(1)
    if ctx.cache_dir:
        from geoadapt.cache import CACHE_ENV

        os.environ[CACHE_ENV] = ctx.cache_dir  # demo sets and other artifacts shared by every trial and sweep
    entry = payload(config)
    cfg = dict(entry["trial"])
    key = entry.get("key") or tune.get_context().get_trial_id()
    done = Path(ctx.sweep_dir) / DONE_DIR / f"{key}.json"
    if done.is_file():  # finished before a resume: report it again, run nothing
        record = json.loads(done.read_text())
        tune.report({**record["metrics"], "step": record["step"], "trial_done": 1, "trial_replayed": 1})
        return

    state: dict[str, Any] = {"units": {}, "infos": {}, "rows": {}, "emitted": -1}
    workdir = Path(tempfile.mkdtemp(prefix="geoadapt-trial-"))
    checkpoint = tune.get_checkpoint()
    if checkpoint is not None:
        checkpoint.to_directory(str(workdir))
        if (workdir / STATE).is_file():
            state = json.loads((workdir / STATE).read_text())
    if state.get("final") is not None:  # finished before the worker died: report it again
        tune.report({**state["final"], "trial_done": 1, "step": max(state["emitted"], 0),
                     "trial_info": json.dumps(state["infos"].get("0", {}), default=str),
                     **_seed_finals(ctx, state)}, checkpoint=Checkpoint.from_directory(str(workdir)))
        shutil.rmtree(workdir, ignore_errors=True)
        return

    setup_start = time.perf_counter()
    bases = frozen_bases(ctx.store) if ctx.trial_fn == "run_trial" else None
    setup_s = time.perf_counter() - setup_start
    evaluator = PoolEvaluator(ctx.rollout_workers) if ctx.rollout_workers else None
    trial_fn = _trial_fn(ctx.trial_fn)
    n = ctx.repeats_in_trial
    seed0 = int(cfg.get("seed", 0))
    seeds = [seed0 + i for i in range(n)]
    pending = [i for i in range(n) if str(i) not in state["units"]]
    events: queue.Queue = queue.Queue()
    stop = threading.Event()
    scratch = Path(tempfile.mkdtemp(prefix="geoadapt-seeds-"))

    def run_seed(i: int) -> None:
        unit_cfg = {**cfg, "seed": seeds[i]} if n > 1 else cfg
        faults = [f for f in ctx.faults if f.applies(unit_cfg)]
        diverge = any(f.mode == "nan" for f in faults)
        count = 0

        def report(metrics: dict[str, float], step: int) -> None:
            nonlocal count
            if stop.is_set():
                raise _Stopped()
            events.put(("report", i, int(step), {k: (math.nan if diverge else float(v)) for k, v in metrics.items()}))
            count += 1
            for fault in faults:
                if count >= fault.after_reports:
                    fault.fire(key)

        # the first seed's artifacts stand for the trial (no GIF rendered for the others); written outside the
        # checkpointed directory, which only the trial's own thread changes
        artifacts = scratch / "unit0" if i == 0 else None
        try:
            result = trial_fn(unit_cfg, bases=bases, report=report, evaluator=evaluator, artifacts_dir=artifacts)
            if diverge:
                result.metrics.update({k: math.nan for k in result.metrics if k.startswith(("eval/", "train/"))})
                result.info["diverged"] = True
            events.put(("done", i, result))
        except _Stopped:
            events.put(("stopped", i, None))
        except BaseException as exc:  # handed to the trial's thread, which fails the trial with it
            events.put(("error", i, exc))

    rows: dict[int, dict[int, dict[str, float]]] = {int(i): {int(s): r for s, r in v.items()}
                                                    for i, v in state["rows"].items()}
    high = {i: -1 for i in pending}
    live = set(pending)

    def emit_ready() -> None:
        """Report every iteration all running seeds have passed, aggregated over the seeds that reported it."""
        bound = min((high[i] for i in live), default=math.inf)
        steps = sorted({s for r in rows.values() for s in r if state["emitted"] < s <= bound})
        for s in steps:
            per = {i: r[s] for i, r in sorted(rows.items()) if s in r}
            out: dict[str, Any] = {**step_metrics(per, ctx.step_metric, ctx.aggregate, ctx.step_mode), "step": s}
            if ctx.seed_runs:
                out["seed_rows"] = json.dumps({str(i): v for i, v in per.items()})
            tune.report(out)
            state["emitted"] = s

    start = time.perf_counter()
    threads = [threading.Thread(target=run_seed, args=(i,), daemon=True, name=f"seed{i}") for i in pending]
    for t in threads:
        t.start()
    try:
        while live:
            kind, i, *rest = events.get()
            if kind == "report":
                step, metrics = rest
                rows.setdefault(i, {})[step] = metrics
                high[i] = max(high[i], step)
                emit_ready()
            elif kind == "done":
                result = rest[0]
                metrics = {k: float(v) for k, v in result.metrics.items()}
                evaluations = [r[ctx.metric] for _, r in sorted(rows.get(i, {}).items()) if ctx.metric in r]
                if ctx.metric in metrics:
                    evaluations.append(metrics[ctx.metric])
                if ctx.metric_reduction != "last" and evaluations:
                    metrics[f"{ctx.metric}/last"] = evaluations[-1]
                    metrics[ctx.metric] = reduce_evaluations(evaluations, ctx.metric_reduction, ctx.mode)
                if i == 0 and (scratch / "unit0").is_dir():  # the first seed's artifacts stand for the trial
                    shutil.move(str(scratch / "unit0"), str(workdir / "artifacts"))
                state["units"][str(i)] = metrics
                state["infos"][str(i)] = result.info
                state["rows"][str(i)] = {str(s): r for s, r in rows.get(i, {}).items()}
                live.discard(i)
                emit_ready()
                if live:  # a retry resumes with this seed done
                    _write_state(workdir, state)
                    tune.report({"step": max(state["emitted"], 0), "seeds/done": float(len(state["units"]))},
                                checkpoint=Checkpoint.from_directory(str(workdir)))
            elif kind == "error":
                raise rest[0]
    finally:
        stop.set()
        for t in threads:
            t.join()
        shutil.rmtree(scratch, ignore_errors=True)
    units = [state["units"][str(i)] for i in range(n)]
    final = {**group_metrics(units, ctx.metric, ctx.aggregate, ctx.mode),
             "time/trial_fn_s": time.perf_counter() - start, "time/bases_s": setup_s}
    state["final"] = final
    _write_state(workdir, state)
    tune.report({**final, "trial_done": 1, "step": max(state["emitted"], 0),
                 "trial_info": json.dumps(state["infos"].get("0", {}), default=str), **_seed_finals(ctx, state)},
                checkpoint=Checkpoint.from_directory(str(workdir)))
    shutil.rmtree(workdir, ignore_errors=True)  # report() has persisted the checkpoint to the sweep's storage


def _seed_finals(ctx: SweepContext, state: dict[str, Any]) -> dict[str, str]:
    """``seed_finals``: each seed's final metrics (for the seed runs), in the final report of a seed group."""
    return {"seed_finals": json.dumps(state["units"])} if ctx.seed_runs else {}


def _write_state(workdir: Path, state: dict[str, Any]) -> None:
    tmp = workdir / f".{STATE}.tmp"
    tmp.write_text(json.dumps(state, default=str))
    os.replace(tmp, workdir / STATE)

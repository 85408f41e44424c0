"""The Tune trainable: a thin ``config -> run_trial -> tune.report`` wrapper.

Every iteration's metrics go to ``tune.report`` with their ``step`` (the driver's tracking callback logs them to
MLflow in batches); the last report carries the final metrics, ``trial_done`` and a checkpoint holding the
trial's artifacts (adapter.npz, config.json, episode.gif) and ``state.json``. A trial that runs several seeds
(``repeats`` under model-based search: one Optuna trial = one config over all its seeds, metrics averaged)
checkpoints after each seed, so a retry resumes at the first unfinished seed. ``run_trial`` has no mid-run
resume, so a retried seed reruns from its start (deterministic: same seed, same numbers).

A trial the driver already recorded as finished (``<sweep>/done/<key>.json``, written by the driver) only
reports that result again: after a resume, no finished trial is rerun.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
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
    repeats_in_trial: int = 1
    trial_fn: str = "run_trial"
    faults: tuple[FaultPlan, ...] = ()


def payload(config: dict[str, Any]) -> dict[str, Any]:
    """``{"key", "name", "trial"}`` of a Tune config: grid/random sweeps put it under ``t`` (one
    ``tune.grid_search`` over whole trial entries), Optuna's define-by-run returns ``trial`` and ``name``."""
    return config["t"] if "t" in config else config


def noop_trial(config: dict[str, Any], *, bases=None, report=None, evaluator=None, artifacts_dir=None):
    """A trial that does no adaptation (``trial_fn: noop``): it reports its iterations and returns at once.
    Used to measure the sweep service's own per-trial overhead."""
    from geoadapt.trial import TrialConfig, TrialResult

    cfg = TrialConfig.model_validate(config)
    start = time.perf_counter()
    iterations = cfg.iterations or 1
    for step in range(iterations):
        if report is not None:
            report({"train/loss": 1.0 / (step + 1)}, step)
    if artifacts_dir is not None:
        Path(artifacts_dir).mkdir(parents=True, exist_ok=True)
        (Path(artifacts_dir) / "config.json").write_text(json.dumps({"config": cfg.model_dump(mode="json")}))
    return TrialResult(metrics={"eval/success_rate": 0.0, "train/loss": 1.0 / iterations,
                                "time/wall_s": time.perf_counter() - start}, info={"noop": True})


def _trial_fn(name: str):
    if name == "noop":
        return noop_trial
    from geoadapt.trial import run_trial

    return run_trial


def _mean(values: list[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return float(sum(values) / len(values)) if len(finite) == len(values) else math.nan


def _aggregate(units: list[dict[str, float]]) -> dict[str, float]:
    if len(units) == 1:
        return dict(units[0])
    keys = [k for k in units[0] if all(k in u for u in units)]
    out = {k: _mean([float(u[k]) for u in units]) for k in keys}
    out["repeats/n"] = float(len(units))
    return out


def sweep_trainable(config: dict[str, Any], ctx: SweepContext) -> None:
    """Run one trial (module docstring)."""
    import torch
    from ray import tune

    from geoadapt.sweep.actors import PoolEvaluator, frozen_bases

    torch.set_num_threads(1)
    entry = payload(config)
    cfg = dict(entry["trial"])
    key = entry.get("key") or tune.get_context().get_trial_id()
    done = Path(ctx.sweep_dir) / DONE_DIR / f"{key}.json"
    if done.is_file():  # finished before a resume: report it again, run nothing
        record = json.loads(done.read_text())
        tune.report({**record["metrics"], "step": record["step"], "trial_done": 1, "trial_replayed": 1})
        return

    state: dict[str, Any] = {"units": [], "infos": [], "step": 0}
    workdir = Path(tempfile.mkdtemp(prefix="geoadapt-trial-"))
    checkpoint = tune.get_checkpoint()
    if checkpoint is not None:
        checkpoint.to_directory(str(workdir))
        if (workdir / STATE).is_file():
            state = json.loads((workdir / STATE).read_text())
    if state.get("final") is not None:  # finished before the worker died: report it again
        from ray.tune import Checkpoint

        info = state["infos"][0] if state["infos"] else {}
        tune.report({**state["final"], "trial_done": 1, "step": max(state["step"] - 1, 0),
                     "trial_info": json.dumps(info, default=str)},
                    checkpoint=Checkpoint.from_directory(str(workdir)))
        shutil.rmtree(workdir, ignore_errors=True)
        return

    faults = [f for f in ctx.faults if f.applies(cfg)]
    diverge = any(f.mode == "nan" for f in faults)
    setup_start = time.perf_counter()
    bases = frozen_bases(ctx.store) if ctx.trial_fn == "run_trial" else None
    setup_s = time.perf_counter() - setup_start
    trial_s = 0.0
    evaluator = PoolEvaluator(ctx.rollout_workers) if ctx.rollout_workers else None
    trial_fn = _trial_fn(ctx.trial_fn)
    seed0 = int(cfg.get("seed", 0))
    reports = 0

    for unit in range(len(state["units"]), ctx.repeats_in_trial):
        unit_cfg = {**cfg, "seed": seed0 + unit} if ctx.repeats_in_trial > 1 else cfg
        base_step = state["step"]
        last = [base_step - 1]

        def report(metrics: dict[str, float], step: int, base_step: int = base_step, last: list = last) -> None:
            nonlocal reports
            s = base_step + int(step)
            last[0] = max(last[0], s)
            values = {k: (math.nan if diverge else float(v)) for k, v in metrics.items()}
            tune.report({**values, "step": s})
            reports += 1
            for fault in faults:
                if reports >= fault.after_reports:
                    fault.fire(key)

        artifacts = workdir / "artifacts" if unit == 0 else workdir / f"unit{unit}"
        unit_start = time.perf_counter()
        result = trial_fn(unit_cfg, bases=bases, report=report, evaluator=evaluator, artifacts_dir=artifacts)
        trial_s += time.perf_counter() - unit_start
        if diverge:
            result.metrics.update({k: math.nan for k in result.metrics if k.startswith(("eval/", "train/"))})
            result.info["diverged"] = True
        if unit > 0:
            shutil.rmtree(artifacts, ignore_errors=True)  # the first seed's artifacts stand for the trial
        state["units"].append({k: float(v) for k, v in result.metrics.items()})
        state["infos"].append(result.info)
        state["step"] = last[0] + 1
        if unit + 1 < ctx.repeats_in_trial:
            _write_state(workdir, state)
            from ray.tune import Checkpoint

            tune.report({"step": state["step"] - 1, "repeats/done": float(unit + 1)},
                        checkpoint=Checkpoint.from_directory(str(workdir)))

    final = {**_aggregate(state["units"]), "time/trial_fn_s": trial_s, "time/bases_s": setup_s}
    info = state["infos"][0] if state["infos"] else {}
    state["final"] = final
    _write_state(workdir, state)
    from ray.tune import Checkpoint

    tune.report({**final, "trial_done": 1, "step": max(state["step"] - 1, 0),
                 "trial_info": json.dumps(info, default=str)},
                checkpoint=Checkpoint.from_directory(str(workdir)))
    shutil.rmtree(workdir, ignore_errors=True)  # report() has persisted the checkpoint to the sweep's storage


def _write_state(workdir: Path, state: dict[str, Any]) -> None:
    tmp = workdir / f".{STATE}.tmp"
    tmp.write_text(json.dumps(state, default=str))
    os.replace(tmp, workdir / STATE)

"""``run_trial(config)``: bases -> demos -> fit -> evaluation, with no Ray and no MLflow.

Evaluation: ``evaluator(actor, goal, episodes=eval_episodes, task=task)`` with the adapter's deterministic mode
(:mod:`geoadapt.adapters.base`), the same for every class. A diverged fit is not evaluated: it reports every
evaluation metric (:data:`EVAL_METRICS`) as NaN. A trial on a recording that names no goal, given none, is not
evaluated either: it fits and saves, reports no evaluation metric, and says why in ``info["evaluation"]``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from geoadapt.adapters import Adapter, check_bases
from geoadapt.cache import ArtifactCache
from geoadapt.demos import Demos
from geoadapt.evaluation import evaluate
from geoadapt.optim.base import Report
from geoadapt.policies.store import load_store
from geoadapt.results import TrialResult
from geoadapt.trial.artifacts import write_artifacts
from geoadapt.trial.config import TrialConfig
from geoadapt.trial.members import Ensemble, Member, scored_goal, trial_demos
from geoadapt.trial.selection import fit_ensemble

#: What an evaluation reports (:func:`geoadapt.evaluation.evaluate`); a diverged trial reports the same keys as
#: NaN, so that seed groups (which keep the keys every seed has) never lose one.
EVAL_METRICS = ("eval/success_rate", "eval/mean_return", "eval/switch_rate", "eval/mean_episode_length",
                "eval/episodes")



def evaluate_best(best: Member, config: TrialConfig, evaluator: Callable[..., dict]) -> dict[str, float]:
    """The kept member's evaluation scores; NaN for every evaluation metric when its fit diverged."""
    adapter = best.adapter
    if best.fit.diverged or not all(torch.isfinite(p).all() for p in adapter.parameters()):
        return dict.fromkeys(EVAL_METRICS, math.nan)
    adapter.eval()
    scores = evaluator(adapter, config.goal, episodes=config.eval_episodes, task=config.task, **config.eval_kwargs)
    return {k: float(v) for k, v in scores.items() if isinstance(v, int | float)}


def trial_info(config: TrialConfig, ensemble: Ensemble) -> dict[str, Any]:
    """What the trial chose and used, beside its metrics."""
    best, used = ensemble.best, config.resolved()
    return {
        "chosen_base": best.label if best.index is not None else None,
        "chosen_base_index": best.index,
        "member_losses": ensemble.member_losses,
        **({"member_priors": ensemble.member_priors} if ensemble.member_priors else {}),
        **({"member_kept": ensemble.member_kept} if ensemble.member_kept else {}),
        **({"member_evidence": ensemble.member_evidence} if ensemble.member_evidence else {}),
        "n_trainable_params": best.adapter.num_params,
        "diverged": bool(best.fit.diverged),
        "any_member_diverged": bool(ensemble.any_diverged),
        "objective": ensemble.objective.kind,
        "alpha": ensemble.objective.alpha if ensemble.objective.kind == "switch" else None,
        "epsilon": used["epsilon"],
        "demo_noise": config.effective_demo_noise,
    }


def recording_info(config: TrialConfig, demos: Demos | None, goal_from: str | None) -> dict[str, Any]:
    """What a trial on a recording reports of it (nothing for the task's expert demos): the source, where the goal
    came from, how many actions were clipped, and, without a goal, that there is no success to report."""
    if demos is None or demos.origin is None:
        return {}
    info: dict[str, Any] = {"demo_source": demos.origin["source"], "goal_from": goal_from,
                            "clipped_actions": int(demos.origin["clipped_actions"])}
    if goal_from is None:
        info["evaluation"] = ("none: no goal given and the recording names none, so there is no success to report "
                              "(the adapter is fitted and saved; give goal to score it)")
    else:
        info["goal"] = list(config.goal)
    return info


def run_trial(
    config: TrialConfig | dict,
    *,
    bases: list[Any] | None = None,
    report: Report | None = None,
    evaluator: Callable[..., dict] | None = None,
    artifacts_dir: str | Path | None = None,
    cache_dir: str | Path | None = None,
) -> TrialResult:
    """Run one trial (module docstring). ``cache_dir``: the artifact cache of its demo sets (None:
    ``$GEOADAPT_CACHE_DIR`` or ``~/.cache/geoadapt``); ``bases``: pre-loaded store entries (``BasePolicy``); ``report``:
    called with every iteration's metrics and a step counting iterations across ensemble members (a
    :class:`geoadapt.metrics.MetricsSink` is one); ``evaluator``: replaces :func:`geoadapt.evaluation.evaluate`
    (called as ``evaluator(actor, goal, episodes=N, task=T)``), and an evaluator that also serves training rollouts
    carries them as ``evaluator.rollouts`` (a :class:`geoadapt.rollout.RolloutSource`, e.g. the sweep's
    rollout-worker pool), which AWR and PPO then use."""
    start = time.perf_counter()
    if not isinstance(config, TrialConfig):
        config = TrialConfig.model_validate(config)
    entries = bases if bases is not None else load_store(config.store)
    check_bases(config.target_class, [e.policy for e in entries])  # before any demo is made: one line
    demos = trial_demos(config, ArtifactCache(cache_dir) if cache_dir is not None else None)
    config, goal_from = scored_goal(config, demos)
    evaluator = evaluator or evaluate
    current: list[Adapter] = []  # the adapter being fitted, for evaluations during training
    if config.eval_every is not None and config.goal:
        report = _evaluating_report(report, current, config, evaluator)
    fit_start = time.perf_counter()
    ensemble = fit_ensemble(config, entries, demos, report, current, rollouts=getattr(evaluator, "rollouts", None),
                            cache=ArtifactCache(cache_dir) if cache_dir is not None else None)
    fit_s = time.perf_counter() - fit_start
    metrics = evaluate_best(ensemble.best, config, evaluator) if config.goal else {}
    metrics.update({
        "data/demo_timesteps": float(len(demos) if demos is not None else 0),
        **({"data/demo_episodes": float(demos.num_episodes)} if config.demo_episodes is not None and demos else {}),
        "data/env_steps": float(ensemble.env_steps),
        "train/loss": float(ensemble.best.fit.loss),
        "train/iterations": float(ensemble.iterations),
        "time/fit_s": fit_s,
        "time/wall_s": time.perf_counter() - start,
    })
    adapter = ensemble.best.adapter
    info = {**trial_info(config, ensemble), **recording_info(config, demos, goal_from)}
    result = TrialResult(metrics=metrics, info=info, adapter_state=adapter.adapter_state())
    if artifacts_dir is not None:
        write_artifacts(Path(artifacts_dir), config, result, adapter, demos)
    return result


def _evaluating_report(report: Report | None, current: list[Adapter], config: TrialConfig,
                       evaluator: Callable[..., dict]) -> Report:
    """Wrap ``report`` so that every ``eval_every`` iterations the adapter being fitted is evaluated too."""

    def wrapped(metrics: dict[str, float], step: int) -> None:
        if step % int(config.eval_every) == 0 and current:
            adapter = current[0]
            if all(torch.isfinite(p).all() for p in adapter.parameters()):
                was_training = adapter.training
                adapter.eval()
                scores = evaluator(adapter, config.goal, episodes=config.train_eval_episodes, task=config.task,
                                   **config.eval_kwargs)
                adapter.train(was_training)
                metrics = {**metrics, "eval/success_rate": float(scores["eval/success_rate"]),
                           "eval/switch_rate": float(scores["eval/switch_rate"])}
        if report is not None:
            report(metrics, step)

    return wrapped


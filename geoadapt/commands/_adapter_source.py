"""A trained adapter as the subject of a command (``rollout``, ``evaluate``): SOURCE, loaded by
:func:`geoadapt.loading.load_adapter`, and its evaluation as the JSON object both commands print."""

from __future__ import annotations

import argparse
from typing import Any

#: SOURCE's help, the same wherever a command takes a trained adapter.
SOURCE_HELP = "a trial's artifacts directory, an MLflow run id, or models:/NAME@ALIAS (models:/NAME/VERSION)"


def add_tracking_uri(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tracking-uri", default=None, metavar="URI",
                   help="MLflow tracking URI of a run id or models:/ (default: MLFLOW_TRACKING_URI, else ./mlflow.db)")


def check_source(source: str, tracking_uri: str | None) -> None:
    """Before torch and MLflow are imported (seconds): an artifacts directory that is not there, and a run id or a
    ``models:/`` URI whose local store is not there, are one line at once."""
    from pathlib import Path

    from geoadapt.errors import UsageError
    from geoadapt.mlflow.stores import require_store, resolve_tracking_uri  # no MLflow

    if Path(source).is_dir():
        return
    if not source.startswith("models:/") and any(sep in source for sep in ("/", "\\")):
        raise UsageError(f"{source}: no such artifacts directory")
    require_store(resolve_tracking_uri(tracking_uri), "--tracking-uri" if tracking_uri else "tracking uri")


def load_source(source: str, tracking_uri: str | None) -> Any:
    """The :class:`~geoadapt.loading.LoadedAdapter` of ``source``, MLflow kept quiet on stderr."""
    from geoadapt.commands._args import quiet_mlflow

    quiet_mlflow()
    from geoadapt.loading import load_adapter

    return load_adapter(source, tracking_uri)


def scores(loaded: Any, goal: Any, env_params: list[tuple[str, Any]], episodes: int,
           seed: int) -> tuple[dict[str, Any], Any, dict[str, Any]]:
    """``loaded`` evaluated on its trial's goal (or ``goal``) with ``env_params`` over its evaluation parameters: the
    ``eval/*`` metrics with the source, class, task and goal, and the goal and env parameters used. A parameter or
    goal the adapter's task refuses is a :class:`~geoadapt.errors.UsageError` naming the flag."""
    from geoadapt.errors import UsageError

    task = loaded.config.task_spec
    try:
        env = task.env_kwargs(dict(env_params), label="--env")
        goal = task.check_goal(goal) if goal is not None else None
    except ValueError as exc:
        raise UsageError(str(exc) if str(exc).startswith("--env") else f"--goal: {exc}") from None
    result = loaded.evaluate(episodes=episodes, goal=goal, seed=seed, **env)
    doc = {k: v for k, v in result.items() if k.startswith("eval/")}
    doc.update({"source": loaded.source, "target_class": loaded.config.target_class, "task": loaded.config.task,
                "goal": list(goal if goal is not None else loaded.config.goal),
                "trial_success_rate": loaded.metrics.get("eval/success_rate")})
    return doc, goal, env

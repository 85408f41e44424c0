"""PPO on the target task's reward, optimising only the adapter's parameters (wraps
:func:`geoadapt.rl.ppo.train_ppo` with the task's base-policy recipe, ``Task.base_ppo``, and its training
episodes cut at ``Task.train_episode_steps`` and bootstrapped). Uses no demos. One iteration =
one PPO update; the budget is env steps. The ensemble's selection criterion is minus the mean training-episode
return of the last updates."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pydantic

from geoadapt.adapters.base import Adapter
from geoadapt.optim.base import Budget, FitContext, FitResult, Optimiser, Settings
from geoadapt.rl.ppo import train_ppo
from geoadapt.rl.ppo_config import PPOConfig
from geoadapt.rollout import RolloutStream
from geoadapt.tasks import DEFAULT_TASK, Goal, Task, get_task

DEFAULT_ENV_STEPS = 200_000
SELECTION_UPDATES = 5


class PPOSettings(Settings):
    """Overrides of the base policies' PPO config (None: its value)."""

    num_envs: int | None = pydantic.Field(None, ge=1)
    num_steps: int | None = pydantic.Field(None, ge=1)
    epochs: int | None = pydantic.Field(None, ge=1)
    minibatches: int | None = pydantic.Field(None, ge=1)
    lr: float | None = pydantic.Field(None, gt=0.0)
    ent_coef: float | None = pydantic.Field(None, ge=0.0)
    gamma: float | None = pydantic.Field(None, ge=0.0, le=1.0)
    gae_lambda: float | None = pydantic.Field(None, ge=0.0, le=1.0)
    clip: float | None = pydantic.Field(None, gt=0.0)
    anneal_lr: bool | None = None
    train_max_episode_steps: int | None = pydantic.Field(None, ge=1)
    """training episodes are cut (and bootstrapped) here; None: the task's base-policy value (CarGoal: 200)"""


def ppo_config(settings: PPOSettings, env_steps: int, task: str | Task = DEFAULT_TASK) -> PPOConfig:
    """The task's base-policy PPO config with ``settings`` applied and ``env_steps`` as the budget."""
    overrides = {k: v for k, v in settings.model_dump().items() if v is not None and k != "train_max_episode_steps"}
    return replace(PPOConfig(**get_task(task).base_ppo), total_env_steps=max(1, int(env_steps)), **overrides)


def train_episode_limit(settings: PPOSettings, task: str | Task = DEFAULT_TASK) -> int:
    """Training episodes are cut (and bootstrapped) here."""
    return settings.train_max_episode_steps or get_task(task).train_steps


def make_train_env(goal: Goal, settings: PPOSettings, num_envs: int, task: str | Task = DEFAULT_TASK):
    """The training vector env built here (for callers that hold their own env)."""
    return get_task(task).make_vec(num_envs, goal=goal, max_episode_steps=train_episode_limit(settings, task))


def open_train_rollouts(context: FitContext, settings: PPOSettings, num_envs: int) -> RolloutStream:
    """The training rollouts on the target goal from the context's rollout source, reset with its seed."""
    limit = train_episode_limit(settings, context.task)
    if context.env.get("max_episode_steps") is not None:  # a tighter time limit of the task cuts training too
        limit = min(limit, int(context.env["max_episode_steps"]))
    return context.open_rollouts(num_envs, context.seed, max_episode_steps=limit)


class _Diverged(Exception):
    pass


class PPO(Optimiser):
    name = "ppo"
    settings_model = PPOSettings
    learns_from_demos = False
    needs_demos = False
    uses_env = True

    def resolved_budget(self, budget: Budget, task: str = DEFAULT_TASK) -> dict[str, int | None]:
        """``iterations``: PPO's updates, whole rollouts within the env-step budget (``iterations`` caps them)."""
        config = self._config(budget, task)
        return {"iterations": config.total_env_steps // config.batch_size, "env_steps": config.total_env_steps}

    def _config(self, budget: Budget, task: str) -> PPOConfig:
        env_steps = DEFAULT_ENV_STEPS if budget.env_steps is None else budget.env_steps
        config = ppo_config(self.settings, env_steps, task)  # type: ignore[arg-type]
        if budget.iterations is not None:
            config = replace(config, total_env_steps=min(config.total_env_steps, budget.iterations * config.batch_size))
        return config

    def fit(self, adapter: Adapter, context: FitContext, budget: Budget) -> FitResult:
        s: PPOSettings = self.settings  # type: ignore[assignment]
        config = self._config(budget, context.task)
        stream = open_train_rollouts(context, s, config.num_envs)
        result = FitResult(loss=float("nan"))

        def on_update(metrics: dict[str, float], steps: int) -> None:
            result.history.append(metrics)
            result.iterations += 1
            result.env_steps = steps
            context.emit(metrics, result.iterations)
            if not math.isfinite(metrics.get("train/loss", 0.0)):
                raise _Diverged

        try:
            ppo_result = train_ppo(adapter, stream, config, context.seed, on_update=on_update)
            result.env_steps = ppo_result.env_steps
        except _Diverged:
            result.diverged = True
        finally:
            stream.close()
        returns = [h["train/episode_return"] for h in result.history[-SELECTION_UPDATES:]
                   if math.isfinite(h.get("train/episode_return", float("nan")))]
        result.selection = -float(np.mean(returns)) if returns else float("nan")
        result.loss = float(result.history[-1].get("train/loss", float("nan"))) if result.history else float("nan")
        return result

"""PPO on the target task's reward, optimising only the adapter's parameters (wraps
:func:`geoadapt.rl.ppo.train_ppo`). Uses no demos. One iteration = one PPO update; the budget is env steps.
The ensemble's selection criterion is minus the mean training-episode return of the last updates."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pydantic

from geoadapt.adapters.base import Adapter
from geoadapt.envs import ENV_ID
from geoadapt.optim.base import Budget, FitContext, FitResult, Optimiser, Settings

DEFAULT_ENV_STEPS = 200_000
SELECTION_UPDATES = 5


class PPOSettings(Settings):
    """Overrides of :class:`geoadapt.rl.ppo.PPOConfig` (its defaults otherwise)."""

    num_envs: int = pydantic.Field(16, ge=1)
    num_steps: int = pydantic.Field(64, ge=1)
    epochs: int = pydantic.Field(10, ge=1)
    minibatches: int = pydantic.Field(2, ge=1)
    lr: float = pydantic.Field(2e-3, gt=0.0)
    ent_coef: float = pydantic.Field(0.0, ge=0.0)
    gamma: float = pydantic.Field(0.96, ge=0.0, le=1.0)
    gae_lambda: float = pydantic.Field(0.95, ge=0.0, le=1.0)
    clip: float = pydantic.Field(0.2, gt=0.0)
    anneal_lr: bool = True


class _Diverged(Exception):
    pass


class PPO(Optimiser):
    name = "ppo"
    settings_model = PPOSettings
    needs_demos = False
    uses_env = True

    def fit(self, adapter: Adapter, context: FitContext, budget: Budget) -> FitResult:
        from geoadapt.rl.ppo import PPOConfig, train_ppo

        s: PPOSettings = self.settings  # type: ignore[assignment]
        env_steps = DEFAULT_ENV_STEPS if budget.env_steps is None else budget.env_steps
        if budget.iterations is not None:
            env_steps = min(env_steps, budget.iterations * s.num_envs * s.num_steps)
        config = PPOConfig(total_env_steps=max(1, env_steps), **s.model_dump())
        env = gym.make_vec(ENV_ID, num_envs=s.num_envs, goal=context.goal)
        result = FitResult(loss=float("nan"))

        def on_update(metrics: dict[str, float], steps: int) -> None:
            result.history.append(metrics)
            result.iterations += 1
            result.env_steps = steps
            context.emit(metrics, result.iterations)
            if not math.isfinite(metrics.get("train/loss", 0.0)):
                raise _Diverged

        try:
            ppo_result = train_ppo(adapter, env, config, context.seed, on_update=on_update)
            result.env_steps = ppo_result.env_steps
        except _Diverged:
            result.diverged = True
        finally:
            env.close()
        returns = [h["train/episode_return"] for h in result.history[-SELECTION_UPDATES:]
                   if math.isfinite(h.get("train/episode_return", float("nan")))]
        result.selection = -float(np.mean(returns)) if returns else float("nan")
        result.loss = float(result.history[-1].get("train/loss", float("nan"))) if result.history else float("nan")
        return result

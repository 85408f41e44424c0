"""Advantage-weighted regression (Peng et al. 2019) from the demos (with their rewards) and own rollouts.

Each iteration: (1) collect ``num_envs x num_steps`` stochastic timesteps in the target env (skipped when
the env-step budget is spent or zero: offline AWR on the demos alone), add them to a buffer that starts with
the demo timesteps; (2) compute TD(lambda) returns R on the buffer with the current value function and fit V
to them; (3) fit the policy by weighted maximum likelihood

    max_theta  sum_i w_i log pi_theta(a_i | s_i),   w_i = min(exp((R_i - V(s_i)) / beta), max_weight).

One iteration = one such round. The ensemble's selection criterion is minus the mean return of the episodes
finished in the last rollout (the final weighted NLL when no env steps are taken).
"""

from __future__ import annotations

import math

import numpy as np
import pydantic
import torch

from geoadapt.adapters.base import Adapter
from geoadapt.kernels import adam
from geoadapt.losses import nll_loss
from geoadapt.optim.base import Budget, FitContext, FitResult, Optimiser, Settings
from geoadapt.optim.rollout import Roller, Transitions
from geoadapt.rl.ppo import ValueNet
from geoadapt.tasks import DEFAULT_TASK, get_task

DEFAULT_ENV_STEPS = 16_384
OFFLINE_ITERATIONS = 5


class AWRSettings(Settings):
    beta: float = pydantic.Field(0.5, gt=0.0)
    """temperature of the advantage weights (returns are in the env's 0.1-scaled reward units)"""
    max_weight: float = pydantic.Field(20.0, gt=0.0)
    """clip of the weights"""
    gamma: float = pydantic.Field(0.96, ge=0.0, le=1.0)
    """discount"""
    lam: float = pydantic.Field(0.95, ge=0.0, le=1.0)
    """TD(lambda) of the return targets"""
    num_envs: int = pydantic.Field(16, ge=1)
    """cars per rollout"""
    num_steps: int = pydantic.Field(64, ge=1)
    """decisions per car per rollout"""
    policy_steps: int = pydantic.Field(100, ge=1)
    """Adam steps on the policy per iteration"""
    value_steps: int = pydantic.Field(100, ge=1)
    """Adam steps on the value function per iteration"""
    batch_size: int = pydantic.Field(256, ge=1)
    """minibatch size for both fits"""
    lr: float = pydantic.Field(1e-3, gt=0.0)
    """policy learning rate"""
    value_lr: float = pydantic.Field(1e-3, gt=0.0)
    """value learning rate"""
    buffer: int = pydantic.Field(50_000, ge=1)
    """most recent timesteps kept (demos included until pushed out)"""


def lambda_returns(t: Transitions, next_values: np.ndarray, gamma: float, lam: float) -> np.ndarray:
    """TD(lambda) returns over time-ordered segments:
    ``R_t = r_t + gamma (1 - terminal_t) [(1 - lambda) V(s_{t+1}) + lambda R_{t+1}]``, with ``R_{t+1}``
    replaced by ``V(s_{t+1})`` where the segment is cut."""
    n = len(t)
    rewards, nxt = t.rewards.tolist(), next_values.tolist()  # Python floats: a float64 loop without NumPy's scalars
    stop = (t.cut | t.terminal).tolist()
    terminal = t.terminal.tolist()
    out = [0.0] * n
    nxt_ret = 0.0
    for i in range(n - 1, -1, -1):
        tail = nxt[i] if stop[i] or i == n - 1 else (1 - lam) * nxt[i] + lam * nxt_ret
        nxt_ret = out[i] = rewards[i] + gamma * (0.0 if terminal[i] else tail)
    return np.asarray(out, dtype=np.float64)


def demo_transitions(context: FitContext) -> Transitions | None:
    d = context.demos
    if d is None or len(d) == 0:
        return None
    return Transitions(d.obs, d.actions, d.rewards, d.next_obs, d.terminated.copy(), d.truncated & ~d.terminated)


class _Learner:
    """AWR's state through a fit: the buffer, the value net and both optimisers, and one generator for the
    minibatches of both fits."""

    def __init__(self, adapter: Adapter, settings: AWRSettings, buffer: Transitions | None, seed: int,
                 obs_dim: int) -> None:
        self.adapter, self.s, self.buffer = adapter, settings, buffer
        self.gen = torch.Generator().manual_seed(int(seed))
        self.value = ValueNet(obs_dim, generator=torch.Generator().manual_seed(int(seed) + 1))
        if buffer is not None:
            self.value.obs_norm.update(torch.as_tensor(buffer.obs))
        self.v_opt = adam(self.value.parameters(), lr=settings.value_lr)
        self.p_opt = adam([p for _, p in adapter.trainable()], lr=settings.lr)

    def add(self, fresh: Transitions) -> None:
        if self.buffer is None:
            self.value.obs_norm.update(torch.as_tensor(fresh.obs))
        buffer = fresh if self.buffer is None else Transitions.concat([self.buffer, fresh])
        self.buffer = buffer.tail(self.s.buffer) if len(buffer) > self.s.buffer else buffer

    def fit(self) -> tuple[dict[str, float], bool]:
        """One round on the buffer: TD(lambda) returns, the value fit, the weighted-likelihood policy fit.
        Returns its metrics and whether the policy loss went non-finite."""
        s, buffer, value = self.s, self.buffer, self.value
        self.obs, self.act = torch.as_tensor(buffer.obs), torch.as_tensor(buffer.actions)
        with torch.no_grad():
            v_next = value(torch.as_tensor(buffer.next_obs)).numpy()
        ret = torch.as_tensor(lambda_returns(buffer, v_next, s.gamma, s.lam), dtype=torch.float32)
        n = len(buffer)
        for _ in range(s.value_steps):
            idx = torch.randint(0, n, (min(s.batch_size, n),), generator=self.gen)
            v_loss = (value(self.obs[idx]) - ret[idx]).pow(2).mean()
            self.v_opt.zero_grad(set_to_none=True)
            v_loss.backward()
            self.v_opt.step()
        with torch.no_grad():
            adv = ret - value(self.obs)
            self.weights = torch.exp(adv / s.beta).clamp(max=s.max_weight)
        diverged = False
        for _ in range(s.policy_steps):
            idx = torch.randint(0, n, (min(s.batch_size, n),), generator=self.gen)
            loss = nll_loss(self.adapter, self.obs[idx], self.act[idx], self.weights[idx])
            if not torch.isfinite(loss):
                diverged = True
                break
            self.p_opt.zero_grad(set_to_none=True)
            loss.backward()
            self.p_opt.step()
        return {"train/loss": float(loss.detach()), "train/value_loss": float(v_loss.detach()),
                "train/mean_weight": float(self.weights.mean())}, diverged

    def final_nll(self) -> float:
        with torch.no_grad():
            return float(nll_loss(self.adapter, self.obs, self.act, self.weights))


class AWR(Optimiser):
    name = "awr"
    settings_model = AWRSettings
    needs_demos = False
    uses_env = True

    @classmethod
    def budget_reason(cls, demo_timesteps: int, env_steps: int | None) -> str | None:
        if demo_timesteps == 0 and env_steps == 0:
            return "awr needs demo_timesteps > 0 or env_steps > 0"
        return None

    def resolved_budget(self, budget: Budget, task: str = DEFAULT_TASK) -> dict[str, int | None]:
        s: AWRSettings = self.settings  # type: ignore[assignment]
        env_steps = DEFAULT_ENV_STEPS if budget.env_steps is None else budget.env_steps
        online_iters = env_steps // (s.num_envs * s.num_steps)
        return {"iterations": budget.iterations or (online_iters if online_iters else OFFLINE_ITERATIONS),
                "env_steps": env_steps}

    def fit(self, adapter: Adapter, context: FitContext, budget: Budget) -> FitResult:
        s: AWRSettings = self.settings  # type: ignore[assignment]
        used = self.resolved_budget(budget)
        env_budget, iterations = used["env_steps"], used["iterations"]
        per_rollout = s.num_envs * s.num_steps
        online_iters = env_budget // per_rollout
        buffer = demo_transitions(context)
        if buffer is None and online_iters == 0:
            raise ValueError("awr needs demonstrations or an env-step budget")
        learner = _Learner(adapter, s, buffer, context.seed, get_task(context.task).obs_dim)
        roller = Roller(context.open_rollouts(s.num_envs, context.seed), context.seed) if online_iters else None
        result = FitResult(loss=float("nan"))
        last_returns: list[float] = []
        try:
            for it in range(iterations):
                metrics: dict[str, float] = {"train/iteration": float(it + 1)}
                if roller is not None and result.env_steps + per_rollout <= env_budget:
                    fresh, rets, succ = roller.collect(adapter, s.num_steps)
                    result.env_steps += per_rollout
                    learner.add(fresh)
                    if rets:
                        last_returns = rets
                        metrics["train/episode_return"] = float(np.mean(rets))
                        metrics["train/success_rate"] = float(np.mean(succ))
                fitted, result.diverged = learner.fit()
                metrics.update({**fitted, "train/env_steps": float(result.env_steps)})
                result.history.append(metrics)
                context.emit(metrics, it + 1)
                result.iterations = it + 1
                if result.diverged:
                    break
            final_nll = learner.final_nll()
        finally:
            if roller is not None:
                roller.close()
        result.loss = final_nll
        result.selection = -float(np.mean(last_returns)) if last_returns else None
        result.diverged = result.diverged or not math.isfinite(final_nll)
        return result

"""One adaptation trial: bases -> demos -> fit -> evaluation, with no Ray and no MLflow.

``run_trial(config)`` is what ``geoadapt adapt`` and every sweep trial call. Single-base classes
(``obs_align``, ``action_align``, ``action_realign``, ``residual``) use the paper's ensemble: one adapter is
fitted per base policy (same seed, same budget each; online optimisers split the env-step budget evenly)
and the lowest-loss one is kept (``info["chosen_base"]``). ``obs_align`` members start from the rigid prior
(``info["member_priors"]``: the rigid motion each base was aligned with) unless ``prior: identity``.
Switching classes are fitted once over all bases, from demos with DART noise in the demonstrator (``demo_noise``,
default 0.5 for them and 0 for every other class: :mod:`geoadapt.demos`), ``scratch`` once with none. Evaluation:
``evaluator(actor, goal, episodes=eval_episodes)`` with the adapter's deterministic mode
(:mod:`geoadapt.adapters.base`), the same for every class.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pydantic

from geoadapt.tasks import TARGET_GOAL, as_goal

TARGET_CLASSES = ("obs_align", "action_align", "action_realign", "soft_switch", "hard_switch", "residual", "scratch")
OPTIMISERS = ("cem", "sgd", "bc", "awr", "ppo")
SWITCHING = ("soft_switch", "hard_switch")
DEFAULT_ALPHA = 0.9
#: The switching classes' demonstrator noise (DART, :mod:`geoadapt.demos`): W must learn the corrective switches
#: of closed-loop driving, which noise-free expert demos never visit.
DEFAULT_SWITCH_DEMO_NOISE = 0.5


def pair_reason(target_class: str, optimiser: str) -> str | None:
    """Why ``optimiser`` cannot train ``target_class`` (None when the pair applies)."""
    from geoadapt.adapters import ADAPTERS
    from geoadapt.optim import OPTIMISERS as OPTIM_REGISTRY

    if target_class not in ADAPTERS:
        return f"unknown target class {target_class!r} (known: {', '.join(TARGET_CLASSES)})"
    if optimiser not in OPTIM_REGISTRY:
        return f"unknown optimiser {optimiser!r} (known: {', '.join(OPTIMISERS)})"
    return OPTIM_REGISTRY[optimiser].pair_reason(ADAPTERS[target_class])


class TrialConfig(pydantic.BaseModel, extra="forbid", frozen=True):
    """One trial. Every field is validated; an error names the field and the reason."""

    target_class: str
    """target policy class, one of TARGET_CLASSES"""
    optimiser: str
    """optimiser, one of OPTIMISERS"""
    goal: tuple[float, float] = TARGET_GOAL
    """target goal (x, y) in metres"""
    demo_timesteps: int = 2000
    """expert demo timesteps (>= 0; ignored, recorded as 0, by ppo)"""
    seed: int = 0
    """seed of the demos, the adapter's init and the optimiser"""
    demo_noise: float | None = None
    """std of the demonstrator's DART action noise (:mod:`geoadapt.demos`; None: 0.5 for the switching classes,
    0 for every other class)"""
    epsilon: float | None = None
    """hysteresis of hard_switch, in [0, 1] (default 0)"""
    alpha: float | None = None
    """weight of the posterior term of the switching loss, in [0, 1] (switching classes; default 0.9)"""
    prior: Literal["identity", "rigid"] | None = None
    """obs_align's initialisation: ``rigid`` (default) fits the rigid motion of the plane that best explains the
    demos first (:mod:`geoadapt.adapters.rigid`), ``identity`` starts the optimiser from T = identity"""
    env_steps: int | None = None
    """env-step budget of awr / ppo (None: the optimiser's default)"""
    iterations: int | None = None
    """optimiser iterations (None: the optimiser's default)"""
    optim: dict[str, float | int | str | bool] = {}
    """optimiser settings, validated by the optimiser's settings model"""
    eval_episodes: int = 100
    """evaluation episodes"""
    eval_every: int | None = None
    """also evaluate every N optimiser iterations during training (success over training, the paper's Fig. 3),
    reported as ``eval/success_rate`` and ``eval/switch_rate`` at that step; None: only at the end"""
    train_eval_episodes: int = 20
    """episodes of each evaluation during training"""
    base_policies: str | None = None
    """base-policy store directory (None: the shipped store)"""

    @pydantic.field_validator("target_class")
    @classmethod
    def _known_class(cls, v: str) -> str:
        if v not in TARGET_CLASSES:
            raise ValueError(f"unknown target class {v!r} (known: {', '.join(TARGET_CLASSES)})")
        return v

    @pydantic.field_validator("optimiser")
    @classmethod
    def _known_optimiser(cls, v: str) -> str:
        if v not in OPTIMISERS:
            raise ValueError(f"unknown optimiser {v!r} (known: {', '.join(OPTIMISERS)})")
        return v

    @pydantic.field_validator("goal")
    @classmethod
    def _finite_goal(cls, v: tuple[float, float]) -> tuple[float, float]:
        return as_goal(v)

    @pydantic.field_validator("demo_timesteps")
    @classmethod
    def _demos(cls, v: int) -> int:
        if v < 0:
            raise ValueError(f"demo_timesteps must be >= 0, got {v}")
        return v

    @pydantic.field_validator("demo_noise")
    @classmethod
    def _noise(cls, v: float | None) -> float | None:
        if v is not None and not (v >= 0.0 and math.isfinite(v)):
            raise ValueError(f"demo_noise must be a finite std >= 0, got {v}")
        return v

    @property
    def effective_demo_noise(self) -> float:
        if self.demo_noise is not None:
            return float(self.demo_noise)
        return DEFAULT_SWITCH_DEMO_NOISE if self.target_class in SWITCHING else 0.0

    @pydantic.field_validator("epsilon", "alpha")
    @classmethod
    def _unit(cls, v: float | None, info: pydantic.ValidationInfo) -> float | None:
        if v is not None and not (0.0 <= v <= 1.0):
            raise ValueError(f"{info.field_name} must be in [0, 1], got {v}")
        return v

    @pydantic.field_validator("env_steps")
    @classmethod
    def _env_steps(cls, v: int | None) -> int | None:
        if v is not None and v < 0:
            raise ValueError(f"env_steps must be >= 0, got {v}")
        return v

    @pydantic.field_validator("iterations", "eval_episodes", "eval_every", "train_eval_episodes")
    @classmethod
    def _positive(cls, v: int | None, info: pydantic.ValidationInfo) -> int | None:
        if v is not None and v < 1:
            raise ValueError(f"{info.field_name} must be >= 1, got {v}")
        return v

    @pydantic.model_validator(mode="after")
    def _consistent(self) -> TrialConfig:
        from geoadapt.optim import OPTIMISERS as OPTIM_REGISTRY

        if self.epsilon is not None and self.target_class != "hard_switch":
            raise ValueError(f"epsilon applies to hard_switch only, not {self.target_class}")
        if self.alpha is not None and self.target_class not in SWITCHING:
            raise ValueError(f"alpha applies to the switching classes only, not {self.target_class}")
        if self.prior is not None and self.target_class != "obs_align":
            raise ValueError(f"prior applies to obs_align only, not {self.target_class}")
        reason = pair_reason(self.target_class, self.optimiser)
        if reason is not None:
            raise ValueError(f"target_class {self.target_class} with optimiser {self.optimiser} does not apply: "
                             f"{reason}")
        opt = OPTIM_REGISTRY[self.optimiser]
        if opt.needs_demos and self.demo_timesteps == 0:
            raise ValueError(f"demo_timesteps must be > 0 for {self.optimiser} (it learns from demos)")
        if self.optimiser == "awr" and self.demo_timesteps == 0 and self.env_steps == 0:
            raise ValueError("awr needs demo_timesteps > 0 or env_steps > 0")
        try:
            opt.settings_model(**self.optim)
        except pydantic.ValidationError as exc:
            err = exc.errors()[0]
            where = ".".join(str(p) for p in err["loc"])
            raise ValueError(f"optim.{where}: {err['msg']}") from None
        return self


@dataclass
class TrialResult:
    metrics: dict[str, float]
    info: dict[str, Any] = field(default_factory=dict)
    adapter_state: dict[str, np.ndarray] = field(default_factory=dict)


def _load_bases(config: TrialConfig) -> list[Any]:
    from geoadapt.policies.store import load_store

    return load_store(config.base_policies)


def run_trial(
    config: TrialConfig | dict,
    *,
    bases: list[Any] | None = None,
    report: Callable[[dict[str, float], int], None] | None = None,
    evaluator: Callable[..., dict] | None = None,
    artifacts_dir: str | Path | None = None,
) -> TrialResult:
    """Run one trial (module docstring). ``bases``: pre-loaded store entries (``BasePolicy``); ``report``:
    called with every iteration's metrics and a step counting iterations across ensemble members (a
    :class:`geoadapt.metrics.MetricsSink` is one); ``evaluator``: replaces :func:`geoadapt.evaluation.evaluate`,
    and an evaluator that also serves training rollouts carries them as ``evaluator.rollouts`` (a
    :class:`geoadapt.rollout.RolloutSource`, e.g. the sweep's rollout-worker pool), which AWR and PPO then use."""
    import torch

    from geoadapt.adapters import ADAPTERS, build_adapter
    from geoadapt.adapters.scratch import Scratch
    from geoadapt.cache import cached_demos
    from geoadapt.evaluation import evaluate
    from geoadapt.losses import default_objective, demo_batch
    from geoadapt.optim import OPTIMISERS as OPTIM_REGISTRY
    from geoadapt.optim.base import Budget, FitContext

    start = time.perf_counter()
    if not isinstance(config, TrialConfig):
        config = TrialConfig.model_validate(config)
    entries = bases if bases is not None else _load_bases(config)
    policies = [e.policy for e in entries]
    names = [e.name for e in entries]
    cls = ADAPTERS[config.target_class]
    opt_cls = OPTIM_REGISTRY[config.optimiser]
    optimiser = opt_cls(config.optim)

    demo_steps = 0 if config.optimiser == "ppo" else config.demo_timesteps
    # Demo sets are content-addressed and built once per (goal, size, seed) for every trial and sweep.
    demo_noise = config.effective_demo_noise if demo_steps > 0 else 0.0
    demos = cached_demos(config.goal, demo_steps, config.seed, noise=demo_noise) if demo_steps > 0 else None
    evaluator = evaluator or evaluate
    current: list[Any] = []  # the adapter being fitted, for evaluations during training
    if config.eval_every is not None:
        report = _evaluating_report(report, current, config, evaluator)

    if config.target_class == "scratch":
        members: list[int | None] = [None]
    elif cls.multi_base:
        members = [None]
    else:
        members = list(range(len(policies)))
    env_budget = config.env_steps
    if env_budget is not None and opt_cls.uses_env and len(members) > 1:
        env_budget = env_budget // len(members)
    budget = Budget(demo_timesteps=demo_steps, env_steps=env_budget, iterations=config.iterations)

    fit_start = time.perf_counter()
    best = None
    member_losses: dict[str, float] = {}
    member_priors: dict[str, dict[str, float]] = {}
    use_prior = config.prior != "identity" and demos is not None
    env_steps_total = 0
    iterations_total = 0
    any_diverged = False
    step_offset = 0
    for member in members:
        adapter = build_adapter(config.target_class, policies, member, config.epsilon, config.seed)
        current[:] = [adapter]
        if isinstance(adapter, Scratch) and demos is not None:
            adapter.obs_norm.update(torch.as_tensor(demos.obs))  # offline data sets the scratch normaliser
        objective = default_objective(adapter, config.alpha)
        batch = demo_batch(demos, adapter) if demos is not None else None
        label = names[member] if member is not None else config.target_class
        prior = None
        if use_prior:  # the class's prior from the demos (obs_align: the rigid T), before the optimiser
            prior = adapter.fit_prior(objective, batch, torch.Generator().manual_seed(int(config.seed)))
        if prior is not None:
            member_priors[label] = prior
        context = FitContext(goal=config.goal, demos=demos, batch=batch, objective=objective, seed=config.seed,
                             report=report, step_offset=step_offset, report_every=config.eval_every or 50,
                             prior_fitted=prior is not None, rollouts=getattr(evaluator, "rollouts", None))
        fit = optimiser.fit(adapter, context, budget)
        step_offset += fit.iterations
        env_steps_total += fit.env_steps
        iterations_total += fit.iterations
        any_diverged |= fit.diverged
        member_losses[label] = fit.selection_loss
        key = fit.selection_loss
        if best is None or key < best[0]:
            best = (key, member, adapter, fit)
    assert best is not None
    _, member, adapter, fit = best
    fit_s = time.perf_counter() - fit_start

    if fit.diverged or not all(torch.isfinite(p).all() for p in adapter.parameters()):
        scores = {"eval/success_rate": float("nan"), "eval/mean_return": float("nan"),
                  "eval/switch_rate": float("nan")}
    else:
        adapter.eval()
        scores = evaluator(adapter, config.goal, episodes=config.eval_episodes)
    metrics: dict[str, float] = {k: float(v) for k, v in scores.items() if isinstance(v, int | float)}
    metrics.update({
        "data/demo_timesteps": float(demo_steps),
        "data/env_steps": float(env_steps_total),
        "train/loss": float(fit.loss),
        "train/iterations": float(iterations_total),
        "time/fit_s": fit_s,
        "time/wall_s": time.perf_counter() - start,
    })
    info: dict[str, Any] = {
        "chosen_base": names[member] if member is not None else None,
        "chosen_base_index": member,
        "member_losses": member_losses,
        **({"member_priors": member_priors} if member_priors else {}),
        "n_trainable_params": adapter.num_params,
        "diverged": bool(fit.diverged),
        "any_member_diverged": bool(any_diverged),
        "objective": objective.kind,
        "alpha": objective.alpha if objective.kind == "switch" else None,
        "epsilon": (config.epsilon or 0.0) if config.target_class == "hard_switch" else None,
        "demo_noise": demo_noise,
    }
    result = TrialResult(metrics=metrics, info=info, adapter_state=adapter.adapter_state())
    if artifacts_dir is not None:
        write_artifacts(Path(artifacts_dir), config, result, adapter)
    return result


def _evaluating_report(
    report: Callable[[dict[str, float], int], None] | None,
    current: list[Any],
    config: TrialConfig,
    evaluator: Callable[..., dict],
) -> Callable[[dict[str, float], int], None]:
    """Wrap ``report`` so that every ``eval_every`` iterations the adapter being fitted is evaluated too."""
    import torch

    def wrapped(metrics: dict[str, float], step: int) -> None:
        if step % int(config.eval_every) == 0 and current:
            adapter = current[0]
            if all(torch.isfinite(p).all() for p in adapter.parameters()):
                was_training = adapter.training
                adapter.eval()
                scores = evaluator(adapter, config.goal, episodes=config.train_eval_episodes)
                adapter.train(was_training)
                metrics = {**metrics, "eval/success_rate": float(scores["eval/success_rate"]),
                           "eval/switch_rate": float(scores["eval/switch_rate"])}
        if report is not None:
            report(metrics, step)

    return wrapped


def _atomic_write(path: Path, write: Callable[[Any], None], mode: str = "wb") -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def render_episode(actor: Any, goal: tuple[float, float], seed: int = 10_000, max_frames: int = 400) -> list:
    """One deterministic evaluation episode (the first evaluation car's start) as RGB frames."""
    import gymnasium as gym
    import torch

    from geoadapt.envs import ENV_ID

    env = gym.make(ENV_ID, goal=goal, render_mode="rgb_array")
    obs, _ = env.reset(seed=seed)
    if hasattr(actor, "reset"):
        actor.reset(np.ones(1, dtype=bool))
    frames = [env.render()]
    with torch.no_grad():
        for _ in range(max_frames):
            action = actor.act(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))[0].numpy()
            obs, _, terminated, truncated, _ = env.step(action)
            frames.append(env.render())
            if terminated or truncated:
                break
    env.close()
    return frames


def write_artifacts(directory: Path, config: TrialConfig, result: TrialResult, adapter: Any) -> None:
    """adapter.npz (the adapter's own state), config.json (config, metrics, info), episode.gif and
    trajectory.json (the (x, y) path of that same first evaluation episode)."""
    from PIL import Image

    from geoadapt.evaluation import evaluate

    directory.mkdir(parents=True, exist_ok=True)
    _atomic_write(directory / "adapter.npz", lambda f: np.savez(f, **result.adapter_state))
    doc = {"config": config.model_dump(mode="json"), "metrics": result.metrics, "info": result.info}
    _atomic_write(directory / "config.json", lambda f: json.dump(doc, f, indent=2, default=str), mode="w")
    path = evaluate(adapter, config.goal, episodes=1, record_trajectory=True)["trajectory"]
    _atomic_write(directory / "trajectory.json", lambda f: json.dump(path, f), mode="w")
    frames = render_episode(adapter, config.goal)
    images = [Image.fromarray(np.asarray(fr)) for fr in frames[::2]]
    _atomic_write(directory / "episode.gif", lambda f: images[0].save(
        f, format="GIF", save_all=True, append_images=images[1:], duration=80, loop=0))

"""``geoadapt bench ppo``: our PPO against Stable-Baselines3's PPO on CarGoal, same budget and settings.

Both train a (64, 64) tanh Gaussian policy with a separate (64, 64) value net on one base goal for the same
env-step budget with the base-policy settings (64 envs x 16 steps, 10 epochs of 2 minibatches of 512,
lr 2e-3 linearly annealed, gamma 0.99, GAE 0.95, clip 0.2 on the ratio and the value, no entropy bonus,
grad-norm clip 0.5, advantage normalisation, running observation normalisation, training episodes cut at
200 steps and bootstrapped). SB3 steps 64 single CarGoal envs in a ``DummyVecEnv`` (its usual vector env)
with ``VecNormalize`` for the observations; ours steps the pymunk-batched vector env. Each runs on one
torch thread. Reported: training env-steps/s (budget / training wall time, and per CPU second of this process,
which other processes sharing the cores disturb far less), the final success rate over
``--episodes`` deterministic episodes (:func:`geoadapt.evaluation.evaluate`, seed 10000), and the ratios.

Stable-Baselines3 is a benchmark-only extra: ``pip install -e '.[bench]'``.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym
import numpy as np

from geoadapt.commands._args import goal_arg, non_negative_int, positive_int
from geoadapt.envs import ENV_ID
from geoadapt.errors import UsageError
from geoadapt.tasks import BASE_GOALS

# The CLI imports every subcommand and bench module to build its parser, so torch (a ~2 s import) and the
# project modules that import it are imported inside the functions that use them, never at module level here.
# Stable-Baselines3 is an optional extra (``.[bench]``), imported only where it is used.


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=positive_int, default=200_000, metavar="N", help="env-step budget for each")
    p.add_argument("--goal", type=goal_arg, default=BASE_GOALS[0], metavar="X,Y", help="goal to train on")
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="S")
    p.add_argument("--episodes", type=positive_int, default=200, metavar="N", help="evaluation episodes")
    p.add_argument("--sb3-defaults", action="store_true",
                   help="also run SB3's PPO with its own default settings (1 env, 2048 steps, minibatch 64, "
                        "lr 3e-4, no observation normalisation) as a reference row 'sb3_defaults' (slow)")


def _require_sb3() -> Any:
    try:
        import stable_baselines3
    except ImportError:
        raise UsageError("stable-baselines3 is not installed; install the bench extra: "
                         "pip install -e '.[bench]'") from None
    return stable_baselines3


class _SB3Actor:
    """Deterministic actor over an SB3 model and its VecNormalize observation statistics."""

    def __init__(self, model: Any, vec_normalize: Any | None) -> None:
        self.model, self.norm = model, vec_normalize

    def act(self, obs: Any) -> Any:
        import torch  # heavy: see the note at the imports

        normed = np.asarray(obs, dtype=np.float32)
        if self.norm is not None:
            normed = self.norm.normalize_obs(normed)
        action, _ = self.model.predict(normed, deterministic=True)
        return torch.as_tensor(action)


def _run_sb3(goal: tuple[float, float], steps: int, seed: int, episodes: int) -> dict[str, Any]:
    # optional (SB3) and heavy (torch) imports: see the note at the imports
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
    from torch import nn

    from geoadapt.rl.base_policies import BASE_PPO_CONFIG, TRAIN_MAX_EPISODE_STEPS

    c = BASE_PPO_CONFIG
    envs = DummyVecEnv([lambda: gym.make(ENV_ID, goal=goal, max_episode_steps=TRAIN_MAX_EPISODE_STEPS)
                        for _ in range(c.num_envs)])
    envs.seed(seed)
    venv = VecNormalize(envs, norm_obs=True, norm_reward=False, clip_obs=10.0, gamma=c.gamma)
    model = PPO(
        "MlpPolicy", venv, learning_rate=lambda progress: c.lr * progress, n_steps=c.num_steps,
        batch_size=c.minibatch_size, n_epochs=c.epochs, gamma=c.gamma, gae_lambda=c.gae_lambda,
        clip_range=c.clip, clip_range_vf=c.clip, normalize_advantage=c.norm_adv, ent_coef=c.ent_coef,
        vf_coef=c.vf_coef, max_grad_norm=c.max_grad_norm, seed=seed, device="cpu", verbose=0,
        policy_kwargs={"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "activation_fn": nn.Tanh,
                       "log_std_init": 0.0, "ortho_init": True},
    )
    budget = (steps // c.batch_size) * c.batch_size
    return _learn_and_score(model, venv, goal, budget, episodes)


def _run_sb3_defaults(goal: tuple[float, float], steps: int, seed: int, episodes: int) -> dict[str, Any]:
    """SB3's PPO exactly as its documentation starts it (the setting of SB3's usual speed figures)."""
    # optional (SB3) and heavy (torch) imports: see the note at the imports
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from geoadapt.rl.base_policies import TRAIN_MAX_EPISODE_STEPS

    venv = DummyVecEnv([lambda: gym.make(ENV_ID, goal=goal, max_episode_steps=TRAIN_MAX_EPISODE_STEPS)])
    venv.seed(seed)
    model = PPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=0)
    budget = max(1, steps // model.n_steps) * model.n_steps  # whole rollouts, as for the other two
    return _learn_and_score(model, None, goal, budget, episodes)


def _learn_and_score(model: Any, venv: Any | None, goal: tuple[float, float], budget: int,
                     episodes: int) -> dict[str, Any]:
    from geoadapt.evaluation import evaluate  # heavy (torch): see the note at the imports
    from geoadapt.rl.base_policies import EVAL_SEED

    start, start_cpu = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=budget)
    wall, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    if venv is not None:
        venv.training = False
    scores = evaluate(_SB3Actor(model, venv), goal, episodes=episodes, seed=EVAL_SEED)
    return _row(int(model.num_timesteps), wall, cpu, scores["eval/success_rate"], scores["eval/mean_return"])


def _run_ours(goal: tuple[float, float], steps: int, seed: int, episodes: int) -> dict[str, Any]:
    from geoadapt.rl.base_policies import train_base_policy  # heavy (torch): see the note at the imports

    entry = train_base_policy(goal, seed, steps, eval_episodes=episodes)
    return _row(entry.env_steps, entry.extra["train_wall_s"], entry.extra["train_cpu_s"], entry.success_rate,
                entry.mean_return)


def _row(env_steps: int, wall: float, cpu: float, success: float, mean_return: float) -> dict[str, Any]:
    return {"env_steps": env_steps, "train_wall_s": wall, "train_cpu_s": cpu, "env_steps_per_s": env_steps / wall,
            "env_steps_per_cpu_s": env_steps / cpu, "eval/success_rate": success, "eval/mean_return": mean_return}


def run(args: argparse.Namespace) -> dict:
    import torch  # heavy: see the note at the imports

    from geoadapt.rl.base_policies import BASE_PPO_CONFIG

    _require_sb3()
    torch.set_num_threads(1)
    import torch._dynamo  # noqa: F401  (a one-off ~2 s import on first optimiser step: paid before either timing)
    ours = _run_ours(args.goal, args.steps, args.seed, args.episodes)
    sb3 = _run_sb3(args.goal, args.steps, args.seed, args.episodes)
    extra = {}
    if args.sb3_defaults:
        ref = _run_sb3_defaults(args.goal, args.steps, args.seed, args.episodes)
        extra = {"sb3_defaults": ref, "speed_ratio_vs_sb3_defaults": ours["env_steps_per_s"] / ref["env_steps_per_s"],
                 "cpu_speed_ratio_vs_sb3_defaults": ours["env_steps_per_cpu_s"] / ref["env_steps_per_cpu_s"]}
    return {
        "goal": list(args.goal),
        "seed": args.seed,
        "budget_env_steps": args.steps,
        "settings": BASE_PPO_CONFIG.to_dict(),
        "torch_threads": torch.get_num_threads(),
        "geoadapt": ours,
        "sb3": sb3,
        "speed_ratio": ours["env_steps_per_s"] / sb3["env_steps_per_s"],
        "cpu_speed_ratio": ours["env_steps_per_cpu_s"] / sb3["env_steps_per_cpu_s"],
        "success_ratio": (ours["eval/success_rate"] / sb3["eval/success_rate"]
                          if sb3["eval/success_rate"] > 0 else None),
        "equal_or_better_success": ours["eval/success_rate"] >= sb3["eval/success_rate"],
        **extra,
    }

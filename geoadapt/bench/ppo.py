"""``geoadapt bench ppo [--task T]``: our PPO against Stable-Baselines3's PPO on a task, same budget and settings.

Both train a (64, 64) tanh Gaussian policy with a separate (64, 64) value net on one base goal for the same
env-step budget with the base-policy settings (64 envs x 16 steps, 10 epochs of 2 minibatches of 512,
lr 2e-3 linearly annealed, gamma 0.99, GAE 0.95, clip 0.2 on the ratio and the value, no entropy bonus,
grad-norm clip 0.5, advantage normalisation, running observation normalisation, training episodes cut at
200 steps and bootstrapped; another task: its own ``Task.base_ppo`` and ``train_episode_steps``). SB3 steps 64
single envs (``Task.make_env``) in a ``DummyVecEnv`` (its usual vector env) with ``VecNormalize`` for the
observations; ours steps the task's vector env (CarGoal's is pymunk-batched). Each runs on one torch thread.
With ``--eval-every N`` both are also evaluated every N env steps (``--eval-episodes``, the same seed), and each
row reports the env steps and the training wall time (evaluations excluded) at which it first reached
``--threshold`` success (None: not within the budget). Reported: training env-steps/s (budget / training wall
time, and per CPU second of this process, which other processes sharing the cores disturb far less), the final
success rate over
``--episodes`` deterministic episodes (:func:`geoadapt.evaluation.evaluate`, seed 10000), and the ratios.

Stable-Baselines3 is a benchmark-only extra: ``pip install -e '.[bench]'``.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from geoadapt.commands._args import (
    GOAL_METAVAR,
    add_task_argument,
    goal_arg,
    non_negative_int,
    positive_int,
    task_goal,
    task_of,
)
from geoadapt.errors import UsageError

# The CLI imports every subcommand and bench module to build its parser, so torch (a ~2 s import) and the
# project modules that import it are imported inside the functions that use them, never at module level here.
# Stable-Baselines3 is an optional extra (``.[bench]``), imported only where it is used.


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=positive_int, default=200_000, metavar="N", help="env-step budget for each")
    add_task_argument(p)
    p.add_argument("--goal", type=goal_arg, default=None, metavar=GOAL_METAVAR,
                   help="goal to train on, the task's goal_dim numbers (default: the task's first base goal)")
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="S")
    p.add_argument("--episodes", type=positive_int, default=200, metavar="N", help="evaluation episodes")
    p.add_argument("--sb3-defaults", action="store_true",
                   help="also run SB3's PPO with its own default settings (1 env, 2048 steps, minibatch 64, "
                        "lr 3e-4, no observation normalisation) as a reference row 'sb3_defaults' (slow)")
    p.add_argument("--eval-every", type=positive_int, default=None, metavar="N",
                   help="also evaluate both every N env steps: env steps and wall time to --threshold success")
    p.add_argument("--eval-episodes", type=positive_int, default=50, metavar="N", help="episodes of those evaluations")
    p.add_argument("--threshold", type=float, default=0.95, metavar="P", help="success rate to time (default 0.95)")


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


class _Watch:
    """Evaluations during training every ``every`` env steps: when the success rate first reached ``threshold``,
    in env steps and in training wall time (the evaluations' own time left out)."""

    def __init__(self, task: Any, goal: Any, every: int | None, episodes: int, threshold: float) -> None:
        self.task, self.goal, self.every, self.episodes, self.threshold = task, goal, every, episodes, threshold
        self.next, self.start, self.eval_s, self.eval_cpu_s = every or 0, time.perf_counter(), 0.0, 0.0
        self.curve: list[tuple[int, float]] = []
        self.reached: tuple[int, float] | None = None

    def begin(self) -> None:
        """Training starts now (the clock of the time to the threshold; set-up before it is not training)."""
        self.start = time.perf_counter()

    def __call__(self, actor: Any, env_steps: int, elapsed: float | None = None) -> None:
        """An update's callback; ``elapsed``: the trainer's own clock at this update (its training wall time so
        far), else the time since :meth:`begin`."""
        if self.every is None or env_steps < self.next:
            return
        from geoadapt.evaluation import evaluate  # heavy (torch): see the note at the imports
        from geoadapt.rl.base_policies import EVAL_SEED

        self.next = (env_steps // self.every + 1) * self.every
        t0, c0 = time.perf_counter(), time.process_time()
        trained = (t0 - self.start if elapsed is None else elapsed) - self.eval_s  # the evaluations so far left out
        rate = evaluate(actor, self.goal, episodes=self.episodes, seed=EVAL_SEED, task=self.task)["eval/success_rate"]
        self.eval_s += time.perf_counter() - t0
        self.eval_cpu_s += time.process_time() - c0
        self.curve.append((int(env_steps), float(rate)))
        if self.reached is None and rate >= self.threshold:
            self.reached = (int(env_steps), trained)

    def row(self) -> dict[str, Any]:
        if self.every is None:
            return {}
        steps, wall = self.reached or (None, None)
        return {"env_steps_to_threshold": steps, "train_wall_s_to_threshold": wall, "success_curve": self.curve}


def _sb3_callback(watch: _Watch, venv: Any) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback  # optional (SB3): see the note at the imports

    class WatchCallback(BaseCallback):
        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            venv.training = False
            watch(_SB3Actor(self.model, venv), self.model.num_timesteps)
            venv.training = True

    return WatchCallback()


def _run_sb3(task: Any, goal: tuple[float, ...], steps: int, seed: int, episodes: int, watch: _Watch) -> dict[str, Any]:
    # optional (SB3) and heavy (torch) imports: see the note at the imports
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
    from torch import nn

    from geoadapt.rl.base_policies import base_ppo_config

    c = base_ppo_config(task)
    envs = DummyVecEnv([lambda: task.make_env(goal, max_episode_steps=task.train_steps)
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
    return _learn_and_score(task, model, venv, goal, budget, episodes, watch)


def _run_sb3_defaults(task: Any, goal: tuple[float, ...], steps: int, seed: int, episodes: int) -> dict[str, Any]:
    """SB3's PPO exactly as its documentation starts it (the setting of SB3's usual speed figures)."""
    # optional (SB3) and heavy (torch) imports: see the note at the imports
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([lambda: task.make_env(goal, max_episode_steps=task.train_steps)])
    venv.seed(seed)
    model = PPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=0)
    budget = max(1, steps // model.n_steps) * model.n_steps  # whole rollouts, as for the other two
    return _learn_and_score(task, model, None, goal, budget, episodes, None)


def _learn_and_score(task: Any, model: Any, venv: Any | None, goal: tuple[float, ...], budget: int,
                     episodes: int, watch: _Watch | None) -> dict[str, Any]:
    from stable_baselines3.common.logger import Logger

    from geoadapt.evaluation import evaluate  # heavy (torch): see the note at the imports
    from geoadapt.rl.base_policies import EVAL_SEED

    callback = _sb3_callback(watch, venv) if watch is not None and watch.every is not None else None
    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3's default makes an empty /tmp/SB3-<date> per run
    if watch is not None:
        watch.begin()
    start, start_cpu = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=budget, callback=callback)
    wall, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    if watch is not None:  # its evaluations are not training time
        wall, cpu = wall - watch.eval_s, cpu - watch.eval_cpu_s
    if venv is not None:
        venv.training = False
    scores = evaluate(_SB3Actor(model, venv), goal, episodes=episodes, seed=EVAL_SEED, task=task)
    row = _row(int(model.num_timesteps), wall, cpu, scores["eval/success_rate"], scores["eval/mean_return"])
    return {**row, **(watch.row() if watch is not None else {})}


def _run_ours(task: Any, goal: tuple[float, ...], steps: int, seed: int, episodes: int,
              watch: _Watch) -> dict[str, Any]:
    # heavy (torch): see the note at the imports
    from geoadapt.evaluation import PolicyActor
    from geoadapt.policies.mlp import PolicyConfig
    from geoadapt.rl.base_policies import seeded_policy, train_base_policy

    policy = seeded_policy(PolicyConfig.of_task(task), seed)
    actor = PolicyActor(policy)
    entry = train_base_policy(goal, seed, steps, task=task, policy=policy, eval_episodes=episodes,
                              # PPO's clock at the update: its metrics carry env steps per second since its start
                              on_update=lambda metrics, env_steps: watch(
                                  actor, env_steps, elapsed=env_steps / metrics["train/env_steps_per_s"]))
    wall = entry.extra["train_wall_s"] - watch.eval_s
    cpu = entry.extra["train_cpu_s"] - watch.eval_cpu_s
    return {**_row(entry.env_steps, wall, cpu, entry.success_rate, entry.mean_return), **watch.row()}


def _row(env_steps: int, wall: float, cpu: float, success: float, mean_return: float) -> dict[str, Any]:
    return {"env_steps": env_steps, "train_wall_s": wall, "train_cpu_s": cpu, "env_steps_per_s": env_steps / wall,
            "env_steps_per_cpu_s": env_steps / cpu, "eval/success_rate": success, "eval/mean_return": mean_return}


def _ratio(a: Any, b: Any) -> float | None:
    return a / b if a is not None and b else None


def run(args: argparse.Namespace) -> dict:
    import torch  # heavy: see the note at the imports

    from geoadapt.rl.base_policies import base_ppo_config

    _require_sb3()
    task = task_of(args)
    goal = task_goal(task, args.goal) if args.goal is not None else task.base_goals[0]
    torch.set_num_threads(1)
    import torch._dynamo  # noqa: F401  (a one-off ~2 s import on first optimiser step: paid before either timing)

    def watch() -> _Watch:
        return _Watch(task, goal, args.eval_every, args.eval_episodes, args.threshold)

    ours = _run_ours(task, goal, args.steps, args.seed, args.episodes, watch())
    sb3 = _run_sb3(task, goal, args.steps, args.seed, args.episodes, watch())
    extra = {}
    if args.sb3_defaults:
        ref = _run_sb3_defaults(task, goal, args.steps, args.seed, args.episodes)
        extra = {"sb3_defaults": ref, "speed_ratio_vs_sb3_defaults": ours["env_steps_per_s"] / ref["env_steps_per_s"],
                 "cpu_speed_ratio_vs_sb3_defaults": ours["env_steps_per_cpu_s"] / ref["env_steps_per_cpu_s"]}
    if args.eval_every is not None:
        extra.update({
            "threshold": args.threshold,
            "env_steps_to_threshold_ratio": _ratio(sb3["env_steps_to_threshold"], ours["env_steps_to_threshold"]),
            "wall_to_threshold_ratio": _ratio(sb3["train_wall_s_to_threshold"], ours["train_wall_s_to_threshold"]),
        })
    return {
        "task": task.name,
        "goal": list(goal),
        "seed": args.seed,
        "budget_env_steps": args.steps,
        "settings": base_ppo_config(task).to_dict(),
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

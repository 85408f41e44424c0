"""``geoadapt bench ppo-scratch``: env steps PPO from scratch needs to reach a success rate on the target.

The baseline the paper compares against ("roughly 200,000 time steps to solve using PPO"): the ``scratch``
class (a fresh Gaussian MLP) trained exactly as the ``ppo`` optimiser trains it (the base policies' PPO
recipe and training-episode cut) on the target goal, evaluated (the trial's deterministic evaluation,
``--eval-episodes`` seeded episodes) every ``--eval-every`` updates; reports, per seed, the env steps at the
first evaluation reaching ``--threshold``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from geoadapt.commands._args import GOAL_METAVAR, goal_arg, positive_int, task_goal, unit_float
from geoadapt.tasks import DEFAULT_TASK, get_task

# The CLI imports every subcommand and bench module to build its parser, so torch (a ~2 s import) and the
# project modules that import it are imported inside the functions that use them, never at module level here.


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--goal", type=goal_arg, default=None, metavar=GOAL_METAVAR,
                   help="a CarGoal goal x,y (default: the target goal)")
    p.add_argument("--seeds", type=positive_int, default=5, help="seeds 0..N-1")
    p.add_argument("--max-env-steps", type=positive_int, default=400_000)
    p.add_argument("--threshold", type=unit_float, default=0.9)
    p.add_argument("--eval-every", type=positive_int, default=8, help="updates between evaluations")
    p.add_argument("--eval-episodes", type=positive_int, default=100)


class _Reached(Exception):
    pass


def run(args: argparse.Namespace) -> dict:
    import torch  # heavy imports: see the note at the imports

    from geoadapt.adapters import build_adapter
    from geoadapt.evaluation import evaluate
    from geoadapt.optim.ppo import PPOSettings, make_train_env, ppo_config
    from geoadapt.rl.ppo import train_ppo

    torch.set_num_threads(1)
    task = get_task(DEFAULT_TASK)  # the bench is CarGoal's (the paper's PPO-from-scratch figure)
    goal = task_goal(task, args.goal) if args.goal is not None else task.target_goal
    settings = PPOSettings()
    config = ppo_config(settings, args.max_env_steps)
    per_seed = []
    for seed in range(args.seeds):
        adapter = build_adapter("scratch", [], seed=seed, task=task)
        env = make_train_env(goal, settings, config.num_envs)
        curve: list[tuple[int, float]] = []
        updates = 0

        def on_update(metrics: dict, steps: int, adapter=adapter, curve=curve) -> None:
            nonlocal updates
            updates += 1
            if updates % args.eval_every:
                return
            rate = evaluate(adapter, goal, episodes=args.eval_episodes)["eval/success_rate"]
            curve.append((steps, rate))
            if rate >= args.threshold:
                raise _Reached

        start = time.perf_counter()
        try:
            train_ppo(adapter, env, config, seed, on_update=on_update)
        except _Reached:
            pass
        finally:
            env.close()
        reached = curve[-1][0] if curve and curve[-1][1] >= args.threshold else None
        per_seed.append({"seed": seed, "env_steps_to_threshold": reached, "wall_s": time.perf_counter() - start,
                         "curve": curve})
    hits = [s["env_steps_to_threshold"] for s in per_seed if s["env_steps_to_threshold"] is not None]
    return {
        "goal": list(goal),
        "threshold": args.threshold,
        "max_env_steps": args.max_env_steps,
        "ppo_config": config.to_dict(),
        "seeds_reached": len(hits),
        "seeds": args.seeds,
        "env_steps_to_threshold_mean": float(np.mean(hits)) if hits else None,
        "env_steps_to_threshold_median": float(np.median(hits)) if hits else None,
        "per_seed": per_seed,
    }

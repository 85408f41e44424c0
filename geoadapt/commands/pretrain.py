"""``geoadapt pretrain``: train one base policy per base goal with PPO and write a base-policy store.

Policies train in parallel worker processes (one torch thread each) where cores allow; progress goes to
stderr, a JSON summary to stdout. The store is written atomically once every policy is trained and
measured (success rate over ``--episodes`` deterministic episodes on its own goal). The task is checked first
(:func:`geoadapt.tasks.check_task`): one that breaks a convention is refused in one line before any training.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import queue as queue_module
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from geoadapt.commands._args import (
    GOAL_METAVAR,
    add_task_argument,
    check_store_out,
    env_of,
    goal_arg,
    non_negative_int,
    positive_int,
    task_goal,
    task_of,
)
from geoadapt.errors import UsageError

# The CLI imports every subcommand and bench module to build its parser, so torch (a ~2 s import) and the
# project modules that import it are imported inside the functions that use them, never at module level here.

_PROGRESS: Any = None  # a worker's progress queue (set by the pool initialiser)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_task_argument(p)
    p.add_argument("--goals", type=goal_arg, nargs="+", default=None, metavar=GOAL_METAVAR,
                   help="base goals, each the task's goal_dim numbers, e.g. --goals 30,0 0,30 (default: the task's "
                   "base goals)")
    p.add_argument("--steps", type=positive_int, default=None, metavar="N",
                   help="PPO env-step budget per policy (default: the task's, CarGoal 200000)")
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="S", help="seed of every policy")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="store directory to write (required: the default would overwrite the package's shipped "
                   "store; give --force to do that)")
    p.add_argument("--force", action="store_true",
                   help="without --out, overwrite the store shipped inside the package")
    p.add_argument("--episodes", type=positive_int, default=200, metavar="N",
                   help="evaluation episodes per policy for the recorded success rate")
    p.add_argument("--workers", type=positive_int, default=None, metavar="N",
                   help="parallel training processes (default: min(goals, cores))")


def _check_budget(task, steps: int | None) -> None:
    """``--steps`` buys at least one PPO rollout of the task's settings (else no update would run)."""
    if steps is None:
        return
    from geoadapt.rl.base_policies import base_ppo_config  # heavy (torch): see the note at the imports

    ppo = base_ppo_config(task)
    if steps < ppo.batch_size:
        raise UsageError(f"--steps {steps}: less than one PPO rollout of task {task.name} ({ppo.batch_size} env "
                         f"steps: {ppo.num_envs} envs x {ppo.num_steps} steps); give at least {ppo.batch_size}")


def _init_worker(progress: Any) -> None:
    global _PROGRESS
    import torch  # heavy: see the note at the imports

    torch.set_num_threads(1)
    _PROGRESS = progress


def _train_one(task_name: str, goal: tuple[float, ...], seed: int, steps: int | None,
               episodes: int, env: dict[str, Any]) -> dict[str, Any]:
    """Worker: train and measure one policy; returns its entry with the weights as NumPy arrays."""
    from geoadapt.rl.base_policies import base_ppo_config, train_base_policy  # heavy (torch): see the imports
    from geoadapt.tasks import get_task

    task = get_task(task_name)
    name = task.goal_name(goal)
    budget = steps if steps is not None else base_ppo_config(task).total_env_steps
    progress = _PROGRESS

    def report(metrics: dict[str, float], env_steps: int) -> None:
        if progress is not None:
            progress.put((name, env_steps, budget, metrics.get("train/success_rate", float("nan"))))

    entry = train_base_policy(goal, seed, budget, task=task, eval_episodes=episodes, on_update=report, env_kwargs=env)
    state = {k: v.numpy().copy() for k, v in entry.policy.state_dict().items()}
    fields = {k: getattr(entry, k) for k in ("name", "goal", "seed", "env", "ppo", "env_steps", "success_rate",
                                             "eval_episodes", "mean_return", "extra")}
    return {**fields, "policy_config": entry.policy.config.to_dict(), "state": state}


class _Progress:
    """One status line per policy on stderr: rewritten in place on a terminal, else printed every 10%."""

    def __init__(self, names: list[str]) -> None:
        self.names = names
        self.state = {n: "waiting" for n in names}
        self.tty = sys.stderr.isatty()
        self.last_decile: dict[str, int] = {}
        self.start = time.perf_counter()

    def update(self, name: str, steps: int, budget: int, success: float) -> None:
        pct = 100.0 * steps / max(budget, 1)
        rate = "-" if success != success else f"{success:.2f}"
        self.state[name] = f"{steps:>7d}/{budget} steps ({pct:3.0f}%) train success {rate}"
        decile = int(pct // 10)
        if self.tty:
            line = " | ".join(f"{n}: {self.state[n].split(' steps')[0]}" for n in self.names)
            print(f"\r{line}  [{time.perf_counter() - self.start:5.1f}s]", end="", file=sys.stderr, flush=True)
        elif self.last_decile.get(name) != decile:
            self.last_decile[name] = decile
            print(f"pretrain {name}: {self.state[name]} [{time.perf_counter() - self.start:.1f}s]",
                  file=sys.stderr, flush=True)

    def done(self, name: str, success: float, wall: float) -> None:
        if self.tty:
            print(file=sys.stderr)
        print(f"pretrain {name}: done, eval success {success:.3f}, trained in {wall:.1f}s", file=sys.stderr,
              flush=True)


def run(args: argparse.Namespace) -> int:
    import torch  # heavy imports: see the note at the imports

    from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig
    from geoadapt.policies.store import StoreEntry, save_store
    from geoadapt.tasks import check_task

    task = check_task(task_of(args))  # a task that breaks a convention is refused before any training
    env = env_of(task, args)
    goals = [task_goal(task, g, "--goals") for g in args.goals] if args.goals else list(task.base_goals)
    names = [task.goal_name(g) for g in goals]
    if len(set(names)) != len(names):
        raise UsageError(f"--goals: duplicate goals {[list(g) for g in goals]}")
    out = args.out if args.out is not None else task.store_path()
    if out is None:
        raise UsageError(f"--out: task {task.name} ships no store; name the directory to write")
    if args.out is None and not args.force:
        raise UsageError(f"--out: name the store directory to write (without it pretrain would overwrite the store "
                         f"shipped inside the package, {out}; --force does that)")
    _check_budget(task, args.steps)
    check_store_out(out)
    workers = args.workers or min(len(goals), os.cpu_count() or 1)
    workers = max(1, min(workers, len(goals)))

    start = time.perf_counter()
    display = _Progress(names)
    results: dict[str, dict[str, Any]] = {}
    if workers == 1:
        ctx_queue: Any = queue_module.SimpleQueue()
        _init_worker(ctx_queue)
        for goal in goals:
            res = _train_one(args.task, goal, args.seed, args.steps, args.episodes, env)
            while not ctx_queue.empty():
                display.update(*ctx_queue.get())
            results[res["name"]] = res
            display.done(res["name"], res["success_rate"], res["extra"]["train_wall_s"])
    else:
        ctx = mp.get_context("spawn")
        progress = ctx.Queue()
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                 initargs=(progress,)) as pool:
            pending = {pool.submit(_train_one, args.task, g, args.seed, args.steps, args.episodes, env)
                       for g in goals}
            while pending:
                finished, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                while True:
                    try:
                        display.update(*progress.get_nowait())
                    except queue_module.Empty:
                        break
                for fut in finished:
                    res = fut.result()
                    results[res["name"]] = res
                    display.done(res["name"], res["success_rate"], res["extra"]["train_wall_s"])

    entries = []
    for name in names:
        res = results[name]
        policy = GaussianMLPPolicy(PolicyConfig.from_dict(res["policy_config"]))
        policy.load_state_dict({k: torch.from_numpy(v) for k, v in res["state"].items()})
        entries.append(StoreEntry(policy=policy.freeze(), **{k: res[k] for k in (
            "name", "goal", "seed", "env", "ppo", "env_steps", "success_rate", "eval_episodes", "mean_return",
            "extra")}))
    save_store(out, entries)
    wall = time.perf_counter() - start
    for e in entries:
        if e.success_rate < 0.95:
            print(f"pretrain {e.name}: warning: success rate {e.success_rate:.3f} is below 0.95", file=sys.stderr)
    summary = {
        "out": str(out),
        "wall_s": round(wall, 2),
        "workers": workers,
        "policies": [{"name": e.name, "goal": list(e.goal), "seed": e.seed, "env_steps": e.env_steps,
                      "eval/success_rate": e.success_rate, "eval/mean_return": e.mean_return,
                      "train_wall_s": e.extra["train_wall_s"]} for e in entries],
    }
    print(json.dumps(summary))
    return 0

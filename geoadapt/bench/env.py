"""``geoadapt bench env [--task T]``: env steps/s of a task's vector env (CarGoal: and physics steps/s, single envs
too), an evaluation's env steps/s with its first shipped base policy (other tasks), and the expert's success rate."""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym
import numpy as np

from geoadapt.commands._args import add_task_argument, positive_int, task_of
from geoadapt.envs import ENV_ID, CarGoalEnv
from geoadapt.tasks import DEFAULT_TASK, get_task


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_task_argument(p)
    p.add_argument("--steps", type=positive_int, default=20000, help="env steps for the single-env timings")
    p.add_argument("--vector-steps", type=positive_int, default=300, help="env steps for each vector timing")
    p.add_argument("--episodes", type=positive_int, default=200, help="expert episodes per goal")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=positive_int, default=2,
                   help="processes an evaluation's episodes are split over (other tasks; default 2, the cores here)")


def _time_single(env: gym.Env, steps: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    actions = rng.uniform([-1, 0, 0], [1, 1, 1], size=(1000, 3)).astype(np.float32)
    env.reset(seed=seed)
    start = time.perf_counter()
    for t in range(steps):
        _, _, terminated, truncated, _ = env.step(actions[t % 1000])
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def _time_vector(task, num_envs: int, steps: int, seed: int) -> float:
    env = task.make_vec(num_envs)
    rng = np.random.default_rng(seed)
    space = env.single_action_space
    actions = rng.uniform(space.low, space.high, size=(50, num_envs, *space.shape)).astype(np.float32)
    env.reset(seed=seed)
    start = time.perf_counter()
    for t in range(steps):
        env.step(actions[t % 50])
    rate = steps * num_envs / (time.perf_counter() - start)
    env.close()
    return rate


def expert_success(goal: tuple[float, ...], episodes: int, seed: int, task=None, **env_kwargs) -> float:
    """The scripted expert's success over one episode of each of ``episodes`` envs (``env_kwargs``: the env's
    parameters, which the expert is not told)."""
    task = task or get_task(DEFAULT_TASK)
    env = task.make_vec(episodes, goal=goal, **env_kwargs)
    obs, _ = env.reset(seed=seed)
    done = np.zeros(episodes, bool)
    success = np.zeros(episodes, bool)
    while not done.all():
        obs, _, terminated, truncated, info = env.step(task.expert(obs, np.asarray(goal)))
        ended = (terminated | truncated) & ~done
        success[ended] = info["is_success"][ended]
        done |= terminated | truncated
    env.close()
    return float(success.mean())


def _evaluate_chunk(task_name: str, goal: tuple[float, ...], episodes: int, seed: int, barrier: Any) -> dict:
    """One worker's share of an evaluation, timed from a barrier all workers pass together (start-up excluded)."""
    import torch

    from geoadapt.evaluation import PolicyActor, evaluate
    from geoadapt.policies.store import load_store

    torch.set_num_threads(1)
    task = get_task(task_name)
    base = load_store(task.store_path())[0]
    evaluate(PolicyActor(base.policy), goal, episodes=2, seed=seed, task=task)  # warm: imports, model, torch
    barrier.wait()
    start = time.perf_counter()
    scores = evaluate(PolicyActor(base.policy), goal, episodes=episodes, seed=seed, task=task)
    return {"wall_s": time.perf_counter() - start, "env_steps": scores["eval/mean_episode_length"] * episodes,
            "successes": scores["eval/success_rate"] * episodes}


def _evaluation_rate(task, goal: tuple[float, ...], episodes: int, seed: int, workers: int) -> dict:
    """An evaluation of the first shipped base policy on ``goal``, its episodes split over ``workers`` processes in
    contiguous chunks (as the sweep's rollout workers split them: chunk ``j`` from ``seed + start``), each stepping
    its chunk's envs together. env steps/s = all scored env steps / the slowest worker's wall time."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    sizes = [episodes // workers + (1 if j < episodes % workers else 0) for j in range(workers)]
    starts = [sum(sizes[:j]) for j in range(workers)]
    barrier = ctx.Manager().Barrier(workers)
    with ctx.Pool(workers) as pool:
        parts = pool.starmap(_evaluate_chunk, [(task.name, tuple(goal), n, seed + s0, barrier)
                                               for n, s0 in zip(sizes, starts, strict=True)])
    wall = max(p["wall_s"] for p in parts)
    steps = sum(p["env_steps"] for p in parts)
    return {"episodes": episodes, "workers": workers, "env_steps": int(round(steps)), "wall_s": round(wall, 3),
            "env_steps_per_s": steps / wall, "success_rate": sum(p["successes"] for p in parts) / episodes}


def _label(goal) -> str:
    return ",".join(f"{v:g}" for v in goal)


def run(args: argparse.Namespace) -> dict:
    task = task_of(args)
    if task.name != DEFAULT_TASK:  # another task: its vector env, its expert and an evaluation with its policies
        result: dict = {"task": task.name}
        for n in (1, 16, 64):
            result[f"vector_{n}"] = {"env_steps_per_s": _time_vector(task, n, args.vector_steps, args.seed)}
        if task.store_path() is not None:  # short successful episodes (reset-heavy), and 150-step failing ones
            own, target = task.base_goals[0], task.target_goal
            for name, goal in (("evaluation_own_goal", own), ("evaluation_target_goal", target)):
                result[name] = {f"workers_{n}": _evaluation_rate(task, goal, args.episodes, 10_000, n)
                                for n in sorted({1, args.workers})}
        result["expert_success_rate"] = {
            _label(g): expert_success(g, args.episodes, args.seed, task) for g in (*task.base_goals, task.target_goal)}
        return result
    frame_skip = CarGoalEnv().frame_skip
    result = {"task": task.name, "frame_skip": frame_skip, "physics_hz": 50}
    single_class = _time_single(CarGoalEnv(), args.steps, args.seed)
    single_make = _time_single(gym.make(ENV_ID), args.steps, args.seed)
    result["single_class"] = {"env_steps_per_s": single_class, "physics_steps_per_s": single_class * frame_skip}
    result["single_make"] = {"env_steps_per_s": single_make, "physics_steps_per_s": single_make * frame_skip}
    for n in (16, 64, 256):
        rate = _time_vector(task, n, args.vector_steps, args.seed)
        result[f"vector_{n}"] = {"env_steps_per_s": rate, "physics_steps_per_s": rate * frame_skip}
    result["expert_success_rate"] = {
        _label(g): expert_success(g, args.episodes, args.seed, task) for g in (*task.base_goals, task.target_goal)
    }
    return result

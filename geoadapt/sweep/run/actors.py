"""Ray actors shared by the trials of a sweep: the frozen base policies and a pool of rollout workers.

* :class:`BasePolicyActor`: one per cluster (a named, detached actor). It loads each base-policy store once
  and keeps it in the object store; trials receive an ``ObjectRef`` and ``ray.get`` the frozen weights, so no
  trial ever reads the store from disk. ``stats()`` counts the loads (the tests prove "once").
* :class:`RolloutWorker`: an evaluator in the trial's task, in its own process. :class:`PoolEvaluator` is the
  ``evaluator`` hook of :func:`geoadapt.trial.run_trial`: it splits an evaluation's episodes into contiguous
  chunks over the pool (chunk ``j`` starting at sub-env ``k`` uses seed ``seed + k``, exactly the start states
  the single vector env gives those sub-envs) and combines the chunks' metrics, weighted by episodes. The workers
  also serve AWR's and PPO's training rollouts: ``PoolEvaluator.rollouts`` is a
  :class:`geoadapt.rollout.RemoteRollouts` whose streams live in the workers' :class:`geoadapt.rollout.StreamServer`
  (``RolloutWorker.stream``).

Sizing on this machine (2 cores): trials take 1 CPU each, ``max_concurrent_trials`` 2, and the pool has one
worker per concurrent trial with 0 logical CPUs: a trial blocks while its evaluation runs, so at most two
processes compute at once.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import ray
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from geoadapt.exiting import freeze_at_exit
from geoadapt.goals import Goal

# The actors' processes import this module to host them and must come up fast (the sweep waits for them): torch,
# the env stack and the store are imported by the methods that need them, in the process that runs them.

NAMESPACE = "geoadapt"
BASE_ACTOR = "geoadapt-base-policies"


def store_key(path: str | None) -> str:
    """A store's identity: its resolved directory and its files' modification times (a rewritten store reloads)."""
    from geoadapt.policies.store import default_store_path  # noqa: PLC0415 (module comment)

    root = Path(path) if path is not None else default_store_path()
    root = root.resolve()
    stamp = max((f.stat().st_mtime_ns for f in root.iterdir()), default=0) if root.is_dir() else 0
    return f"{root}@{stamp}"


@ray.remote(num_cpus=0)
class BasePolicyActor:
    """Loads each base-policy store once per cluster and hands out an object-store reference to it."""

    def __init__(self) -> None:
        freeze_at_exit()
        self._refs: dict[str, ray.ObjectRef] = {}
        self._loads: dict[str, int] = {}  # store key -> times loaded from disk
        self._policy_loads = 0

    def get(self, path: str | None) -> list[ray.ObjectRef]:
        """``[ref]`` to the list of frozen :class:`~geoadapt.policies.store.BasePolicy` of the store at ``path``
        (``None``: the shipped store). Wrapped in a list so that Ray hands back the reference, not the value."""
        key = store_key(path)
        if key not in self._refs:
            from geoadapt.policies.store import load_store  # noqa: PLC0415 (module comment)

            bases = load_store(path)
            self._loads[key] = self._loads.get(key, 0) + 1
            self._policy_loads += len(bases)
            self._refs[key] = ray.put(bases)
        return [self._refs[key]]

    def stats(self) -> dict[str, Any]:
        return {"loads": dict(self._loads), "policy_loads": self._policy_loads, "stores": len(self._refs)}


def base_policy_actor() -> ray.actor.ActorHandle:
    """The cluster's base-policy actor, created on first use."""
    return BasePolicyActor.options(name=BASE_ACTOR, namespace=NAMESPACE, lifetime="detached",
                                   get_if_exists=True).remote()


_BASES_CACHE: dict[str, list[Any]] = {}  # store key (store_key) -> its frozen bases


def frozen_bases(path: str | None) -> list[Any]:
    """The store's base policies from the actor (cached per worker process: reused actors fetch them once; a store
    rewritten since is fetched again, as the actor reloads it)."""
    key = store_key(path)
    if key not in _BASES_CACHE:
        actor = ray.get_actor(BASE_ACTOR, namespace=NAMESPACE)
        (ref,) = ray.get(actor.get.remote(path))
        _BASES_CACHE[key] = ray.get(ref)
    return _BASES_CACHE[key]


@ray.remote(num_cpus=0)
class RolloutWorker:
    """Evaluates an adapter (any actor of :mod:`geoadapt.evaluation`) in its task's vector env."""

    def __init__(self) -> None:
        freeze_at_exit()
        self._streams: Any = None  # the env stack, loaded by the first rollout (a sweep of no-op trials needs none)

    def _env_stack(self) -> Any:
        if self._streams is None:
            import torch  # noqa: PLC0415 (module comment)

            torch.set_num_threads(1)
            from geoadapt.rollout import StreamServer  # noqa: PLC0415 (module comment)

            self._streams = StreamServer()
        return self._streams

    def stream(self, op: str, *args: Any) -> Any:
        """Serve a training rollout stream (:class:`geoadapt.rollout.StreamServer`: open, collect, close)."""
        return getattr(self._env_stack(), op)(*args)

    def evaluate(self, actor: Any, goal: Goal, episodes: int, seed: int,
                 kwargs: dict[str, Any]) -> dict[str, Any]:
        self._env_stack()
        from geoadapt.evaluation import evaluate  # noqa: PLC0415 (module comment)

        return evaluate(actor, goal, episodes=episodes, seed=seed, **kwargs)

    def ping(self) -> bool:
        return True


def rollout_names(sweep: str, n: int) -> tuple[str, ...]:
    return tuple(f"geoadapt-rollout-{sweep}-{i}" for i in range(n))


def rollout_placement(n: int, cpus: float = 0.0) -> list[Any]:
    """Scheduling strategies of ``n`` rollout workers: worker ``i`` pinned to the ``i``-th alive node that has CPUs
    (at least ``cpus``), round robin, so that evaluations spread over a cluster's nodes. Left to Ray, actors that
    need no CPU land on a random node, and both "SPREAD" and soft node affinity were seen to put both workers of a
    two-node cluster on one node."""
    nodes = sorted(node["NodeID"] for node in ray.nodes()
                   if node["Alive"] and 0 < node["Resources"].get("CPU", 0) and cpus <= node["Resources"]["CPU"])
    if not nodes:
        return ["DEFAULT"] * n
    return [NodeAffinitySchedulingStrategy(nodes[i % len(nodes)], soft=False) for i in range(n)]


def rollout_pool(names: Sequence[str], cpus: float = 0.0) -> list[ray.actor.ActorHandle]:
    """Create (or find) the sweep's rollout workers, placed by :func:`rollout_placement` (spread over the cluster's
    nodes); the caller keeps the handles for the sweep's duration (an unreferenced actor is ended) and may
    ``ping`` them to wait until they are up."""
    where = rollout_placement(len(names), cpus)
    return [RolloutWorker.options(name=n, namespace=NAMESPACE, get_if_exists=True, num_cpus=cpus,
                                  scheduling_strategy=s).remote() for n, s in zip(names, where, strict=True)]


def combine(parts: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Merge the metrics of evaluation chunks as one evaluation of all their episodes would give them."""
    eps = [int(p["eval/episodes"]) for p in parts]
    total = sum(eps)
    out: dict[str, Any] = {}
    for key, value in parts[0].items():
        if key in ("eval/episodes", "eval/switch_rate", "trajectory"):
            continue
        if isinstance(value, int | float):
            out[key] = float(sum(e * float(p[key]) for e, p in zip(eps, parts, strict=True)) / total)
    # switch rate = switches / (steps - episodes) over all cars (geoadapt.evaluation.evaluate)
    steps = [float(p["eval/mean_episode_length"]) * e for p, e in zip(parts, eps, strict=True)]
    switches = sum(float(p["eval/switch_rate"]) * max(s - e, 1) for p, s, e in zip(parts, steps, eps, strict=True))
    out["eval/switch_rate"] = float(switches / max(sum(steps) - total, 1))
    out["eval/episodes"] = total
    if "trajectory" in parts[0]:
        out["trajectory"] = parts[0]["trajectory"]
    return out


class PoolEvaluator:
    """``evaluator`` hook of ``run_trial``: the evaluation split over the rollout workers (module docstring).

    A worker that is gone (its node died, its process was killed) is not waited for: the chunks it would have run
    are evaluated in the trial's own process, with the same seeds, so the numbers are those the pool would give;
    and a trial that starts while a worker is gone takes its training rollouts from a local env (``rollouts`` is
    None). A worker that dies in the middle of a training rollout fails that trial, which is retried."""

    def __init__(self, names: Sequence[str]) -> None:
        self.names = tuple(names)
        self._workers: list[ray.actor.ActorHandle | None] | None = None

    def __getstate__(self) -> dict:
        return {"names": self.names, "_workers": None}

    def workers(self) -> list[ray.actor.ActorHandle | None]:
        """The pool's handles, looked up and pinged once per trial: None for a worker that is gone."""
        if self._workers is None:
            self._workers = [_alive_worker(n) for n in self.names]
        return self._workers

    @property
    def rollouts(self) -> Any:
        """The pool as the source of AWR's and PPO's training rollouts (``run_trial`` hands it to the optimiser);
        None (a local env) while a worker is gone."""
        from geoadapt.rollout import RemoteRollouts  # the env stack: see the imports' comment

        if any(w is None for w in self.workers()):
            return None
        return RemoteRollouts(self._stream_call, len(self.names))

    def _stream_call(self, worker: int, op: str, *args: Any) -> Any:
        return ray.get(self.workers()[worker].stream.remote(op, *args))

    def __call__(self, actor: Any, goal: Goal, episodes: int = 100, seed: int = 10_000,
                 record_trajectory: bool = False, **env_kwargs: Any) -> dict[str, Any]:
        from geoadapt.evaluation import evaluate  # noqa: PLC0415 (module comment)

        workers = self.workers()
        n = max(1, min(len(workers), episodes))
        sizes = [episodes // n + (1 if j < episodes % n else 0) for j in range(n)]
        actor_ref = None
        chunks, start = [], 0
        for j, size in enumerate(sizes):
            kwargs = {**env_kwargs, "record_trajectory": record_trajectory and j == 0}
            future = None
            if workers[j] is not None:
                actor_ref = actor_ref if actor_ref is not None else ray.put(actor)
                future = workers[j].evaluate.remote(actor_ref, goal, size, seed + start, kwargs)
            chunks.append((j, future, size, seed + start, kwargs))
            start += size
        parts = []
        for j, future, size, chunk_seed, kwargs in chunks:
            if future is not None:
                try:
                    parts.append(ray.get(future))
                    continue
                except (ray.exceptions.RayActorError, ray.exceptions.ActorUnavailableError):
                    workers[j] = None  # gone: this chunk and the later ones of this trial run here
            parts.append(evaluate(actor, goal, episodes=size, seed=chunk_seed, **kwargs))
        return combine(parts)


def _alive_worker(name: str, timeout_s: float = 30.0) -> ray.actor.ActorHandle | None:
    try:
        handle = ray.get_actor(name, namespace=NAMESPACE)
        ray.get(handle.ping.remote(), timeout=timeout_s)
    except (ValueError, ray.exceptions.RayActorError, ray.exceptions.ActorUnavailableError,
            ray.exceptions.GetTimeoutError):
        return None
    return handle

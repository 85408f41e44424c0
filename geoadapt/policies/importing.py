"""Importing base policies trained by other tools: a spec -> an ordinary base-policy store, each policy measured.

The spec (YAML) names the task and one entry per policy::

    task: cargoal            # a registered task or module:Class
    episodes: 100            # evaluation episodes per policy at import (default 100)
    env: {friction: 0.8}     # the task's parameters for that evaluation (default: none)
    policies:
      - name: goal_30_0      # the store's name of the policy (a plain file name)
        goal: [30, 0]        # its own goal, the task's goal_dim numbers
        sb3: ppo_30_0.zip    # exactly one source (geoadapt.policies.sources.SOURCES), and that source's options
        obs_norm: norm_30_0.npz

File paths are relative to the spec file. Every entry is validated before any file is read, every file is read and
converted before any evaluation, and each policy is then evaluated on its own goal (deterministic episodes from seed
10000, as ``pretrain`` measures), so the manifest's success rate is measured, not copied. The store is written by
:func:`~geoadapt.policies.store.save_store` only once all of that succeeded: temporary sibling, then rename.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pydantic
import torch
import yaml

from geoadapt.evaluation import PolicyActor, evaluate
from geoadapt.policies.sources import SOURCES, ReadContext, SourceError, get_source, one_line
from geoadapt.policies.store import StoreEntry, save_store

DEFAULT_EPISODES = 100
EVAL_SEED = 10_000  # as pretrain's measurement (geoadapt.rl.base_policies.EVAL_SEED)
_ENTRY_KEYS = ("name", "goal")


class ImportSpecError(SourceError):
    """A malformed import spec: the message names the spec file and the field."""


class ImportSpec(pydantic.BaseModel, extra="forbid", frozen=True):
    """The spec's top level (module docstring); ``policies`` are checked entry by entry by :func:`read_spec`."""

    task: str
    episodes: int = pydantic.Field(DEFAULT_EPISODES, ge=1, le=10_000)
    env: dict[str, Any] = pydantic.Field(default_factory=dict)
    policies: list[dict[str, Any]] = pydantic.Field(min_length=1)


@dataclass(frozen=True)
class SpecEntry:
    """One validated policy entry: its name and goal, its source key, file and options."""

    name: str
    goal: tuple[float, ...]
    source: str
    file: str
    options: Any


@dataclass
class ImportPlan:
    """A validated spec: its task, evaluation env and episodes, entries, and where its paths start."""

    spec_path: Path
    task: Any
    env: dict[str, Any]
    episodes: int
    entries: list[SpecEntry] = field(default_factory=list)


def _one_line(exc: pydantic.ValidationError, label: str) -> str:
    err = exc.errors()[0]
    loc = ".".join(str(p) for p in err["loc"])
    msg = str(err["msg"]).removeprefix("Value error, ")
    return f"{label}.{loc}: {msg}" if loc else f"{label}: {msg}"


def _entry(raw: Any, i: int, task: Any, where: str) -> SpecEntry:
    label = f"{where}: policies[{i}]"
    if not isinstance(raw, dict):
        raise ImportSpecError(f"{label} must be a mapping")
    for key in _ENTRY_KEYS:
        if key not in raw:
            raise ImportSpecError(f"{label} lacks '{key}'")
    name = raw["name"]
    if not isinstance(name, str) or not name or Path(name).name != name or name.startswith("."):
        raise ImportSpecError(f"{label}.name must be a plain file name, got {name!r}")
    goal = raw["goal"]
    if not isinstance(goal, list) or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in goal):
        raise ImportSpecError(f"{label}.goal must be a list of numbers, got {goal!r}")
    try:
        goal = task.check_goal([float(v) for v in goal])
    except ValueError as exc:
        raise ImportSpecError(f"{label}.goal: {exc}") from None
    sources = [k for k in raw if k in SOURCES]
    if len(sources) != 1:
        given = f"{', '.join(sources)}" if sources else "none"
        raise ImportSpecError(f"{label}: give exactly one source of {', '.join(SOURCES)} (given: {given})")
    key = sources[0]
    if not isinstance(raw[key], str) or not raw[key]:
        raise ImportSpecError(f"{label}.{key} must be a file path")
    source = get_source(key)
    rest = {k: v for k, v in raw.items() if k not in (*_ENTRY_KEYS, key)}
    try:
        options = source.options.model_validate(rest)
    except pydantic.ValidationError as exc:
        raise ImportSpecError(_one_line(exc, label)) from None
    return SpecEntry(name=name, goal=tuple(goal), source=key, file=raw[key], options=options)


def read_spec(spec_path: str | Path) -> ImportPlan:
    """The validated spec at ``spec_path``; :class:`ImportSpecError` naming the field otherwise."""
    from geoadapt.tasks import TaskError, get_task  # the tasks import their envs

    spec_path = Path(spec_path)
    where = str(spec_path)
    try:
        raw = yaml.safe_load(spec_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ImportSpecError(f"{where}: spec file does not exist") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ImportSpecError(f"{where}: not a readable YAML spec ({str(exc).splitlines()[0]})") from None
    if not isinstance(raw, dict):
        raise ImportSpecError(f"{where}: the spec must be a mapping with task and policies")
    try:
        spec = ImportSpec.model_validate(raw)
    except pydantic.ValidationError as exc:
        raise ImportSpecError(_one_line(exc, where)) from None
    try:
        task = get_task(spec.task)
    except TaskError as exc:
        raise ImportSpecError(f"{where}: task: {exc}") from None
    try:
        env = task.env_kwargs(spec.env, label="env")
    except ValueError as exc:
        raise ImportSpecError(f"{where}: {exc}") from None
    plan = ImportPlan(spec_path=spec_path, task=task, env=env, episodes=spec.episodes)
    plan.entries = [_entry(e, i, task, where) for i, e in enumerate(spec.policies)]
    names = [e.name for e in plan.entries]
    for i, name in enumerate(names):
        if name in names[:i]:
            raise ImportSpecError(f"{where}: policies[{i}].name {name!r} is duplicated")
    return plan


def _env_record(task: Any, goal: tuple[float, ...], env: dict[str, Any], episodes: int) -> dict[str, Any]:
    """What the manifest's ``env`` records: the evaluation env's configuration (the training env is the other
    tool's, unknown here)."""
    venv = task.make_vec(1, goal=goal, **env)
    try:
        return {**task.env_config(venv, episodes), "purpose": "evaluation at import"}
    finally:
        venv.close()


def _evaluate(imported: Any, entry: SpecEntry, plan: ImportPlan) -> dict[str, Any]:
    """The policy's deterministic episodes on its own goal; a policy that fails or gives non-finite results there
    (a module's own code raising on the evaluation's batch) is one ``SourceError`` naming its file."""
    try:
        scores = evaluate(PolicyActor(imported.policy), entry.goal, episodes=plan.episodes, seed=EVAL_SEED,
                          task=plan.task, **plan.env)
    except (RuntimeError, ValueError, TypeError, torch.jit.Error) as exc:
        raise SourceError(f"{entry.source} {entry.file}: failed in its evaluation ({one_line(exc)})") from None
    if not math.isfinite(scores["eval/mean_return"]):
        raise SourceError(f"{entry.source} {entry.file}: its evaluation gave a non-finite return")
    return scores


def import_store(spec_path: str | Path, out: str | Path, *, unpickle: bool = False,
                 on_policy: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Import the policies ``spec_path`` names into a store at ``out`` (module docstring); returns a summary with
    each policy's measured success rate and its import time (read, convert and evaluate), in seconds.
    ``unpickle``: the user's consent to readers that can only read a pickle (see each source's module).
    ``on_policy``: called with each policy's row as soon as it is measured (progress)."""
    start = time.perf_counter()
    plan = read_spec(spec_path)
    context = ReadContext(task=plan.task, spec_dir=plan.spec_path.resolve().parent, unpickle=unpickle)
    read = []
    for entry in plan.entries:
        t0 = time.perf_counter()
        path = context.path(entry.file, entry.source)
        imported = get_source(entry.source).read(path, entry.options, context)
        read.append((entry, imported, time.perf_counter() - t0))
    torch.set_num_threads(1)
    entries, rows = [], []
    for entry, imported, read_s in read:
        t0 = time.perf_counter()
        scores = _evaluate(imported, entry, plan)
        seconds = read_s + time.perf_counter() - t0
        entries.append(StoreEntry(
            name=entry.name, goal=entry.goal, seed=imported.seed, policy=imported.policy,
            env=_env_record(plan.task, entry.goal, plan.env, plan.episodes), ppo={}, env_steps=imported.env_steps,
            success_rate=scores["eval/success_rate"], eval_episodes=plan.episodes,
            mean_return=scores["eval/mean_return"], source=imported.record,
            extra={"eval_seed": EVAL_SEED, "import_wall_s": round(seconds, 3)}))
        rows.append({"name": entry.name, "goal": list(entry.goal), "source": entry.source, "file": entry.file,
                     "eval/success_rate": scores["eval/success_rate"], "eval/mean_return": scores["eval/mean_return"],
                     "import_s": round(seconds, 3)})
        if on_policy is not None:
            on_policy(rows[-1])
    save_store(out, entries)
    return {"out": str(out), "task": plan.task.name, "episodes": plan.episodes,
            "wall_s": round(time.perf_counter() - start, 3), "policies": rows}

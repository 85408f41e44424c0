"""A content-addressed artifact cache shared by every trial and every later sweep.

An entry is keyed by the SHA-256 of its *recipe* (a JSON-able dict of everything that made it: kind, inputs,
the code that builds it and its format version). It is built once under a per-key file lock (so concurrent
trials on one node do not build it twice), written atomically (a temporary file renamed into place, then a
sidecar ``.json`` naming the recipe and the SHA-256 of the bytes), and verified on every read: an entry whose
bytes do not match its recorded hash, or whose sidecar is missing or unreadable, is rebuilt, never used.

The cache lives in ``$GEOADAPT_CACHE_DIR`` or ``~/.cache/geoadapt``; on a multi-node cluster point the
variable at a shared filesystem to share entries across nodes (each node otherwise keeps its own).
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
from collections.abc import Callable, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from geoadapt.demos import FORMAT_VERSION, generate_demos, load_demos, save_demos
from geoadapt.files import atomic_build, atomic_write
from geoadapt.tasks import DEFAULT_TASK, get_task

CACHE_ENV = "GEOADAPT_CACHE_DIR"


def default_cache_dir() -> Path:
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "geoadapt")


def recipe_key(recipe: Mapping[str, Any]) -> str:
    """SHA-256 of the canonical JSON of ``recipe``."""
    text = json.dumps(recipe, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@dataclass
class CacheStats:
    """What one cache object did (hits, builds, and entries found corrupt and rebuilt)."""

    hits: int = 0
    builds: int = 0
    rebuilt_corrupt: int = 0
    events: list[str] = field(default_factory=list)


class ArtifactCache:
    """Content-addressed files under ``root/<kind>/<key><suffix>`` with a verified sidecar."""

    def __init__(self, root: str | os.PathLike | None = None) -> None:
        self.root = Path(root) if root is not None else default_cache_dir()
        self.stats = CacheStats()

    def path_for(self, recipe: Mapping[str, Any], suffix: str) -> Path:
        return self.root / str(recipe["kind"]) / f"{recipe_key(recipe)}{suffix}"

    @contextmanager
    def _lock(self, path: Path):
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path.with_name(path.name + ".lock"), "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)

    def _verified(self, path: Path, recipe: Mapping[str, Any]) -> bool:
        sidecar = path.with_name(path.name + ".json")
        if not path.is_file() and not sidecar.is_file():
            return False
        try:
            meta = json.loads(sidecar.read_text())
            ok = meta["recipe"] == json.loads(json.dumps(recipe, default=str)) and meta["sha256"] == file_sha256(path)
        except (OSError, ValueError, KeyError, TypeError):
            ok = False
        if not ok:
            self.stats.rebuilt_corrupt += 1
            self.stats.events.append(f"corrupt:{path.name}")
        return ok

    def get_or_build(self, recipe: Mapping[str, Any], build: Callable[[Path], None], suffix: str = "") -> Path:
        """The verified entry for ``recipe``; ``build(tmp_path)`` writes it when it is missing or corrupt."""
        path = self.path_for(recipe, suffix)
        with self._lock(path):
            if self._verified(path, recipe):
                self.stats.hits += 1
                self.stats.events.append(f"hit:{path.name}")
                return path
            digest: list[str] = []

            def build_and_hash(tmp: Path) -> None:
                build(tmp)
                digest.append(file_sha256(tmp))

            atomic_build(path, build_and_hash, suffix=suffix)
            atomic_write(path.with_name(path.name + ".json"),
                         json.dumps({"recipe": recipe, "sha256": digest[0]}, sort_keys=True, default=str))
            self.stats.builds += 1
            self.stats.events.append(f"build:{path.name}")
            return path


# -- demo sets --------------------------------------------------------------------------------------------
def demo_recipe(goal: Sequence[float], timesteps: int | None, seed: int, env_kwargs: Mapping[str, Any] | None = None,
                noise: float = 0.0, task: str = DEFAULT_TASK, episodes: int | None = None) -> dict[str, Any]:
    """``noise`` (the demonstrator's DART noise) enters the recipe only when > 0, and ``task`` only when it is not
    the default: CarGoal's noise-free demo sets keep their keys. ``expert`` is the task's expert version (bumped
    when the expert or the env changes behaviour, so that old demo sets are not reused)."""
    size = {"timesteps": int(timesteps)} if episodes is None else {"episodes": int(episodes)}
    recipe = {"kind": "demos", "goal": [float(v) for v in goal], **size,
              "seed": int(seed), "expert": get_task(task, require=False).expert_id(dict(env_kwargs or {})),
              "env": dict(sorted((env_kwargs or {}).items())), "format": FORMAT_VERSION}
    if noise:
        recipe["noise"] = float(noise)
    if task != DEFAULT_TASK:
        recipe["task"] = task
    return recipe


def cached_demos(goal: Sequence[float], timesteps: int | None = None, seed: int = 0, cache: ArtifactCache | None = None,
                 noise: float = 0.0, task: str = DEFAULT_TASK, episodes: int | None = None, **env_kwargs: Any):
    """Expert demos of ``task`` for (goal, size in timesteps or in episodes, seed, noise), built once and shared
    through the cache."""
    cache = cache or ArtifactCache()

    def build(tmp: Path) -> None:
        save_demos(generate_demos(goal, timesteps, seed, noise=noise, task=task, episodes=episodes, **env_kwargs),
                   tmp)

    recipe = demo_recipe(goal, timesteps, seed, env_kwargs, noise=noise, task=task, episodes=episodes)
    path = cache.get_or_build(recipe, build, suffix=".npz")
    return load_demos(path)

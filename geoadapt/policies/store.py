"""The base-policy store: frozen Gaussian MLP policies, one per base goal, with a validated manifest.

A store is a directory::

    manifest.json        format name and version, and one entry per policy (in order)
    goal_30_0.pt         weights: ``torch.save(policy.state_dict())``, loaded with ``weights_only=True``
    ...

An entry's ``policy`` record names its kind (:mod:`geoadapt.policies.kinds`; none: a Gaussian MLP's state dict as
above), which says how its weights file is written and read. A policy brought from another tool
(``geoadapt store import``, :mod:`geoadapt.policies.importing`) is an entry like any other, with a ``source``
record besides (what was read, from which file, and its sha256).

Each manifest entry records ``name``, ``goal``, ``seed``, ``env`` (the training env's configuration),
``policy`` (:class:`~geoadapt.policies.mlp.PolicyConfig`), ``ppo`` (the PPO settings), ``env_steps``,
``success_rate`` (measured over ``eval_episodes`` deterministic episodes on its own goal), ``mean_return``,
``code_version`` (git commit, else package version), ``weights`` (file name) and ``sha256``.

:func:`load_store` validates everything and raises :class:`StoreError` naming the file and the problem for a
missing, corrupt or mismatched manifest or weights file; the policies it returns are frozen (eval mode,
``requires_grad_(False)``) and each store is loaded once per process.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from geoadapt.cache import file_sha256
from geoadapt.errors import UsageError
from geoadapt.files import temporary_path
from geoadapt.policies.kinds import DEFAULT_KIND, kind_of, policy_class
from geoadapt.policies.mlp import GaussianMLPPolicy
from geoadapt.version import code_version

FORMAT = "geoadapt-base-policies"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"

_ENTRY_TYPES: dict[str, type | tuple[type, ...]] = {
    "name": str,
    "goal": list,
    "seed": int,
    "env": dict,
    "policy": dict,
    "ppo": dict,
    "env_steps": int,
    "success_rate": (int, float),
    "eval_episodes": int,
    "mean_return": (int, float),
    "code_version": str,
    "weights": str,
    "sha256": str,
}


class StoreError(UsageError):
    """A base-policy store is missing, corrupt or mismatched; the message names the file and the problem."""


@dataclass(frozen=True)
class BasePolicy:
    """A loaded, frozen base policy and its manifest entry."""

    name: str
    goal: tuple[float, ...]
    policy: GaussianMLPPolicy  # or another kind's module with the same interface (geoadapt.policies.kinds)
    manifest: dict[str, Any]


@dataclass
class StoreEntry:
    """A trained policy and the facts :func:`save_store` writes into its manifest entry."""

    name: str
    goal: tuple[float, ...]  # two numbers (CarGoal) or three (Sawyer reach)
    seed: int
    policy: GaussianMLPPolicy
    env: dict[str, Any]
    ppo: dict[str, Any]
    env_steps: int
    success_rate: float
    eval_episodes: int
    mean_return: float
    extra: dict[str, Any] = field(default_factory=dict)  # e.g. train_wall_s; written as is
    source: dict[str, Any] | None = None  # an imported policy's: what was read, from which file (its sha256)


def default_store_path() -> Path:
    """The store shipped inside the package: ``geoadapt/data/base_policies``."""
    return Path(__file__).resolve().parent.parent / "data" / "base_policies"


# -- saving -------------------------------------------------------------------------------------------------
def save_store(path: str | Path, entries: Sequence[StoreEntry]) -> Path:
    """Write a store of ``entries`` (in order) to directory ``path`` atomically.

    The whole store is written to a temporary sibling directory first, then swapped in by renames, so a
    reader never sees a half-written store. An existing ``path`` must be a store (hold a manifest) or be
    empty; it is replaced.
    """
    path = Path(path)
    if not entries:
        raise StoreError(f"{path}: no policies to save")
    names = [e.name for e in entries]
    if len(set(names)) != len(names):
        raise StoreError(f"{path}: duplicate policy names {names}")
    if path.exists():
        if not path.is_dir():
            raise StoreError(f"{path}: exists and is not a directory")
        if any(path.iterdir()) and not (path / MANIFEST).is_file():
            raise StoreError(f"{path}: directory is not empty and holds no {MANIFEST}; refusing to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    version = code_version().label
    tmp = temporary_path(path)
    tmp.mkdir()  # mode 0o777 less the umask, as for any directory
    try:
        records = []
        for e in entries:
            weights = f"{e.name}.pt"
            if Path(weights).name != weights or weights.startswith("."):
                raise StoreError(f"{path}: policy name {e.name!r} is not a plain file name")
            e.policy.save_weights(tmp / weights)
            kind = getattr(e.policy, "kind", DEFAULT_KIND)
            records.append({
                "name": e.name,
                "goal": [float(v) for v in e.goal],
                "seed": int(e.seed),
                "env": e.env,
                "policy": e.policy.config.to_dict() if kind == DEFAULT_KIND else {"kind": kind,
                                                                                   **e.policy.config.to_dict()},
                "ppo": e.ppo,
                "env_steps": int(e.env_steps),
                "success_rate": float(e.success_rate),
                "eval_episodes": int(e.eval_episodes),
                "mean_return": float(e.mean_return),
                "code_version": version,
                "weights": weights,
                "sha256": file_sha256(tmp / weights),
                **e.extra,
                **({"source": e.source} if e.source is not None else {}),
            })
        manifest = {"format": FORMAT, "format_version": FORMAT_VERSION, "policies": records}
        with open(tmp / MANIFEST, "w") as f:  # inside the temporary directory: the rename below is the atomic step
            json.dump(manifest, f, indent=2)
            f.write("\n")
        old = None
        if path.exists():
            old = temporary_path(path, ".old")
            os.replace(path, old)
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _CACHE.clear()
    return path


# -- loading ------------------------------------------------------------------------------------------------
_CACHE: dict[tuple[str, str], tuple[tuple[Any, ...], list[BasePolicy]]] = {}
_LOCK = threading.Lock()


def read_manifest(path: str | Path) -> dict[str, Any]:
    """Read and validate ``path/manifest.json`` (structure and types, not the weights)."""
    path = Path(path)
    manifest_path = path / MANIFEST
    if not path.is_dir():
        raise StoreError(f"{path}: base-policy store directory does not exist")
    if not manifest_path.is_file():
        raise StoreError(f"{manifest_path}: manifest is missing")
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StoreError(f"{manifest_path}: corrupt manifest ({exc})") from None
    _validate_manifest(manifest, manifest_path)
    return manifest


def _validate_manifest(manifest: Any, where: Path) -> None:
    if not isinstance(manifest, dict):
        raise StoreError(f"{where}: manifest must be a JSON object")
    if manifest.get("format") != FORMAT:
        raise StoreError(f"{where}: not a base-policy manifest (format {manifest.get('format')!r}, "
                         f"expected {FORMAT!r})")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise StoreError(f"{where}: unsupported format_version {manifest.get('format_version')!r} "
                         f"(this version reads {FORMAT_VERSION})")
    policies = manifest.get("policies")
    if not isinstance(policies, list) or not policies:
        raise StoreError(f"{where}: 'policies' must be a non-empty list")
    seen: set[str] = set()
    for i, entry in enumerate(policies):
        label = f"{where}: policies[{i}]"
        if not isinstance(entry, dict):
            raise StoreError(f"{label} must be an object")
        for key, types in _ENTRY_TYPES.items():
            if key not in entry:
                raise StoreError(f"{label} lacks '{key}'")
            value = entry[key]
            if isinstance(value, bool) or not isinstance(value, types):
                raise StoreError(f"{label}.{key} has the wrong type ({type(value).__name__})")
        goal = entry["goal"]
        if len(goal) not in (2, 3) or not all(isinstance(v, int | float) and math.isfinite(v) for v in goal):
            raise StoreError(f"{label}.goal must be two or three finite numbers, got {goal!r}")
        if entry["name"] in seen:
            raise StoreError(f"{label}.name {entry['name']!r} is duplicated")
        seen.add(entry["name"])
        weights = entry["weights"]
        if Path(weights).name != weights or weights in ("", ".", ".."):
            raise StoreError(f"{label}.weights must be a file name inside the store, got {weights!r}")
        if len(entry["sha256"]) != 64 or any(c not in "0123456789abcdef" for c in entry["sha256"]):
            raise StoreError(f"{label}.sha256 is not a sha256 hex digest")
        if "source" in entry and not isinstance(entry["source"], dict):
            raise StoreError(f"{label}.source has the wrong type ({type(entry['source']).__name__})")
        try:
            policy_class(kind_of(entry["policy"])).check_config(entry["policy"])
        except (KeyError, TypeError, ValueError) as exc:
            raise StoreError(f"{label}.policy is not a policy config ({exc})") from None


def _load_policy(path: Path, entry: dict[str, Any]) -> BasePolicy:
    weights_path = path / entry["weights"]
    if not weights_path.is_file():
        raise StoreError(f"{weights_path}: weights file is missing")
    if file_sha256(weights_path) != entry["sha256"]:
        raise StoreError(f"{weights_path}: sha256 does not match the manifest (corrupt or replaced file)")
    try:
        policy = policy_class(kind_of(entry["policy"])).load_weights(weights_path, entry["policy"])
    except ValueError as exc:
        raise StoreError(f"{weights_path}: {exc}") from None
    policy.freeze()
    goal = tuple(float(v) for v in entry["goal"])
    return BasePolicy(name=entry["name"], goal=goal, policy=policy, manifest=dict(entry))


def _fingerprint(path: Path, manifest: dict[str, Any]) -> tuple[Any, ...]:
    stats = []
    for entry in manifest["policies"]:
        try:
            st = (path / entry["weights"]).stat()
            stats.append((entry["weights"], st.st_size, st.st_mtime_ns))
        except OSError:
            stats.append((entry["weights"], None, None))
    return tuple(stats)


def load_store(path: str | Path | None = None) -> list[BasePolicy]:
    """Load and validate a store (default: the shipped one); policies are frozen, in manifest order.

    Each store is loaded once per process: later calls return the same frozen modules while the manifest
    and weight files are unchanged.
    """
    path = Path(path) if path is not None else default_store_path()
    manifest = read_manifest(path)
    manifest_sha = hashlib.sha256((path / MANIFEST).read_bytes()).hexdigest()
    key = (str(path.resolve()), manifest_sha)
    fingerprint = _fingerprint(path, manifest)
    with _LOCK:
        cached = _CACHE.get(key)
        if cached is not None and cached[0] == fingerprint:
            return list(cached[1])
        policies = [_load_policy(path, entry) for entry in manifest["policies"]]
        _CACHE[key] = (fingerprint, policies)
        return list(policies)

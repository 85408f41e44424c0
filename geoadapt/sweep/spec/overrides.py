"""``--set KEY=VALUE``: one value of a spec changed on the command line, as Hydra's ``key=value`` and rl-zoo's
``--hyperparams`` change one value of a config without copying its file.

``KEY`` is a dotted path into the spec's YAML mapping (``fixed.eval_episodes``, ``name``, ``search.num_samples``,
``targets.0``: a number indexes a list); a part that itself holds a dot is matched where the spec has it (a
space's ``optim.lr``), or quoted (``space."optim.lr".grid``). Missing mappings on the way are made. ``VALUE``
parses as YAML (``20``, ``[a, b]``, ``true``, ``{grid: [1, 2]}``; text stays text). The overrides are applied, in
order, to the mapping the file holds, before anything reads it: the spec's one validator then checks the result,
and an error at or under an overridden key names the ``--set`` (:func:`override_at`) instead of the file's line.

A spec run with overrides is recorded as the text of the mapping they made (:func:`effective_text`): what
``sweep resume``, ``sweep best`` and the parent run's ``spec.yaml`` read is what ran. Nothing here imports Ray,
MLflow or torch.
"""

from __future__ import annotations

import re
import shlex
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from geoadapt.sweep.spec.model import SpecError

#: Bound on a value's YAML nodes with every alias expanded (a spec's whole document has its own bound).
MAX_VALUE_NODES = 10_000
_PART = re.compile(r'"([^"]+)"|([^."]+)')


@dataclass(frozen=True)
class Override:
    """One ``--set``: its text as given, the key as path parts, and the parsed value."""

    text: str
    parts: tuple[str, ...]
    value: Any

    def fail(self, reason: str) -> SpecError:
        return SpecError(f"--set {self.text}: {reason}")


def _key_parts(text: str, key: str) -> tuple[str, ...]:
    parts, pos = [], 0
    while pos < len(key):
        m = _PART.match(key, pos)
        if m is None:
            break
        parts.append(m.group(1) or m.group(2))
        pos = m.end()
        if pos == len(key):
            return tuple(parts)
        if key[pos] != ".":
            break
        pos += 1
    raise SpecError(f"--set {text}: {key!r} is not a dotted key (e.g. fixed.eval_episodes)")


def _count_nodes(node: yaml.Node, text: str) -> None:
    count, stack = 0, [node]
    while stack:
        node = stack.pop()
        count += 1
        if count > MAX_VALUE_NODES:
            raise SpecError(f"--set {text}: the value expands to more than {MAX_VALUE_NODES} nodes")
        if isinstance(node, yaml.MappingNode):
            stack.extend(v for pair in node.value for v in pair)
        elif isinstance(node, yaml.SequenceNode):
            stack.extend(node.value)


def parse_override(text: str) -> Override:
    """``KEY=VALUE`` (module docstring); a malformed one is a :class:`SpecError` naming it."""
    key, eq, raw = text.partition("=")
    if not eq or not key.strip():
        raise SpecError(f"--set {text}: expected KEY=VALUE (e.g. --set fixed.eval_episodes=20)")
    parts = _key_parts(text, key.strip())
    try:
        node = yaml.compose(raw, Loader=yaml.SafeLoader)
        if node is not None:
            _count_nodes(node, text)
        value = yaml.safe_load(raw)
    except yaml.YAMLError as exc:
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise SpecError(f"--set {text}: the value is not YAML ({problem})") from None
    return Override(text, parts, value)


def _step(node: Any, part: str, at: str, override: Override) -> tuple[Any, Any]:
    """The key of ``part`` in the container ``node`` (a list: its index); ``at`` names ``node`` in errors."""
    if isinstance(node, list):
        if not part.isdigit() or int(part) >= len(node):
            raise override.fail(f"{at} is a list of {len(node)}; index it by a number 0-{len(node) - 1}")
        return int(part), node[int(part)]
    if not isinstance(node, dict):
        raise override.fail(f"{at} is {type(node).__name__} {node!r}, not a mapping")
    return part, node.get(part)


def _apply(data: dict[str, Any], override: Override) -> list[str]:
    """Set ``override`` in ``data`` (in place); the path's parts as they matched the spec's keys."""
    node: Any = data
    parts, path = list(override.parts), []
    while parts:
        if isinstance(node, dict):  # the longest run of parts that is one key of the spec (``optim.lr``)
            n = next((n for n in range(len(parts), 1, -1) if ".".join(parts[:n]) in node), 1)
            parts[:n] = [".".join(parts[:n])]
        part = parts.pop(0)
        at = ".".join(path) or "the spec"
        key, child = _step(node, part, at, override)
        path.append(part)
        if not parts:
            node[key] = _unshared(override.value)
        elif child is None and isinstance(node, dict):
            node[key] = child = {}
        node = child
    return path


def _unshared(value: Any) -> Any:
    """A copy in which no two places share a mapping or list (a YAML alias's do): an override changes one place."""
    if isinstance(value, dict):
        return {k: _unshared(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_unshared(v) for v in value]
    return value


def apply_overrides(data: dict[str, Any], overrides: Sequence[Override]) -> tuple[dict[str, Any], tuple[Override, ...]]:
    """A copy of the spec mapping ``data`` with ``overrides`` applied in order, and the overrides with their parts
    as they matched the spec's keys (the locations :func:`override_at` finds)."""
    out = _unshared(data)
    matched = []
    for override in overrides:
        matched.append(Override(override.text, tuple(_apply(out, override)), override.value))
    return out, tuple(matched)


def override_at(overrides: Sequence[Override], loc: tuple) -> Override | None:
    """The last override whose key is ``loc`` or holds it (an error there is the override's), else None."""
    for override in reversed(overrides):
        if tuple(str(p) for p in loc[:len(override.parts)]) == override.parts:
            return override
    return None


def overrides_under(overrides: Sequence[Override], loc: tuple) -> list[Override]:
    """The overrides of keys inside ``loc`` (an error at ``loc`` may come of their values)."""
    head = tuple(str(p) for p in loc)
    return [o for o in overrides if len(o.parts) > len(head) and o.parts[:len(head)] == head] if loc else []


def command_args(overrides: Sequence[str]) -> str:
    """The ``--set`` arguments as a shell would take them again (`` --set fixed.eval_episodes=20``)."""
    return "".join(f" --set {shlex.quote(text)}" for text in overrides)


def effective_text(data: dict[str, Any], path: Path | None, overrides: Sequence[str]) -> str:
    """The YAML text of the mapping the overrides made, headed by where it came from (the file's comments are
    not kept)."""
    source = path.name if path is not None else "spec"
    head = f"# {source} with{command_args(overrides)} (the overrides applied; the file's comments are not kept)\n"
    return head + yaml.safe_dump(data, sort_keys=False, allow_unicode=True)

"""Loading a sweep spec: YAML text -> the typed model (:mod:`~geoadapt.sweep.spec.model`) with every error named by
file, field and line, then the checks that need the trial's fields (:mod:`~geoadapt.sweep.spec.check`), which
also make the sweep's plan. Nothing here imports Ray or MLflow."""

from __future__ import annotations

import hashlib
import re
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml
from pydantic import BaseModel, ValidationError

from geoadapt.suggest import did_you_mean
from geoadapt.sweep.spec.model import SpecError, SweepSpec
from geoadapt.sweep.spec.overrides import (
    Override,
    apply_overrides,
    effective_text,
    override_at,
    overrides_under,
    parse_override,
)

if TYPE_CHECKING:
    from geoadapt.sweep.spec.plan import Plan


class LoadedSpec:
    """A validated spec with its source text (logged as an artifact), hash (a tag) and plan. ``overrides``: the
    ``--set`` texts it was loaded with, the text then being the mapping they made
    (:func:`~geoadapt.sweep.spec.overrides.effective_text`)."""

    def __init__(self, spec: SweepSpec, text: str, path: Path | None, lines: dict[tuple, int],
                 overrides: Sequence[Override] = ()) -> None:
        self.spec = spec
        self.text = text
        self.path = path
        self.lines = lines
        self._overrides = tuple(overrides)
        self.overrides = tuple(o.text for o in overrides)
        self.hash = hashlib.sha256(text.encode()).hexdigest()[:16]
        # the checks import the trial model (torch): only once the document is known to be a sane mapping
        from geoadapt.sweep.spec.check import check_space  # noqa: PLC0415

        self.plan: Plan = check_space(spec, self.where)  # the trial list, planned and validated once

    def where(self, loc: tuple) -> str:
        """``file: field (line N)`` for a location path (``--set KEY=VALUE`` where an override set it)."""
        return _where(self.path, loc, self.lines, self._overrides)


def _fmt_loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "spec"


def _where(path: Path | None, loc: tuple, lines: dict[tuple, int], overrides: Sequence[Override] = ()) -> str:
    """``file: field (line N)``; ``--set KEY=VALUE`` for a location an override set (or made), and the overrides
    inside a location of the file beside its line."""
    given = override_at(overrides, loc)
    under = overrides_under(overrides, loc)
    if given is None and under and loc not in lines:  # a key the override made: the file has none
        given = under[-1]
    if given is not None:
        return f"--set {given.text}" + ("" if len(loc) == len(given.parts) else f" ({_fmt_loc(loc)})")
    line = None
    for n in range(len(loc), -1, -1):
        if loc[:n] in lines:
            line = lines[loc[:n]]
            break
    notes = [f"line {line}"] if line is not None and loc else []
    notes += [f"with --set {o.text}" for o in under]
    src = str(path) if path is not None else "spec"
    return f"{src}: {_fmt_loc(loc)}" + (f" ({'; '.join(notes)})" if notes else "")


#: Bounds on a spec document, checked before it is built: its size, and its nodes with every alias expanded (a
#: "billion laughs" document of nested aliases is a few lines that expand to 10^9 nodes). The largest shipped
#: spec has under 200 nodes.
MAX_SPEC_BYTES = 1_000_000
MAX_SPEC_NODES = 100_000
MAX_SPEC_DEPTH = 64


def _line_map(text: str, path: Path | None) -> dict[tuple, int]:
    """Map each key path (and list index) of the YAML document to its 1-based line; reject duplicate keys, and a
    document past the bounds above."""
    lines: dict[tuple, int] = {}
    count = 0

    def walk(node: yaml.Node, loc: tuple) -> None:
        nonlocal count
        count += 1
        if count > MAX_SPEC_NODES or len(loc) > MAX_SPEC_DEPTH:
            what = f"more than {MAX_SPEC_NODES} nodes" if count > MAX_SPEC_NODES else \
                f"nesting deeper than {MAX_SPEC_DEPTH}"
            raise SpecError(f"{path or 'spec'}: the document expands to {what} (aliases of aliases?); a spec is "
                            "far smaller")
        if isinstance(node, yaml.MappingNode):
            seen: set[str] = set()
            for key_node, value_node in node.value:
                key = key_node.value
                if key in seen:
                    raise SpecError(f"{path or 'spec'}: {_fmt_loc((*loc, key))} (line {key_node.start_mark.line + 1}):"
                                    " duplicate key")
                seen.add(key)
                lines[(*loc, key)] = key_node.start_mark.line + 1
                walk(value_node, (*loc, key))
        elif isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                lines[(*loc, i)] = item.start_mark.line + 1
                walk(item, (*loc, i))

    root = yaml.compose(text, Loader=yaml.SafeLoader)
    if root is not None:
        walk(root, ())
    return lines


def _pydantic_message(exc: ValidationError, path: Path | None, lines: dict[tuple, int],
                      overrides: Sequence[Override] = ()) -> str:
    err = exc.errors()[0]
    loc = tuple(err["loc"])
    # pydantic appends the union member / tag to loc for unions; keep the part that names the field
    loc = tuple(p for p in loc if not (isinstance(p, str) and ("[" in p or p in {"list", "tuple"} or p.startswith(
        ("function-", "constrained-")))))
    msg = err["msg"]
    hint = ""
    if err["type"] == "extra_forbidden":
        msg = "unknown key"
        hint = did_you_mean(loc[-1] if loc else None, _known_keys(loc[:-1]))
    elif msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    elif err["type"] == "literal_error":  # "Input should be 'grid', 'random', ..."
        hint = did_you_mean(err.get("input"), re.findall(r"'([^']*)'", str((err.get("ctx") or {}).get("expected"))))
    if "input" in err and err["type"] not in ("extra_forbidden", "missing") and not isinstance(err["input"], dict):
        msg += f" (got {err['input']!r})"
    return f"{_where(path, loc, lines, overrides)}: {msg}{hint}"


def _known_keys(loc: tuple) -> tuple[str, ...]:
    """The keys the spec model takes at ``loc`` (a mapping's location), for "did you mean"; () where it is not a
    model (a list item, free settings such as ``fixed``)."""
    model: Any = SweepSpec
    parts = list(loc)
    while parts:
        part = parts.pop(0)
        field = model.model_fields.get(part) if isinstance(part, str) else None
        if field is None:
            return ()
        found = _models(field.annotation)
        if not found:
            return ()
        model, keyed = found[0]
        if keyed:  # a mapping of names to models (space: {NAME: Param}): the name is the next part
            if not parts:
                return ()
            parts.pop(0)
    return tuple(model.model_fields)


def _models(annotation: Any) -> list[tuple[type[BaseModel], bool]]:
    """The models an annotation holds (``Search | None``), and those it holds as mapping values (``dict[str,
    Param]``, marked True)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [(annotation, False)]
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) is dict and len(args) == 2:
        return [(m, True) for m, _ in _models(args[1])]
    return [found for a in args for found in _models(a)]


def parse_spec(text: str, path: Path | None = None, overrides: Sequence[str] = ()) -> LoadedSpec:
    """Parse and validate spec text: the typed model, then the space against the trial's fields and names.
    ``overrides``: ``--set KEY=VALUE`` texts applied to the document first (:mod:`.overrides`)."""
    given = [parse_override(o) for o in overrides]
    if len(text) > MAX_SPEC_BYTES:
        raise SpecError(f"{path or 'spec'}: {len(text)} characters, more than a spec's {MAX_SPEC_BYTES}")
    try:
        lines = _line_map(text, path)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise SpecError(f"{path or 'spec'}{where}: invalid YAML: {problem}") from None
    if not isinstance(data, dict):
        raise SpecError(f"{path or 'spec'}: a spec is a YAML mapping of keys (name, space, search, ...)")
    if given:  # before anything reads the document: every later step sees the overridden values
        data, given = apply_overrides(data, given)
        text = effective_text(data, path, overrides)
    try:
        spec = SweepSpec.model_validate(data)
    except ValidationError as exc:
        raise SpecError(_pydantic_message(exc, path, lines, given)) from None
    return LoadedSpec(_relative_to_spec(spec, path, lines, given), text, path, lines, given)


def _relative_to_spec(spec: SweepSpec, path: Path | None, lines: dict[tuple, int],
                      overrides: Sequence[Override] = ()) -> SweepSpec:
    """The recording the trials learn from (``demo_source``, in ``fixed`` or a ``configs`` entry), named by a path
    relative to the spec file, made absolute against the file's directory: the one place a spec's relative paths
    are resolved, so that the trials find it from any working directory (a spec given as text: left as it is)."""
    if path is None:
        return spec
    from geoadapt.demo_sources import DemoSourceError, resolve_source  # noqa: PLC0415 (numpy, no torch)

    base = path.resolve().parent

    def resolved(entry: dict[str, Any], loc: tuple) -> dict[str, Any]:
        value = entry.get("demo_source")
        if not isinstance(value, str):
            return entry  # absent, or not a string: the trial field's own check says so
        try:
            return {**entry, "demo_source": resolve_source(value, base)}
        except DemoSourceError as exc:
            raise SpecError(f"{_where(path, (*loc, 'demo_source'), lines, overrides)}: {exc}") from None

    configs = [resolved(c, ("configs", i)) for i, c in enumerate(spec.configs)] if spec.configs else spec.configs
    return spec.model_copy(update={"fixed": resolved(spec.fixed, ("fixed",)), "configs": configs})


#: The example specs shipped inside the package (``sweeps/`` at the top of the repository links here).
SHIPPED_SPECS = Path(__file__).resolve().parents[2] / "sweeps"


def shipped_specs() -> list[str]:
    """The names of the shipped specs (``geoadapt sweep run NAME``)."""
    return sorted(p.stem for p in SHIPPED_SPECS.glob("*.yaml")) if SHIPPED_SPECS.is_dir() else []


def spec_path(text: str | Path) -> Path:
    """A spec file: ``text`` as a path, else (a bare name such as ``quickstart``, no such file here) the shipped
    spec of that name."""
    path = Path(text)
    if path.is_file() or path.parent != Path("."):
        return path
    shipped = SHIPPED_SPECS / (path.name if path.suffix in (".yaml", ".yml") else f"{path.name}.yaml")
    return shipped if shipped.is_file() else path


def load_spec(path: str | Path, overrides: Sequence[str] = ()) -> LoadedSpec:
    """Read and validate a spec file (or a shipped spec by name: :func:`spec_path`), with ``--set`` ``overrides``
    applied (:func:`parse_spec`); a missing or unreadable file is a :class:`SpecError` naming it."""
    path = spec_path(path)
    if not path.is_file():
        names = shipped_specs()
        raise SpecError(f"{path}: spec file not found" + (f" (shipped specs: {', '.join(names)})" if names else ""))
    try:
        if path.stat().st_size > 4 * MAX_SPEC_BYTES:  # not read at all (parse_spec bounds the characters)
            raise SpecError(f"{path}: {path.stat().st_size} bytes, more than a spec's {MAX_SPEC_BYTES}")
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"{path}: cannot read spec ({exc.__class__.__name__})") from None
    return parse_spec(text, path, overrides)



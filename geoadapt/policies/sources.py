"""Where imported base policies come from, by name: :data:`SOURCES` is the only list of source formats.

A spec entry of ``geoadapt store import`` (:mod:`geoadapt.policies.importing`) names exactly one source by its key
(``sb3: FILE``, ``torchscript: FILE``); the entry's other keys, beside ``name`` and ``goal``, are that source's
options, validated by its :attr:`Source.options` model. Each format's reader lives in its own module and turns its
file into a frozen policy with the store's interface (:mod:`geoadapt.policies.kinds`) and a record of what it read.

Every reader holds to the same rules: it never unpickles (``torch.load(weights_only=True)``,
``np.load(allow_pickle=False)``, or a format that carries no Python objects) unless the user asked for it by
name (:attr:`ReadContext.unpickle`); it refuses what it cannot convert exactly; and every refusal is one
:class:`SourceError` naming the file and the problem.
"""

from __future__ import annotations

import hashlib
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pydantic
from torch import nn

from geoadapt.errors import UsageError

#: spec key -> "module:OBJECT", a :class:`Source`
SOURCES: dict[str, str] = {
    "sb3": "geoadapt.policies.sb3:SOURCE",
    "torchscript": "geoadapt.policies.torchscript:SOURCE",
}

#: the largest file a reader takes (a policy for a low-dimensional task is kilobytes; this refuses a runaway file
#: or a zip member that would expand past it before anything is decompressed)
MAX_FILE_BYTES = 256 << 20


class SourceError(UsageError):
    """A source file is missing, unreadable, hostile or not convertible; the message names the file and the
    problem (one line)."""


class SourceOptions(pydantic.BaseModel, extra="forbid", frozen=True):
    """A source's options in a spec entry (none by default); a format with options subclasses this."""


@dataclass(frozen=True)
class ReadContext:
    """What a reader needs besides its file: the task the policy must fit, where the spec's paths start, and the
    user's explicit consent to unpickling (off unless given on the command line)."""

    task: Any  # a geoadapt.tasks.Task
    spec_dir: Path
    unpickle: bool = False

    def path(self, value: str, label: str) -> Path:
        """``value`` (a path in the spec, relative to the spec file) as an existing, readable file; ``SourceError``
        naming ``label`` otherwise."""
        path = (self.spec_dir / value) if not Path(value).is_absolute() else Path(value)
        if not path.exists():
            raise SourceError(f"{label} {path}: file does not exist")
        if not path.is_file():
            raise SourceError(f"{label} {path}: not a file")
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise SourceError(f"{label} {path}: {size} bytes, more than the {MAX_FILE_BYTES} a policy file may have")
        return path


@dataclass
class Imported:
    """A reader's result: the frozen policy, and the manifest's ``source`` record of what was read."""

    policy: nn.Module
    record: dict[str, Any]  # kind, file, sha256 and what was read (each file read with its own sha256)
    env_steps: int = 0  # the training steps the file records (0: it records none)
    seed: int = 0  # the training seed the file records (0: it records none)


@dataclass(frozen=True)
class Source:
    """One source format: its spec key, its options' model, and its reader
    ``read(path, options, context) -> Imported``."""

    key: str
    options: type[SourceOptions]
    read: Callable[[Path, Any, ReadContext], Imported]
    description: str = ""


def get_source(key: str) -> Source:
    """The :class:`Source` registered under ``key`` (imported on first use)."""
    module, _, name = SOURCES[key].partition(":")
    return getattr(importlib.import_module(module), name)


def one_line(exc: BaseException, limit: int = 200) -> str:
    """An exception as one short line: its first line, or for an error raised inside TorchScript code (whose first
    line only says so) its last, the error itself."""
    lines = [line.strip() for line in str(exc).strip().splitlines() if line.strip()]
    if not lines:
        return type(exc).__name__
    return (lines[-1] if lines[0].startswith("The following operation failed") else lines[0])[:limit]


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def read_bytes(path: Path, label: str) -> bytes:
    """The bytes of ``path``; ``SourceError`` naming it when it cannot be read."""
    try:
        return path.read_bytes()
    except OSError as exc:
        raise SourceError(f"{label} {path}: cannot read ({exc.strerror or exc})") from None

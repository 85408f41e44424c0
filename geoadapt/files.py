"""Atomic file writes: the one way geoadapt writes a file that someone else may be reading.

The bytes go to a temporary file beside the target, which then replaces it with ``os.replace``: a reader sees
the old file or the new one, never half of one, and a failed write leaves the old file as it was. The temporary
file is created with mode ``0o666`` less the umask (normally 0644), as ``open`` would create the target itself,
so files in a cache shared between users stay readable (``tempfile.mkstemp`` would leave them at 0600).
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any


def temporary_path(path: str | Path, suffix: str = ".tmp") -> Path:
    """A fresh, unused name beside ``path`` (hidden, with the process id), for a file or directory to be
    moved onto ``path`` once complete."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}{suffix}")


@contextmanager
def atomic_open(path: str | Path, mode: str = "w", suffix: str = ".tmp") -> Iterator[IO[Any]]:
    """``with atomic_open(path, "wb") as f: ...``: ``path`` appears, complete, only if the block succeeds.

    ``mode`` is ``"w"`` (text, UTF-8) or ``"wb"``. ``suffix`` is the temporary file's (``np.savez`` appends
    ``.npz`` to a name without it, so pass ``".npz"`` when a writer goes by name).
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open: mode must be 'w' or 'wb', not {mode!r}")
    path = Path(path)
    tmp = temporary_path(path, suffix)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write(path: str | Path, data: str | bytes) -> None:
    """Write ``data`` (text as UTF-8, or bytes) to ``path`` atomically (module docstring)."""
    with atomic_open(path, "wb" if isinstance(data, bytes) else "w") as f:
        f.write(data)


def atomic_build(path: str | Path, build: Any, suffix: str = "") -> Path:
    """``build(tmp_path)`` writes a file at a temporary path beside ``path`` (by name, for writers such as
    ``np.savez`` or ``torch.save``); it then replaces ``path``. Returns ``path``. The file gets the umask's mode."""
    path = Path(path)
    tmp = temporary_path(path, suffix or ".tmp")
    try:
        os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        build(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path

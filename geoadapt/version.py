"""What code ran: the source tree's git commit and whether it was dirty, else the installed package's version.

One function, :func:`code_version`, for the base-policy manifest, the sweep's provenance and the MLflow tags.
"Dirty" means tracked files differ from the commit (untracked files are not counted).
"""

from __future__ import annotations

import subprocess
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

_ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class CodeVersion:
    """``commit`` None: not a git checkout (an installed package); ``package``: geoadapt's own version."""

    commit: str | None
    dirty: bool | None
    package: str

    @property
    def label(self) -> str:
        """``git:<commit>`` (``+dirty`` with uncommitted changes), else ``geoadapt <version>``."""
        if self.commit is None:
            return f"geoadapt {self.package}"
        return f"git:{self.commit}" + ("+dirty" if self.dirty else "")

    def as_dict(self) -> dict[str, str | bool | None]:
        return {"git_commit": self.commit, "git_dirty": self.dirty}


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(_ROOT), *args], capture_output=True, text=True, timeout=10,
                             check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout


def _package_version() -> str:
    try:
        return version("geoadapt")
    except PackageNotFoundError:
        return "unknown"


def code_version() -> CodeVersion:
    """The code version of geoadapt's source tree, read now (a checkout can change while a process runs)."""
    commit = _git("rev-parse", "HEAD") if (_ROOT / ".git").exists() else None
    if commit is None:
        return CodeVersion(None, None, _package_version())
    status = _git("status", "--porcelain", "--untracked-files=no")
    return CodeVersion(commit.strip(), bool(status.strip()) if status is not None else None, _package_version())

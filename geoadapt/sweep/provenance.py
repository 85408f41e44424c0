"""What a sweep ran with: the code version (git commit, dirty tree) and the versions of the key packages.

Recorded in the sweep's ``sweep.json`` and as tags of its MLflow parent run; ``geoadapt sweep diff`` compares
them. "Dirty" means tracked files differ from the commit (untracked files are not counted).
"""

from __future__ import annotations

import subprocess
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

#: Packages whose versions change a sweep's numbers or its behaviour.
KEY_PACKAGES = ("geoadapt", "torch", "ray", "optuna", "mlflow", "gymnasium", "pymunk", "numpy")


def _git(root: Path, *args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout


def code_version() -> dict[str, Any]:
    """``{"git_commit": sha or None, "git_dirty": bool or None}`` of the source tree (None: not a checkout)."""
    root = Path(__file__).resolve().parent.parent.parent
    commit = _git(root, "rev-parse", "HEAD")
    if commit is None:
        return {"git_commit": None, "git_dirty": None}
    status = _git(root, "status", "--porcelain", "--untracked-files=no")
    return {"git_commit": commit.strip(), "git_dirty": bool(status.strip()) if status is not None else None}


def package_versions(names: tuple[str, ...] = KEY_PACKAGES) -> dict[str, str]:
    out = {}
    for name in names:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def provenance() -> dict[str, Any]:
    """The code version and the key packages' versions, as recorded for a sweep."""
    return {**code_version(), "packages": package_versions()}


def provenance_tags(prov: dict[str, Any]) -> dict[str, str]:
    """MLflow tags of the parent run: ``geoadapt.git_commit``, ``geoadapt.git_dirty``, ``geoadapt.version.<pkg>``."""
    tags = {"geoadapt.git_commit": str(prov.get("git_commit")),
            "geoadapt.git_dirty": str(prov.get("git_dirty")).lower()}
    tags.update({f"geoadapt.version.{k}": v for k, v in prov.get("packages", {}).items()})
    return tags

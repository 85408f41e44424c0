"""What a sweep ran with: the code version (git commit, dirty tree) and the versions of the key packages.

Recorded in the sweep's ``sweep.json`` and as tags of its MLflow parent run; ``geoadapt sweep diff`` compares
them. The code version is :func:`geoadapt.version.code_version`'s.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from typing import Any

from geoadapt.mlflow.tags import GIT_COMMIT, GIT_DIRTY, VERSION_PREFIX
from geoadapt.version import code_version

#: Packages whose versions change a sweep's numbers or its behaviour.
KEY_PACKAGES = ("geoadapt", "torch", "ray", "optuna", "mlflow", "gymnasium", "pymunk", "numpy")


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
    return {**code_version().as_dict(), "packages": package_versions()}


def provenance_tags(prov: dict[str, Any]) -> dict[str, str]:
    """MLflow tags of the parent run: ``geoadapt.git_commit``, ``geoadapt.git_dirty``, ``geoadapt.version.<pkg>``."""
    tags = {GIT_COMMIT: str(prov.get("git_commit")), GIT_DIRTY: str(prov.get("git_dirty")).lower()}
    tags.update({f"{VERSION_PREFIX}{k}": v for k, v in prov.get("packages", {}).items()})
    return tags

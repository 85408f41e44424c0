"""geoadapt: fast off-distribution adaptation of frozen base policies, with tracked sweeps."""

import os

__version__ = "0.1.0"

# Ray binds every address unless this is in the environment when Ray is imported (its constants read it then) and
# when its processes start: geoadapt's Ray stays on 127.0.0.1 (a user's own value wins).
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

from geoadapt import envs as _envs  # noqa: E402,F401  (registers geoadapt/CarGoal-v0)


def load_adapter(source, tracking_uri=None):
    """A trained adapter from a trial's artifacts directory, an MLflow run id or ``models:/NAME@ALIAS``
    (:func:`geoadapt.loading.load_adapter`: ``.act(obs)`` gives its actions, ``.evaluate()`` scores it)."""
    from geoadapt.loading import load_adapter as _load

    return _load(source, tracking_uri)

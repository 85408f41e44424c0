"""geoadapt: fast off-distribution adaptation of frozen base policies, with tracked sweeps."""

__version__ = "0.1.0"

from geoadapt import envs as _envs  # noqa: E402,F401  (registers geoadapt/CarGoal-v0)


def load_adapter(source, tracking_uri=None):
    """A trained adapter from a trial's artifacts directory or an MLflow run id (:func:`geoadapt.loading.load_adapter`:
    ``.act(obs)`` gives its actions, ``.evaluate()`` scores it)."""
    from geoadapt.loading import load_adapter as _load

    return _load(source, tracking_uri)

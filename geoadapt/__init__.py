"""geoadapt: fast off-distribution adaptation of frozen base policies, with tracked sweeps."""

__version__ = "0.1.0"

from geoadapt import envs as _envs  # noqa: E402,F401  (registers geoadapt/CarGoal-v0)

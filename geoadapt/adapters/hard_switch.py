"""Hard switching (paper eq. 5): act with one base at a time, with hysteresis epsilon on the weights W.

    h' = h                          if W(s, h) + epsilon > W(s, tau) for all tau != h
    h' = argmax_tau W(s, tau)       otherwise

``h`` is kept per car and forgotten at episode start (``reset``), where the argmax is taken. With epsilon = 0
this is the argmax at every step, i.e. soft switching's deterministic mode. Training (BC, AWR, PPO, the
switching loss) uses the same weight network W and the mixture distribution of soft switching; the
hysteresis is how the trained W acts.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pydantic
import torch

from geoadapt.adapters.base import Adapter, ClassFields
from geoadapt.adapters.soft_switch import SoftSwitch, SwitchFields, _as_mask
from geoadapt.policies.mlp import GaussianMLPPolicy


class HardSwitchFields(SwitchFields):
    """Soft switching's fields and the hysteresis."""

    epsilon: float = pydantic.Field(0.0, ge=0.0, le=1.0)
    """hysteresis on the weights W (0: the argmax at every step)"""


def hysteresis(weights: torch.Tensor, current: torch.Tensor, epsilon: float) -> torch.Tensor:
    """One step of the hysteresis rule (module docstring) for a batch of cars.

    ``weights`` [n, K] are W(s, .); ``current`` [n] the base each car used last, or -1 at episode start.
    Returns the base to act with now.
    """
    best = weights.argmax(-1)
    fresh = current < 0
    cur = current.clamp(min=0)
    w_cur = weights.gather(-1, cur.unsqueeze(-1)).squeeze(-1)
    others = weights.scatter(-1, cur.unsqueeze(-1), float("-inf"))
    keep = ~fresh & (w_cur + epsilon > others.max(-1).values)
    return torch.where(keep, cur, best)


class HardSwitch(SoftSwitch):
    """Soft switching's W acting through :func:`hysteresis` with ``epsilon`` (stateful per car)."""

    name = "hard_switch"
    fields_model = HardSwitchFields
    state_name = "member"
    state_help = ("the base each row acts with (int64, one per row), -1 where an episode begins: the h of the "
                  "hysteresis rule (eq. 5), which the next step keeps while W(s, h) + epsilon beats every other "
                  "base's weight")

    @classmethod
    def build(cls, bases: Sequence[GaussianMLPPolicy], base_index: int | None, fields: ClassFields,
              generator: torch.Generator) -> Adapter:
        assert isinstance(fields, HardSwitchFields)
        return cls(bases, epsilon=fields.epsilon, generator=generator)

    def __init__(self, bases: Sequence[GaussianMLPPolicy], epsilon: float = 0.0,
                 generator: torch.Generator | None = None) -> None:
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {epsilon}")
        super().__init__(bases, generator)
        self.epsilon = float(epsilon)
        self._current: torch.Tensor | None = None

    def reset(self, mask: np.ndarray) -> None:
        mask = _as_mask(mask)
        if self._current is None or len(self._current) != len(mask):
            self._current = torch.full((len(mask),), -1, dtype=torch.long)
        self._current[torch.as_tensor(mask)] = -1

    def choose(self, log_w: torch.Tensor) -> torch.Tensor:
        if self._current is None or len(self._current) != len(log_w):
            self._current = self.initial_state(len(log_w))
        self._current = hysteresis(log_w.exp(), self._current, self.epsilon)
        return self._current

    def initial_state(self, n: int) -> torch.Tensor:
        return torch.full((n,), -1, dtype=torch.long)

    def step(self, obs: torch.Tensor, state: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """One step of :meth:`act` with the current bases ``state`` given and returned instead of kept."""
        member = hysteresis(self.log_weights(obs).exp(), self.initial_state(len(obs)) if state is None else state,
                            self.epsilon)
        return self.member_means(obs, member), member

"""Observation and action alignment composed: pi_theta(s) = T_a(pi_base(T_s(s))), both T affine.

One shift no single class expresses: a task whose actions are world-frame vectors (the Sawyer arm's hand
displacements) rotated about the vertical axis. Observation alignment alone maps the target's states into a
base's frame but leaves the base's actions in that frame; action alignment alone cannot move the states. Composed,
the exact re-alignment is T_s = the rigid motion and T_a = the inverse rotation of the action vectors
(``Geometry.action_vectors``), which is where the rigid prior starts (:mod:`geoadapt.adapters.rigid`); on a task
whose actions do not rotate (CarGoal's steer, gas and brake) T_a starts at the identity and can absorb an actuator
change (a mirrored or rescaled steering) together with a new goal.
"""

from __future__ import annotations

import torch

from geoadapt.adapters.base import affine, identity_affine
from geoadapt.adapters.obs_align import ObsAlign
from geoadapt.adapters.rigid import rigid_action_affine
from geoadapt.policies.mlp import GaussianMLPPolicy
from geoadapt.tasks.base import Geometry


class ObsActionAlign(ObsAlign):
    """Mean ``A_a mu_base(A_s s + b_s) + b_a``; the std is the base's. Trainable: A_s, b_s (as obs_align) and A_a,
    b_a (act_dim x act_dim, act_dim), all initialised to the identity. BC loss and prior as obs_align's, the prior
    also turning the action vectors back by the rotation it finds."""

    name = "obs_action_align"
    rotates_actions = True

    def __init__(self, base: GaussianMLPPolicy, prior: str = "states") -> None:
        super().__init__(base, prior=prior)  # type: ignore[arg-type]
        self.A_a, self.b_a = identity_affine(base.config.act_dim)

    def rigid_flat(self, params: torch.Tensor, geometry: Geometry) -> torch.Tensor:
        a, b = rigid_action_affine(params, self.A_a.shape[0], geometry)
        return torch.cat([super().rigid_flat(params, geometry), a.reshape(len(a), -1), b], 1)

    def mean_log_std(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return affine(self.base(self.transform(obs)), self.A_a, self.b_a), self.base.log_std

"""Observation alignment (paper eq. 1): pi_theta(a | s) = pi_base(a | T_theta(s)), T affine, A s + b."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch

from geoadapt.adapters.base import Adapter, ClassFields, SingleBaseAdapter, affine, identity_affine
from geoadapt.adapters.rigid import fit_rigid_prior, fit_states_prior, rigid_affine
from geoadapt.policies.mlp import GaussianMLPPolicy
from geoadapt.tasks.base import Geometry


class ObsAlignFields(ClassFields):
    """Observation alignment's own field."""

    prior: Literal["identity", "rigid", "states"] = "states"
    """initialisation: ``states`` fits the rigid motion under which the demo's states look like the base's own
    episodes, its end at success carried onto the base's (:mod:`geoadapt.evidence`); ``rigid`` the rigid motion of
    lowest imitation loss on the demo's actions (:mod:`geoadapt.adapters.rigid`); ``identity`` starts the optimiser
    from T = identity"""


class ObsAlign(SingleBaseAdapter):
    """T(s) = A s + b on the raw observation, then the frozen base (its own normaliser sits after T).

    Trainable: A (obs_dim x obs_dim), b (obs_dim), initialised to the identity, so the untrained adapter is the
    base policy. The action std is the base's. With demos, a trial first sets T to the rigid motion that fits
    them best (the geometric prior, :mod:`geoadapt.adapters.rigid`; ``prior: identity`` skips it) and the
    optimiser refines the full affine T from there.

    The default prior (``states``) is identified from where the demo goes, not from how the base would have acted
there: the rigid motion that carries the demo's end at success onto where the base's own episodes end, at the angle
under which the demo's path looks most like the base's (:mod:`geoadapt.evidence`).

    BC loss: the squared error of the executed (box-clipped) mean action, ``mse_executed``. The exact rigid
    re-alignment drives to the target with 100% success from every shipped base, yet the base's own style
    differs from the expert's; a likelihood under the base's small std then prefers distorted T's that copy
    the expert's steering on demo states and drive badly (CEM from the identity, 2,000 demo timesteps, 5 seeds,
    shipped store: 0.53 mean success with this loss vs 0.17 with the censored NLL).
    """

    name = "obs_align"
    geometric = True
    bc_loss = "mse_executed"
    fields_model = ObsAlignFields
    report_trajectory_first = True

    @classmethod
    def build(cls, bases: Sequence[GaussianMLPPolicy], base_index: int | None, fields: ClassFields,
              generator: torch.Generator) -> Adapter:
        assert isinstance(fields, ObsAlignFields)
        return cls(bases[0 if base_index is None else base_index], prior=fields.prior)

    def __init__(self, base: GaussianMLPPolicy, prior: Literal["identity", "rigid", "states"] = "states") -> None:
        super().__init__(base)
        self.A, self.b = identity_affine(base.config.obs_dim)
        self.prior = prior

    @property
    def obs_dim(self) -> int:
        return self.A.shape[0]

    def pack(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """Flat parameter vectors [P, D*D + D] of ``P`` maps (A [P, D, D], b [P, D]), in :meth:`get_flat`'s
        order (A row-major, then b)."""
        return torch.cat([a.reshape(len(a), -1), b], 1)

    def rigid_flat(self, params: torch.Tensor, geometry: Geometry) -> torch.Tensor:
        """Flat parameter vectors of the rigid motions ``params`` [P, 1 + k] (:func:`rigid_affine`)."""
        return self.pack(*rigid_affine(params, self.obs_dim, geometry))

    def fit_prior(self, objective, batch, generator: torch.Generator, geometry: Geometry,
                  evidence=None) -> dict[str, float] | None:
        """The rigid motion the prior names (:class:`ObsAlignFields`); None with ``prior: identity`` (T stays the
        identity). ``prior: states`` needs ``evidence`` of the demo's ends (the trial falls back to ``rigid``
        otherwise, and says so)."""
        if self.prior == "identity":
            return None
        if self.prior == "states" and evidence is not None and evidence.has_ends:
            return {**fit_states_prior(self, evidence, geometry).as_info(), "from": "states"}
        found = fit_rigid_prior(self, objective, batch, generator, geometry=geometry).as_info()
        if self.prior == "states":  # no demo episode ended at success, or the base never reached its own goal
            return {**found, "from": "rigid: no state evidence"}
        return found

    def observation_map(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self.A.detach(), self.b.detach()

    def transform(self, obs: torch.Tensor) -> torch.Tensor:
        return affine(obs, self.A, self.b)

    def mean_log_std(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.base(self.transform(obs)), self.base.log_std

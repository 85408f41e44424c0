"""Action alignment (paper eq. 2): an affine T_theta applied to the base policy's action, T(a) = A a + b."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch

from geoadapt.adapters.action_symmetry import fit_action_prior
from geoadapt.adapters.base import Adapter, ClassFields, FrozenOf, SingleBaseAdapter, affine, identity_affine
from geoadapt.policies.mlp import GaussianMLPPolicy
from geoadapt.tasks.base import Geometry


class ActionAlignFields(ClassFields):
    """Action alignment's own field."""

    prior: Literal["rigid", "identity"] = "rigid"
    """initialisation: ``rigid`` the isometry of the action space the task declares (sign flips, swaps and offsets
    of its action dimensions, :mod:`geoadapt.adapters.action_symmetry`) of lowest imitation loss on the demo's
    actions; ``identity`` starts the optimiser from T = identity"""


class ActionAlign(SingleBaseAdapter):
    """Mean ``A mu_base(s) + b``; the per-dimension std is the base's.

    Trainable: A (act_dim x act_dim), b (act_dim), initialised to the identity; with demos, a trial first sets T to
    the declared actuator symmetry that explains the demo's actions best (the prior, ``prior: rigid``), and the
    optimiser refines the full affine T from there. Where the demo's states show the base going where the demo goes
    (:mod:`geoadapt.evidence`) the actuator symmetry alone is kept (:mod:`geoadapt.trial.selection`): the full
    affine fit copies the expert's style and drives worse. The paper finds this class weak for a new goal: the
    base's last layer has already discarded what a new task needs (hence action re-alignment).
    """

    name = "action_align"
    geometric = True
    fields_model = ActionAlignFields
    #: its prior is the answer where the demo's states confirm it (kept alone there) and only a start elsewhere
    refines_prior = False

    @classmethod
    def build(cls, bases: Sequence[GaussianMLPPolicy], base_index: int | None, fields: ClassFields,
              generator: torch.Generator) -> Adapter:
        assert isinstance(fields, ActionAlignFields)
        return cls(bases[0 if base_index is None else base_index], prior=fields.prior)

    def __init__(self, base: GaussianMLPPolicy, prior: Literal["rigid", "identity"] = "rigid") -> None:
        super().__init__(base)
        self.A, self.b = identity_affine(base.config.act_dim)
        self.prior = prior
        #: mu_base(obs), reused for the same unmodified demo tensor (the base is frozen)
        self.base_mean = FrozenOf(base)

    def action_map_flat(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """Flat parameter vectors [P, D*D + D] of ``P`` maps of the base's action, a -> A a + b (A [P, D, D],
        b [P, D]), in :meth:`get_flat`'s order (A row-major, then b)."""
        return torch.cat([a.reshape(len(a), -1), b], 1)

    def fit_prior(self, objective, batch, generator: torch.Generator, geometry: Geometry,
                  evidence=None) -> dict[str, float] | None:
        """The declared actuator symmetry of lowest loss (:class:`ActionAlignFields`); None with ``prior:
        identity`` (T stays the identity)."""
        if self.prior == "identity":
            return None
        return fit_action_prior(self, objective, batch, generator, geometry).as_info(geometry)

    def mean_log_std(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return affine(self.base_mean(obs), self.A, self.b), self.base.log_std

"""Soft switching (paper eq. 4): pi_theta(a | s) = sum_tau W_theta(s, tau) pi_base,tau(a | s).

W is a small tanh MLP with a softmax over the bases, on the first base's (frozen) normalised observation.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pydantic
import torch
from torch.distributions import Categorical, Independent, MixtureSameFamily, Normal

from geoadapt.adapters.base import Adapter, ClassFields, censored_log_prob, executed_log_prob, gaussian_log_prob
from geoadapt.adapters.switch_net import small_mlp
from geoadapt.policies.mlp import GaussianMLPPolicy

SWITCH_HIDDEN = (32,)
#: The switching loss's default weight of its posterior term (paper section 4.2).
DEFAULT_ALPHA = 0.9
#: The switching classes' demonstrator noise (DART, :mod:`geoadapt.demos`): W must learn the corrective switches
#: of closed-loop driving, which noise-free expert demos never visit.
DEFAULT_SWITCH_DEMO_NOISE = 0.5


class SwitchFields(ClassFields):
    """The switching classes' own fields."""

    alpha: float = pydantic.Field(DEFAULT_ALPHA, ge=0.0, le=1.0)
    """weight of the posterior term of the switching loss"""
    demo_noise: float = pydantic.Field(DEFAULT_SWITCH_DEMO_NOISE, ge=0.0, allow_inf_nan=False)
    """std of the demonstrator's DART action noise (module constant: why switching needs it)"""


def base_posterior(base_log_probs: torch.Tensor) -> torch.Tensor:
    """p(tau | s, a) = pi_tau(a | s) / sum_tau' pi_tau'(a | s) (uniform prior over the bases), [n, K]."""
    return torch.softmax(base_log_probs, dim=-1)


class BaseMixture(MixtureSameFamily):
    """A mixture of the bases' Gaussians. ``entropy`` is the upper bound H(W) + sum_tau W_tau H_tau (a mixture
    has no closed-form entropy; the bound is exact when the components do not overlap)."""

    def entropy(self) -> torch.Tensor:
        w = self.mixture_distribution.probs
        return self.mixture_distribution.entropy() + (w * self.component_distribution.entropy()).sum(-1)


class SoftSwitch(Adapter):
    """Trainable: the weight network W only. Deterministic mode: the mean of ``argmax_tau W(s, tau)``."""

    name = "soft_switch"
    geometric = True
    multi_base = True
    fields_model = SwitchFields

    @classmethod
    def build(cls, bases: Sequence[GaussianMLPPolicy], base_index: int | None, fields: ClassFields,
              generator: torch.Generator) -> Adapter:
        return cls(bases, generator=generator)

    @classmethod
    def default_loss(cls) -> str:
        return "switch"

    def __init__(self, bases: Sequence[GaussianMLPPolicy], generator: torch.Generator | None = None) -> None:
        if len(bases) < 1:
            raise ValueError("switching needs at least one base policy")
        super().__init__(bases)
        c = bases[0].config
        self.W = small_mlp(c.obs_dim, SWITCH_HIDDEN, len(bases), generator, last_gain=0.01)

    @property
    def num_bases(self) -> int:
        return len(self.bases)

    def log_weights(self, obs: torch.Tensor) -> torch.Tensor:
        """log W_theta(s, tau), shape [n, num_bases]."""
        return torch.log_softmax(self.W(self.bases[0].obs_norm(obs)), dim=-1)

    def base_means(self, obs: torch.Tensor) -> torch.Tensor:
        """Every base's mean action, shape [n, num_bases, act_dim]."""
        return torch.stack([b(obs) for b in self.bases], dim=-2)

    def base_log_stds(self) -> torch.Tensor:
        return torch.stack([b.log_std for b in self.bases], dim=0)

    def base_log_probs(self, obs: torch.Tensor, actions: torch.Tensor, censored: bool = False,
                       executed: bool = False) -> torch.Tensor:
        """log pi_base,tau(a | s) for every base, shape [n, num_bases] (``censored``: of executed actions under
        the clipped Gaussian; ``executed``: around each base's box-clipped mean, :func:`executed_log_prob`)."""
        means = self.base_means(obs)
        stds, actions = self.base_log_stds().expand_as(means), actions.unsqueeze(-2)
        if executed or censored:
            return (executed_log_prob if executed else censored_log_prob)(means, stds, actions, self.action_box)
        return gaussian_log_prob(means, stds, actions)

    @torch.no_grad()
    def demo_posterior(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Which base's *executed* action explains the demo action: the likelihood around each base's box-clipped
        mean with its own std. Deterministic switching acts with a base's clipped mean, so bases saturated beyond
        the same bound tie. (The censored likelihood used before ranks saturated bases by how far beyond the
        bound their raw means lie and by their stds: its argmax matched the base whose executed action is
        nearest the expert's on only 61% of demo states, this one on 95%.)"""
        return base_posterior(self.base_log_probs(obs, actions, executed=True))

    def mean_action(self, obs: torch.Tensor) -> torch.Tensor:
        """The mixture's mean: the W-weighted mean of the bases' means."""
        return (self.log_weights(obs).exp().unsqueeze(-1) * self.base_means(obs)).sum(-2)

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor, censored: bool = False) -> torch.Tensor:
        return torch.logsumexp(self.log_weights(obs) + self.base_log_probs(obs, actions, censored), dim=-1)

    def distribution(self, obs: torch.Tensor) -> BaseMixture:
        means = self.base_means(obs)
        std = self.base_log_stds().exp().expand_as(means)
        comp = Independent(Normal(means, std, validate_args=False), 1, validate_args=False)
        return BaseMixture(Categorical(logits=self.log_weights(obs), validate_args=False), comp,
                           validate_args=False)

    @torch.no_grad()
    def sample(self, obs: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """Draw a base from W(s, .), then its Gaussian action, with ``generator``."""
        k = torch.multinomial(self.log_weights(obs).exp(), 1, generator=generator).squeeze(-1)
        means = self.base_means(obs)[torch.arange(len(obs)), k]
        std = self.base_log_stds().exp()[k]
        return means + std * torch.randn(means.shape, generator=generator, dtype=means.dtype)

    def choose(self, log_w: torch.Tensor) -> torch.Tensor:
        """Which base acts, per car (soft switching: the argmax)."""
        return log_w.argmax(-1)

    def member_means(self, obs: torch.Tensor, member: torch.Tensor) -> torch.Tensor:
        """Row ``i``'s mean action under base ``member[i]``, [n, act_dim]: a gather, which picks the same numbers
        as indexing by ``arange(n)`` but names no batch size (an export's trace holds for every batch)."""
        means = self.base_means(obs)
        index = member.reshape(-1, 1, 1).expand(-1, 1, means.shape[-1])
        return means.gather(-2, index).select(-2, 0)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.member_means(obs, self.log_weights(obs).argmax(-1))

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        choice = self.choose(self.log_weights(obs))
        self.last_choice = choice.cpu().numpy()
        return self.member_means(obs, choice)

    def mean_log_std(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError("a mixture has no single mean; use distribution() or log_prob()")


def _as_mask(mask: np.ndarray) -> np.ndarray:
    return np.asarray(mask, dtype=bool).reshape(-1)

"""What every target policy class shares: frozen bases, one flat parameter view, Gaussian log-likelihoods.

An adapter is an ``nn.Module`` whose *registered* parameters are only its own trainable ones: the frozen base
policies are kept in a plain tuple (not registered), so ``parameters()``, ``state_dict()`` and the flat view
never contain a base weight, and an optimiser cannot touch them.

Deterministic evaluation mode (the same rule for every class): act with the mean of the action distribution's
selected component. Single-component classes (alignments, residual, scratch) have one component, so the
action is the distribution's mean. Switching classes act with the mean of one base policy: soft switching the
highest-weight base ``argmax_tau W(s, tau)``, hard switching the base chosen by the hysteresis rule (which,
with epsilon = 0, is the same argmax). ``last_choice`` records which base acted, per car.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import ClassVar

import numpy as np
import torch
from torch import nn
from torch.distributions import Distribution, Independent, Normal

from geoadapt.policies.mlp import GaussianMLPPolicy

LOG_2PI = math.log(2.0 * math.pi)


def gaussian_log_prob(mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Diagonal Gaussian log density summed over the last axis (closed form, so it works under ``vmap``)."""
    z = (actions - mean) * torch.exp(-log_std)
    return (-0.5 * z.pow(2) - log_std - 0.5 * LOG_2PI).sum(-1)


def identity_affine(dim: int) -> tuple[nn.Parameter, nn.Parameter]:
    """``A = I``, ``b = 0``: the affine T the alignments start from."""
    return nn.Parameter(torch.eye(dim)), nn.Parameter(torch.zeros(dim))


class Adapter(nn.Module):
    """A target policy class over frozen base policies (see the module docstring).

    Subclasses implement :meth:`log_prob`, :meth:`distribution` and :meth:`act`; unimodal ones implement
    :meth:`mean_log_std` and inherit the other three.
    """

    name: ClassVar[str] = ""
    #: True for the classes built over all bases at once (switching); False for one base (the ensemble fits
    #: one adapter per base) and for ``scratch`` (no base).
    multi_base: ClassVar[bool] = False
    uses_bases: ClassVar[bool] = True

    def __init__(self, bases: Sequence[GaussianMLPPolicy]) -> None:
        super().__init__()
        for b in bases:
            b.freeze()
        # A tuple is not registered by nn.Module: the bases stay outside parameters() and state_dict().
        self.bases: tuple[GaussianMLPPolicy, ...] = tuple(bases)
        self.last_choice: np.ndarray | None = None

    # --- the policy --------------------------------------------------------------------------------------
    def mean_log_std(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError(f"{type(self).__name__} is not a unimodal Gaussian policy")

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """log pi_theta(a | s) per sample (closed form; usable under ``vmap``)."""
        mean, log_std = self.mean_log_std(obs)
        return gaussian_log_prob(mean, log_std.expand_as(mean), actions)

    def distribution(self, obs: torch.Tensor) -> Distribution:
        """The action distribution (for BC, AWR and PPO): log_prob, entropy and sample per row."""
        mean, log_std = self.mean_log_std(obs)
        return Independent(Normal(mean, log_std.exp().expand_as(mean), validate_args=False), 1,
                           validate_args=False)

    @torch.no_grad()
    def sample(self, obs: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """One stochastic action per row, drawn with ``generator`` (never the global generator)."""
        mean, log_std = self.mean_log_std(obs)
        return mean + log_std.exp() * torch.randn(mean.shape, generator=generator, dtype=mean.dtype)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The deterministic action (same as :meth:`act` for stateless classes)."""
        return self.mean_log_std(obs)[0]

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic action of the evaluation mode (module docstring)."""
        return self.forward(obs)

    def reset(self, mask: np.ndarray) -> None:
        """Episode starts for the cars in ``mask``; stateless classes have nothing to reset."""

    # --- one flat-vector view of the trainable parameters ------------------------------------------------
    def trainable(self) -> list[tuple[str, nn.Parameter]]:
        return [(n, p) for n, p in self.named_parameters() if p.requires_grad]

    @property
    def num_params(self) -> int:
        return sum(p.numel() for _, p in self.trainable())

    def get_flat(self) -> torch.Tensor:
        """All trainable parameters as one detached 1-D float32 tensor (the same order as :meth:`unflatten`)."""
        return torch.cat([p.detach().reshape(-1) for _, p in self.trainable()]).to(torch.float32).clone()

    def unflatten(self, flat: torch.Tensor) -> dict[str, torch.Tensor]:
        """A 1-D vector -> ``{name: tensor}`` for ``torch.func.functional_call`` (works under ``vmap``)."""
        out, i = {}, 0
        for n, p in self.trainable():
            out[n] = flat[i:i + p.numel()].reshape(p.shape)
            i += p.numel()
        if i != flat.shape[-1]:
            raise ValueError(f"flat vector has {flat.shape[-1]} numbers, {type(self).__name__} has {i}")
        return out

    @torch.no_grad()
    def set_flat(self, flat: torch.Tensor) -> None:
        for n, value in self.unflatten(torch.as_tensor(flat, dtype=torch.float32)).items():
            self.get_parameter(n).copy_(value)

    def adapter_state(self) -> dict[str, np.ndarray]:
        """The adapter's own state (trainable parameters, plus its own buffers if any) as numpy arrays."""
        return {k: v.detach().cpu().numpy().copy() for k, v in self.state_dict().items()}

    def load_adapter_state(self, state: dict[str, np.ndarray]) -> None:
        self.load_state_dict({k: torch.as_tensor(v) for k, v in state.items()})


class SingleBaseAdapter(Adapter):
    """An adapter over exactly one base policy (the paper's ensemble fits one per base)."""

    def __init__(self, base: GaussianMLPPolicy) -> None:
        super().__init__([base])

    @property
    def base(self) -> GaussianMLPPolicy:
        return self.bases[0]

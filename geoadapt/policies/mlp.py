"""The Gaussian MLP policy whose structure the paper's adapters need.

``features(obs)`` is everything but the last layer (the paper's pi_-1: normalisation and the tanh hidden
layers), ``head(h)`` is the last linear layer giving the action mean, and ``distribution(obs)`` is the
diagonal Gaussian with a state-independent log std. Observation normalisation lives inside the module (as
buffers), so it is saved and frozen with the weights and an observation alignment T(s) acts on raw
observations.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn
from torch.distributions import Independent, Normal

from geoadapt.kernels import Tanh


@dataclass(frozen=True)
class PolicyConfig:
    """Architecture of a :class:`GaussianMLPPolicy` (recorded in a base-policy manifest). The sizes are a task's
    (:meth:`of_task`); no robot's are a default."""

    obs_dim: int
    act_dim: int
    hidden: tuple[int, ...] = (64, 64)
    log_std_init: float = 0.0

    @classmethod
    def of_task(cls, task: Any, **architecture: Any) -> PolicyConfig:
        """The config at ``task``'s sizes (a :class:`geoadapt.tasks.Task`: ``obs_dim``, ``act_dim``), with the
        default architecture or ``architecture`` (``hidden``, ``log_std_init``)."""
        return cls(obs_dim=int(task.obs_dim), act_dim=int(task.act_dim), **architecture)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> PolicyConfig:
        return cls(
            obs_dim=int(d["obs_dim"]),
            act_dim=int(d["act_dim"]),
            hidden=tuple(int(h) for h in d["hidden"]),
            log_std_init=float(d["log_std_init"]),
        )


class RunningNorm(nn.Module):
    """Observation normaliser ``(obs - mean) / sqrt(var + eps)`` with running moments.

    ``update`` is called by the trainer on fresh batches; once training ends the moments are plain
    buffers, saved and frozen with the policy.
    """

    def __init__(self, dim: int, eps: float = 1e-8, clip: float = 10.0) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.tensor(1e-4))
        self.eps, self.clip = eps, clip

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, self.mean.shape[0]).to(self.mean.dtype)
        batch_mean, batch_var, n = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta = batch_mean - self.mean
        total = self.count + n
        self.mean += delta * n / total
        m2 = self.var * self.count + batch_var * n + delta.pow(2) * self.count * n / total
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean) / torch.sqrt(self.var + self.eps)).clamp(-self.clip, self.clip)


def init_linear_(layer: nn.Linear, gain: float, generator: torch.Generator) -> nn.Linear:
    """Seeded orthogonal initialisation of one layer (weights with ``gain``, zero bias): the one initialisation
    of every network in geoadapt, always from an explicit generator, never the global one."""
    nn.init.orthogonal_(layer.weight, gain=gain, generator=generator)
    nn.init.zeros_(layer.bias)
    return layer


def mlp(sizes: tuple[int, ...], activation: type[nn.Module] = Tanh) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers += [nn.Linear(sizes[i], sizes[i + 1]), activation()]
    return nn.Sequential(*layers)


class GaussianMLPPolicy(nn.Module):
    """Diagonal-Gaussian policy: ``obs -> norm -> tanh MLP (features) -> linear head (mean)``."""

    def __init__(self, config: PolicyConfig, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.config = config
        c = self.config
        self.obs_norm = RunningNorm(c.obs_dim)
        self.body = mlp((c.obs_dim, *c.hidden))
        self.mean_head = nn.Linear(c.hidden[-1] if c.hidden else c.obs_dim, c.act_dim)
        self.log_std = nn.Parameter(torch.full((c.act_dim,), float(c.log_std_init)))
        self.reinit_(generator if generator is not None else torch.Generator().manual_seed(0))

    def reinit_(self, generator: torch.Generator) -> GaussianMLPPolicy:
        """Draw the weights from ``generator``: orthogonal as in CleanRL, gain sqrt(2) in the body and a small
        final layer (0.01) so the initial policy is near zero-mean; zero biases."""
        for layer in self.body:
            if isinstance(layer, nn.Linear):
                init_linear_(layer, 2**0.5, generator)
        init_linear_(self.mean_head, 0.01, generator)
        return self

    @property
    def feature_dim(self) -> int:
        return self.mean_head.in_features

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        """pi_-1: all but the last layer (normalisation and hidden layers)."""
        return self.body(self.obs_norm(obs))

    def head(self, h: torch.Tensor) -> torch.Tensor:
        """The last layer: features -> action mean."""
        return self.mean_head(h)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic action (the distribution's mean)."""
        return self.head(self.features(obs))

    def distribution(self, obs: torch.Tensor) -> Independent:
        mean = self(obs)
        return Independent(Normal(mean, self.log_std.exp().expand_as(mean)), 1)

    def freeze(self) -> GaussianMLPPolicy:
        """Eval mode and no gradients: a frozen base policy."""
        self.eval()
        self.requires_grad_(False)
        return self

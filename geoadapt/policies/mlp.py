"""The Gaussian MLP policy whose structure the paper's adapters need.

``features(obs)`` is everything but the last layer (the paper's pi_-1: normalisation and the hidden layers),
``head(h)`` is the last linear layer giving the action mean, and ``distribution(obs)`` is the diagonal Gaussian
with a state-independent log std. Observation normalisation lives inside the module (as buffers), so it is saved
and frozen with the weights and an observation alignment T(s) acts on raw observations.

geoadapt's own policies (``pretrain``) use tanh and a normaliser with ``eps = 1e-8`` clipped at 10, the defaults of
:class:`PolicyConfig`. A policy imported from another tool (:mod:`geoadapt.policies.importing`) may name another
activation of :data:`ACTIVATIONS`, its normaliser's own ``eps`` and clip, or no normaliser at all (an exact
identity: no clip either).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import torch
from torch import nn
from torch.distributions import Independent, Normal

from geoadapt.kernels import Tanh

#: hidden-layer activations by name: what a manifest's ``policy.activation`` may say (geoadapt's own is ``tanh``,
#: through :mod:`geoadapt.kernels`; the others are torch's modules with their default arguments)
ACTIVATIONS: dict[str, Callable[[], nn.Module]] = {
    "tanh": Tanh,
    "relu": nn.ReLU,
    "elu": nn.ELU,
    "leaky_relu": nn.LeakyReLU,
    "silu": nn.SiLU,
    "gelu": nn.GELU,
    "sigmoid": nn.Sigmoid,
}


@dataclass(frozen=True)
class PolicyConfig:
    """Architecture of a :class:`GaussianMLPPolicy` (recorded in a base-policy manifest). The sizes are a task's
    (:meth:`of_task`); no robot's are a default. A manifest written before the activation and normaliser fields
    existed reads with their defaults, which are what those policies were built with."""

    obs_dim: int
    act_dim: int
    hidden: tuple[int, ...] = (64, 64)
    log_std_init: float = 0.0
    activation: str = "tanh"
    """the hidden layers' activation, a name of :data:`ACTIVATIONS`"""
    normalise: bool = True
    """observations go through a :class:`RunningNorm`; False: no normaliser at all (an exact identity)"""
    norm_eps: float = 1e-8
    """the normaliser's ``eps`` in ``(obs - mean) / sqrt(var + eps)``"""
    norm_clip: float | None = 10.0
    """the normaliser clips its output to ``[-norm_clip, norm_clip]`` (None: no clip)"""

    def __post_init__(self) -> None:
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation {self.activation!r} is not one of {', '.join(ACTIVATIONS)}")
        if not (self.norm_eps >= 0.0 and math.isfinite(self.norm_eps)):
            raise ValueError(f"norm_eps must be a finite number >= 0, got {self.norm_eps!r}")
        if self.norm_clip is not None and not self.norm_clip > 0.0:
            raise ValueError(f"norm_clip must be > 0 or None, got {self.norm_clip!r}")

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
        clip = d.get("norm_clip", 10.0)
        return cls(
            obs_dim=int(d["obs_dim"]),
            act_dim=int(d["act_dim"]),
            hidden=tuple(int(h) for h in d["hidden"]),
            log_std_init=float(d["log_std_init"]),
            activation=str(d.get("activation", "tanh")),
            normalise=bool(d.get("normalise", True)),
            norm_eps=float(d.get("norm_eps", 1e-8)),
            norm_clip=None if clip is None else float(clip),
        )


class RunningNorm(nn.Module):
    """Observation normaliser ``clip((obs - mean) / sqrt(var + eps), -clip, clip)`` with running moments (the form
    of Stable-Baselines3's ``VecNormalize`` too; ``clip`` None: no clip).

    ``update`` is called by the trainer on fresh batches; once training ends the moments are plain
    buffers, saved and frozen with the policy.
    """

    def __init__(self, dim: int, eps: float = 1e-8, clip: float | None = 10.0) -> None:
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
        z = (x - self.mean) / torch.sqrt(self.var + self.eps)
        return z if self.clip is None else z.clamp(-self.clip, self.clip)


class NoNorm(nn.Module):
    """No observation normaliser: the observation itself (no buffers, no clip)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x


def init_linear_(layer: nn.Linear, gain: float, generator: torch.Generator) -> nn.Linear:
    """Seeded orthogonal initialisation of one layer (weights with ``gain``, zero bias): the one initialisation
    of every network in geoadapt, always from an explicit generator, never the global one."""
    nn.init.orthogonal_(layer.weight, gain=gain, generator=generator)
    nn.init.zeros_(layer.bias)
    return layer


def mlp(sizes: tuple[int, ...], activation: Callable[[], nn.Module] = Tanh) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers += [nn.Linear(sizes[i], sizes[i + 1]), activation()]
    return nn.Sequential(*layers)


class GaussianMLPPolicy(nn.Module):
    """Diagonal-Gaussian policy: ``obs -> norm -> MLP (features) -> linear head (mean)``.

    In a store (:mod:`geoadapt.policies.store`, kind ``gaussian_mlp``) its weights file is its state dict, read with
    ``weights_only=True``."""

    kind: ClassVar[str] = "gaussian_mlp"

    def __init__(self, config: PolicyConfig, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.config = config
        c = self.config
        self.obs_norm: nn.Module = RunningNorm(c.obs_dim, c.norm_eps, c.norm_clip) if c.normalise else NoNorm()
        self.body = mlp((c.obs_dim, *c.hidden), ACTIVATIONS[c.activation])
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

    # -- in a store ------------------------------------------------------------------------------------------------
    def save_weights(self, path: Path) -> None:
        """Write the weights file of a store entry: the state dict."""
        torch.save({k: v.detach().cpu().clone() for k, v in self.state_dict().items()}, path)

    @staticmethod
    def check_config(config: dict[str, Any]) -> None:
        """``ValueError`` (or ``KeyError``, ``TypeError``) when a manifest's ``policy`` record is not a config."""
        PolicyConfig.from_dict(config)

    @classmethod
    def load_weights(cls, path: Path, config: dict[str, Any]) -> GaussianMLPPolicy:
        """The policy of a store entry: ``config`` (its manifest record) and the state dict at ``path``, read with
        ``weights_only=True``; ``ValueError`` naming the problem (unreadable, not tensors, not this config's,
        not finite)."""
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises many types for a bad file; all mean the same here
            raise ValueError(f"cannot read weights ({type(exc).__name__}: {exc})") from None
        if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
            raise ValueError("not a state dict of tensors")
        policy = cls(PolicyConfig.from_dict(config))
        try:
            policy.load_state_dict(state, strict=True)
        except RuntimeError as exc:
            first = str(exc).strip().splitlines()
            detail = " ".join(line.strip() for line in first[:3])
            raise ValueError(f"weights do not match the manifest's policy config ({detail})") from None
        if not all(torch.isfinite(v).all() for v in state.values() if v.is_floating_point()):
            raise ValueError("weights contain NaN or infinite values")
        return policy

"""TorchScript base policies: a module file from any tool, kept whole in the store and seen through the base-policy
interface.

The module (``torch.jit.save``) maps a batch of raw observations ``(n, obs_dim)`` (float32) to action means
``(n, act_dim)``. It may also expose the penultimate features the paper's action re-alignment T(h) needs, as two
methods:

* ``features(obs) -> h`` of shape ``(n, feature_dim)``: pi_-1, everything but the last layer;
* ``head(h) -> mean``: the last layer, which must be affine (``A h + b``), so that T(h) can start from it.

``log_std``: the module's own attribute of that name (a tensor of ``act_dim`` numbers) if it has one, else the spec's
``log_std`` (one number or ``act_dim``), else 0 (a std of 1). A module without ``features``/``head`` serves every
target class that does not need T(h); one that needs it is refused in one line when it is built
(:attr:`ScriptPolicy.features_missing`).

``torch.jit.load`` reads code in TorchScript (no Python) and tensors; it runs no pickled Python object, and a file
written by ``torch.save`` is not a TorchScript archive and is refused.
"""

from __future__ import annotations

import io
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import pydantic
import torch
from torch import nn
from torch.distributions import Independent, Normal

from geoadapt.policies.mlp import NoNorm
from geoadapt.policies.sources import (
    Imported,
    ReadContext,
    Source,
    SourceError,
    SourceOptions,
    one_line,
    read_bytes,
    sha256_bytes,
)

FEATURES_METHOD = "features"
HEAD_METHOD = "head"
LOG_STD_ATTRIBUTE = "log_std"
DEFAULT_LOG_STD = 0.0
#: how close ``head`` must be to the affine map measured from it, and ``head(features(obs))`` to ``forward(obs)``
AFFINE_TOLERANCE = 1e-4
PROBE_ROWS = 64


@dataclass(frozen=True)
class ScriptConfig:
    """What the manifest records of a TorchScript policy (its kind is ``torchscript``)."""

    obs_dim: int
    act_dim: int
    log_std: tuple[float, ...]
    log_std_from: str  # "module", "spec" or "default"
    feature_dim: int | None  # None: the module exposes no features(obs) / head(h)

    def to_dict(self) -> dict[str, Any]:
        return {"obs_dim": self.obs_dim, "act_dim": self.act_dim, "log_std": list(self.log_std),
                "log_std_from": self.log_std_from, "feature_dim": self.feature_dim}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ScriptConfig:
        log_std = tuple(float(v) for v in d["log_std"])
        feature_dim = d["feature_dim"]
        config = cls(obs_dim=int(d["obs_dim"]), act_dim=int(d["act_dim"]), log_std=log_std,
                     log_std_from=str(d["log_std_from"]), feature_dim=None if feature_dim is None else int(feature_dim))
        if len(log_std) != config.act_dim or not all(math.isfinite(v) for v in log_std):
            raise ValueError(f"log_std must be act_dim ({config.act_dim}) finite numbers, got {list(log_std)}")
        return config


def _jit_load(data: bytes) -> torch.jit.ScriptModule:
    """The TorchScript module in ``data`` (torch marks ``torch.jit`` as deprecated; it is still the one portable
    format of a module with its code, so the warning is not passed on); ``ValueError`` if it is not one."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            return torch.jit.load(io.BytesIO(data), map_location="cpu")
    except Exception as exc:  # torch raises RuntimeError and others for a file that is not an archive
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"not a TorchScript module (save one with torch.jit.save; {detail[:200]})") from None


def _measured_head(module: torch.jit.ScriptModule, feature_dim: int, act_dim: int) -> nn.Linear:
    """The affine map ``head`` computes, measured: ``b = head(0)``, column ``i`` of ``A`` is ``head(e_i) - b``."""
    with torch.no_grad():
        probe = torch.cat([torch.zeros(1, feature_dim), torch.eye(feature_dim)])
        out = getattr(module, HEAD_METHOD)(probe)
        if tuple(out.shape) != (feature_dim + 1, act_dim):
            raise ValueError(f"{HEAD_METHOD}(h) gives shape {tuple(out.shape)} for {feature_dim + 1} rows, expected "
                             f"({feature_dim + 1}, {act_dim})")
        layer = nn.Linear(feature_dim, act_dim)
        layer.bias.copy_(out[0])
        layer.weight.copy_((out[1:] - out[0]).T)
    return layer


class ScriptPolicy(nn.Module):
    """A TorchScript module as a frozen base policy (module docstring): identity ``obs_norm`` (the module takes raw
    observations), ``log_std`` from :class:`ScriptConfig`, ``features`` / ``head`` where the module has them
    (``head`` is the measured affine map, so ``mean_head.weight`` / ``bias`` are what T(h) starts from).

    It pickles as its file's bytes (Ray and worker processes get it as any other base) and is written into a store
    byte for byte as it came."""

    kind: ClassVar[str] = "torchscript"

    def __init__(self, data: bytes, config: ScriptConfig, label: str = "TorchScript module") -> None:
        super().__init__()
        self.config = config
        self.label = label
        self._data = bytes(data)
        self.module = _jit_load(self._data)
        self.obs_norm = NoNorm()
        self.log_std = nn.Parameter(torch.tensor(config.log_std, dtype=torch.float32))
        if config.feature_dim is not None:
            self.mean_head = _measured_head(self.module, config.feature_dim, config.act_dim)

    def __reduce__(self):
        return (_restore, (self._data, self.config.to_dict(), self.label, not any(p.requires_grad
                                                                                  for p in self.parameters())))

    @property
    def features_missing(self) -> str | None:
        """Why this base cannot give pi_-1 (None: it can): what a target class that needs it reports."""
        if self.config.feature_dim is not None:
            return None
        return f"{self.label} has no {FEATURES_METHOD}(obs) and {HEAD_METHOD}(h) methods"

    @property
    def feature_dim(self) -> int:
        if self.config.feature_dim is None:
            raise ValueError(self.features_missing)
        return self.config.feature_dim

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        """pi_-1: the module's ``features(obs)``."""
        if self.config.feature_dim is None:
            raise ValueError(self.features_missing)
        return getattr(self.module, FEATURES_METHOD)(obs)

    def head(self, h: torch.Tensor) -> torch.Tensor:
        """The last layer, as the affine map measured from the module's ``head``."""
        return self.mean_head(h)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The module's action mean."""
        return self.module(obs)

    def distribution(self, obs: torch.Tensor) -> Independent:
        mean = self(obs)
        return Independent(Normal(mean, self.log_std.exp().expand_as(mean)), 1)

    def freeze(self) -> ScriptPolicy:
        """Eval mode and no gradients (the module's parameters too)."""
        self.eval()
        self.requires_grad_(False)
        return self

    # -- in a store ------------------------------------------------------------------------------------------------
    def save_weights(self, path: Path) -> None:
        """The module file, byte for byte as it was read."""
        path.write_bytes(self._data)

    @staticmethod
    def check_config(config: dict[str, Any]) -> None:
        ScriptConfig.from_dict(config)

    @classmethod
    def load_weights(cls, path: Path, config: dict[str, Any]) -> ScriptPolicy:
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise ValueError(f"cannot read ({exc.strerror or exc})") from None
        return cls(data, ScriptConfig.from_dict(config), label=f"TorchScript module {path.name}")


def _restore(data: bytes, config: dict[str, Any], label: str, frozen: bool) -> ScriptPolicy:
    policy = ScriptPolicy(data, ScriptConfig.from_dict(config), label)
    return policy.freeze() if frozen else policy


# -- the source reader --------------------------------------------------------------------------------------------
class ScriptOptions(SourceOptions):
    """A TorchScript entry's options."""

    log_std: pydantic.FiniteFloat | list[pydantic.FiniteFloat] | None = None
    """the action log std for a module that has no ``log_std`` attribute: one number or act_dim (default 0)"""


def _probe_obs(obs_dim: int) -> torch.Tensor:
    """Observations to check the module on: seeded, of the scale of positions and velocities."""
    return torch.randn((PROBE_ROWS, obs_dim), generator=torch.Generator().manual_seed(0)) * 10.0


def _check_output(out: Any, what: str, rows: int, width: int | None) -> torch.Tensor:
    if not isinstance(out, torch.Tensor) or out.dtype != torch.float32 or out.dim() != 2 or out.shape[0] != rows \
            or (width is not None and out.shape[1] != width):
        shape = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
        dtype = f" {out.dtype}" if isinstance(out, torch.Tensor) else ""
        expected = f"({rows}, {width if width is not None else 'n'}) float32"
        raise ValueError(f"{what} gives {shape}{dtype} for a batch of {rows} observations, expected {expected}")
    if not torch.isfinite(out).all():
        raise ValueError(f"{what} gives NaN or infinite values")
    return out


def _log_std(module: torch.jit.ScriptModule, options: ScriptOptions, act_dim: int) -> tuple[tuple[float, ...], str]:
    own = getattr(module, LOG_STD_ATTRIBUTE, None)
    if own is not None:
        if options.log_std is not None:
            raise ValueError(f"the module has its own {LOG_STD_ATTRIBUTE}; give log_std only for a module without one")
        if not isinstance(own, torch.Tensor) or own.numel() != act_dim or not torch.isfinite(own).all():
            raise ValueError(f"its {LOG_STD_ATTRIBUTE} must be {act_dim} finite numbers")
        return tuple(float(v) for v in own.detach().reshape(-1)), "module"
    if options.log_std is None:
        return (DEFAULT_LOG_STD,) * act_dim, "default"
    values = [options.log_std] * act_dim if isinstance(options.log_std, float) else list(options.log_std)
    if len(values) != act_dim:
        raise ValueError(f"log_std: {len(values)} numbers, the task's actions have {act_dim}")
    return tuple(float(v) for v in values), "spec"


def _feature_dim(module: torch.jit.ScriptModule, obs: torch.Tensor, mean: torch.Tensor) -> int | None:
    """The width of ``features(obs)`` where the module has ``features`` and an affine ``head`` composing to its
    ``forward``; None where it has neither; ``ValueError`` for one without the other or a head that is not that."""
    has = [hasattr(module, FEATURES_METHOD), hasattr(module, HEAD_METHOD)]
    if not any(has):
        return None
    if not all(has):
        missing = HEAD_METHOD if has[0] else FEATURES_METHOD
        raise ValueError(f"it has {FEATURES_METHOD if has[0] else HEAD_METHOD}() but no {missing}(): give both or "
                         "neither")
    with torch.no_grad():
        h = _check_output(getattr(module, FEATURES_METHOD)(obs), f"{FEATURES_METHOD}(obs)", len(obs), None)
        head = _measured_head(module, h.shape[1], mean.shape[1])
        direct = _check_output(getattr(module, HEAD_METHOD)(h), f"{HEAD_METHOD}(h)", len(obs), mean.shape[1])
    scale = 1.0 + direct.abs().max().item()
    if (head(h) - direct).abs().max().item() > AFFINE_TOLERANCE * scale:
        raise ValueError(f"{HEAD_METHOD}(h) is not affine (T(h) starts from the last layer A h + b)")
    if (direct - mean).abs().max().item() > AFFINE_TOLERANCE * scale:
        raise ValueError(f"{HEAD_METHOD}({FEATURES_METHOD}(obs)) differs from forward(obs)")
    return int(h.shape[1])


def read_torchscript(path: Path, options: ScriptOptions, context: ReadContext) -> Imported:
    """A TorchScript module file as a :class:`ScriptPolicy` of the context's task, checked on a probe batch."""
    task = context.task
    data = read_bytes(path, "torchscript")
    try:
        module = _jit_load(data)
        obs = _probe_obs(task.obs_dim)
        with torch.no_grad():
            mean = _check_output(module(obs), "forward(obs)", len(obs), task.act_dim)
        feature_dim = _feature_dim(module, obs, mean)
        log_std, log_std_from = _log_std(module, options, task.act_dim)
    except (ValueError, RuntimeError, TypeError, torch.jit.Error) as exc:  # the module's own code failed on the probe
        raise SourceError(f"torchscript {path}: {one_line(exc, 300)}") from None
    config = ScriptConfig(obs_dim=task.obs_dim, act_dim=task.act_dim, log_std=log_std, log_std_from=log_std_from,
                          feature_dim=feature_dim)
    policy = ScriptPolicy(data, config, label=f"TorchScript module {path.name}").freeze()
    record = {"kind": "torchscript", "file": path.name, "sha256": sha256_bytes(data),
              "features": feature_dim is not None, "log_std_from": log_std_from, "normalisation": None}
    return Imported(policy=policy, record=record)


SOURCE = Source(key="torchscript", options=ScriptOptions, read=read_torchscript,
                description="a TorchScript module mapping observations to action means")

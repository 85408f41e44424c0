"""Stable-Baselines3 PPO and A2C ``MlpPolicy`` zips as Gaussian MLP base policies, read without SB3 and without
unpickling.

An SB3 zip (``model.save``) holds ``data`` (JSON; objects it could not write as JSON are cloudpickles, with their
first-level fields beside them as text) and ``policy.pth`` (the policy's state dict). This reader takes:

* ``policy.pth`` with ``torch.load(weights_only=True)``: the layers of ``mlp_extractor.policy_net`` (Linear and the
  activation alternating), ``action_net`` (the mean) and ``log_std``; the value network is not read. The hidden
  sizes (net_arch) come from the layers' shapes, checked against ``data``'s readable ``policy_kwargs.net_arch``.
* from ``data``, only readable fields: the policy class (``ActorCriticPolicy``, the MlpPolicy of PPO and A2C), the
  algorithm (PPO's settings have ``clip_range``, A2C's not), ``use_sde``, the observation and action spaces' shapes
  and the action bounds, and ``policy_kwargs``' readable fields.
* the activation: the spec's ``activation`` if given, else the readable ``activation_fn`` in ``policy_kwargs``, else
  SB3's default for the algorithm (tanh for PPO and A2C). A spec that contradicts the zip is refused.
* the observation normalisation, from the spec's ``obs_norm`` (:mod:`geoadapt.policies.sb3_norm`).

Mapped onto :class:`~geoadapt.policies.mlp.GaussianMLPPolicy`: ``obs_norm`` (VecNormalize's statistics or none) ->
``body`` (policy_net) -> ``mean_head`` (action_net), ``log_std``. Everything else is refused in one line: gSDE
(``use_sde``), a squashed output, a features extractor other than Flatten, another policy class, a shape that is
not the task's, action bounds that are not the task's (SB3's ``predict`` clips to them, the env to the task's).
"""

from __future__ import annotations

import io
import json
import re
import zipfile
from pathlib import Path
from typing import Any, Literal

import torch

from geoadapt.policies.mlp import ACTIVATIONS, GaussianMLPPolicy, PolicyConfig
from geoadapt.policies.sb3_norm import ObsNorm, read_obs_norm
from geoadapt.policies.sources import (
    MAX_FILE_BYTES,
    Imported,
    ReadContext,
    Source,
    SourceError,
    SourceOptions,
    read_bytes,
    sha256_bytes,
)

#: SB3's class for the MlpPolicy of PPO and A2C, and its default activation (``nn.Tanh``) for each algorithm
POLICY_CLASS = "ActorCriticPolicy"
DEFAULT_ACTIVATION = {"PPO": "tanh", "A2C": "tanh"}
#: ``str(cls)`` of torch's activation modules, as ``data`` writes ``policy_kwargs.activation_fn``
TORCH_ACTIVATIONS = {
    "tanh": "Tanh", "relu": "ReLU", "elu": "ELU", "leaky_relu": "LeakyReLU", "silu": "SiLU", "gelu": "GELU",
    "sigmoid": "Sigmoid",
}
#: policy_kwargs that do not change the deterministic action of a Flatten-extractor MlpPolicy (or that are checked)
_HARMLESS_KWARGS = {"net_arch", "activation_fn", "ortho_init", "log_std_init", "optimizer_class", "optimizer_kwargs",
                    "normalize_images", "share_features_extractor", "features_extractor_class",
                    "features_extractor_kwargs", "squash_output", "use_expln", "full_std"}
_POLICY_KEY = re.compile(r"^mlp_extractor\.policy_net\.(\d+)\.(weight|bias)$")
_IGNORED_KEY = re.compile(r"^(mlp_extractor\.value_net\.\d+\.(weight|bias)|value_net\.(weight|bias))$")
_READ_KEYS = {"action_net.weight", "action_net.bias", "log_std"}


class SB3Options(SourceOptions):
    """An SB3 entry's options."""

    obs_norm: str | None = None
    """the VecNormalize statistics, an npz of ``mean``, ``var``, ``clip``, ``epsilon`` (relative to the spec); none:
    the policy saw raw observations"""
    activation: Literal[tuple(ACTIVATIONS)] | None = None  # type: ignore[valid-type]
    """the hidden layers' activation where the zip does not say it readably (default: SB3's for the algorithm)"""


# -- the zip ------------------------------------------------------------------------------------------------------
def _check_complete(raw: bytes, label: str) -> None:
    """The zip's end-of-directory record ends the file. ``zipfile`` would take any such record in the last 64 KiB, and
    the tensor files inside an SB3 zip are zips too: a truncated SB3 zip would open as the inner one."""
    pos = raw.rfind(b"PK\x05\x06", max(0, len(raw) - (1 << 16) - 22))
    if pos < 0 or len(raw) - pos < 22 or pos + 22 + int.from_bytes(raw[pos + 20:pos + 22], "little") != len(raw):
        raise SourceError(f"{label}: not a readable zip (truncated or corrupt: its directory does not end the file)")


def _members(raw: bytes, label: str) -> dict[str, bytes]:
    """``data``, ``policy.pth`` and the version file of the zip ``raw``; ``SourceError`` for a file that is not a
    complete zip or lacks one of the first two."""
    _check_complete(raw, label)
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as zf:
            names = set(zf.namelist())
            for needed in ("data", "policy.pth"):
                if needed not in names:
                    raise SourceError(f"{label}: no '{needed}' in the zip (not a Stable-Baselines3 model.save file)")
            out = {}
            for name in ("data", "policy.pth", "_stable_baselines3_version"):
                if name in names:
                    if zf.getinfo(name).file_size > MAX_FILE_BYTES:
                        raise SourceError(f"{label}: zip member '{name}' expands past {MAX_FILE_BYTES} bytes")
                    out[name] = zf.read(name)
            return out
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, OSError, ValueError, NotImplementedError) as exc:
        raise SourceError(f"{label}: not a readable zip (truncated or corrupt: {exc})") from None


def _data(raw: bytes, label: str) -> dict[str, Any]:
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SourceError(f"{label}: 'data' is not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise SourceError(f"{label}: 'data' is not a JSON object")
    return data


def _state(raw: bytes, label: str) -> dict[str, torch.Tensor]:
    """``policy.pth`` read with ``weights_only=True``: a file carrying any other Python object is refused unread."""
    try:
        state = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises UnpicklingError, RuntimeError, ... for a hostile or broken file
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SourceError(f"{label}: policy.pth refused: not plain tensors ({type(exc).__name__}: "
                          f"{detail[:200]})") from None
    if not isinstance(state, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                              for k, v in state.items()):
        raise SourceError(f"{label}: policy.pth is not a state dict of tensors")
    return state


# -- what data says -----------------------------------------------------------------------------------------------
def _readable(data: dict[str, Any], key: str) -> dict[str, Any]:
    """``data[key]`` as a mapping of its readable fields (a plain JSON object, or a pickled one's text beside)."""
    value = data.get(key)
    return value if isinstance(value, dict) else {}


def _policy_class(data: dict[str, Any], label: str) -> str:
    init = str(_readable(data, "policy_class").get("__init__", ""))
    match = re.match(r"<function (\w+)\.__init__", init)
    if match is None:
        raise SourceError(f"{label}: data names no readable policy class")
    if match.group(1) != POLICY_CLASS:
        raise SourceError(f"{label}: policy class {match.group(1)} is not supported (only {POLICY_CLASS}, the "
                          "MlpPolicy of PPO and A2C)")
    return match.group(1)


def _algorithm(data: dict[str, Any], label: str) -> str:
    if "clip_range" in data and "n_epochs" in data:
        return "PPO"
    if not {"clip_range", "n_epochs", "target_kl"} & set(data) and "n_steps" in data:
        return "A2C"
    raise SourceError(f"{label}: an {POLICY_CLASS} of an algorithm other than PPO or A2C")


def _space(data: dict[str, Any], key: str, dim: int, label: str) -> dict[str, Any]:
    space = _readable(data, key)
    kind = str(space.get(":type:", ""))
    if not kind.endswith(".Box'>"):
        raise SourceError(f"{label}: {key} is {kind or 'unreadable'}, not a Box")
    shape = space.get("_shape")
    if shape != [dim]:
        raise SourceError(f"{label}: {key} has shape {shape}, the task's is [{dim}]")
    return space


def _numbers(text: Any, dim: int) -> list[float] | None:
    """A bound as ``str(np.ndarray)`` or a scalar's text, as ``dim`` numbers (None: not readable)."""
    if isinstance(text, int | float):
        return [float(text)] * dim
    try:
        values = [float(v) for v in str(text).strip("[] \n").split()]
    except ValueError:
        return None
    return values * dim if len(values) == 1 else values if len(values) == dim else None


def _check_action_bounds(space: dict[str, Any], task: Any, label: str) -> None:
    low, high = (_numbers(space.get(k), task.act_dim) for k in ("low", "high"))
    want_low, want_high = (list(b) for b in task.action_bounds)
    if low is None or high is None:
        raise SourceError(f"{label}: action_space bounds are not readable")
    if any(abs(a - b) > 1e-6 for a, b in zip(low + high, want_low + want_high, strict=True)):
        raise SourceError(f"{label}: action_space bounds low {low} high {high} are not the task's (low {want_low} "
                          f"high {want_high}): SB3 clips actions to its bounds, the env to the task's")


def _check_kwargs(kwargs: dict[str, Any], label: str) -> None:
    for key in kwargs:
        if not key.startswith(":") and key not in _HARMLESS_KWARGS:
            raise SourceError(f"{label}: policy_kwargs.{key} is not understood by this importer")
    if kwargs.get("squash_output") not in (None, False, "False"):
        raise SourceError(f"{label}: policy_kwargs.squash_output: a squashed output is not supported")
    extractor = str(kwargs.get("features_extractor_class", "FlattenExtractor'>"))
    if not extractor.endswith(".FlattenExtractor'>") and extractor != "FlattenExtractor'>":
        raise SourceError(f"{label}: policy_kwargs.features_extractor_class {extractor}: only FlattenExtractor")


def _zip_net_arch(kwargs: dict[str, Any], label: str) -> list[int] | None:
    """The policy's hidden sizes as ``policy_kwargs.net_arch`` says them (None: not given)."""
    arch = kwargs.get("net_arch")
    if arch is None:
        return None
    if isinstance(arch, dict) and isinstance(arch.get("pi"), list):
        arch = arch["pi"]
    if isinstance(arch, list) and all(isinstance(v, int) and not isinstance(v, bool) for v in arch):
        return list(arch)
    raise SourceError(f"{label}: policy_kwargs.net_arch {arch!r} is not supported (a list of sizes or "
                      "{'pi': [...], 'vf': [...]})")


def _activation(kwargs: dict[str, Any], options: SB3Options, algorithm: str, label: str) -> tuple[str, str]:
    """(activation name, where it came from: "zip", "spec" or "default")."""
    text = kwargs.get("activation_fn")
    in_zip = None
    if text is not None:
        match = re.fullmatch(r"<class 'torch\.nn\.modules\.activation\.(\w+)'>", str(text))
        names = {v: k for k, v in TORCH_ACTIVATIONS.items()}
        in_zip = names.get(match.group(1)) if match else None
        if in_zip is None and options.activation is None:
            raise SourceError(f"{label}: policy_kwargs.activation_fn {text} is not one of torch's "
                              f"{', '.join(TORCH_ACTIVATIONS.values())}; name it in the spec's 'activation' if it "
                              "computes one of them")
    if options.activation is not None:
        if in_zip is not None and in_zip != options.activation:
            raise SourceError(f"{label}: the spec's activation {options.activation} contradicts the zip's "
                              f"activation_fn {text}")
        return options.activation, "spec"
    if in_zip is not None:
        return in_zip, "zip"
    return DEFAULT_ACTIVATION[algorithm], "default"


# -- the weights --------------------------------------------------------------------------------------------------
def _layers(state: dict[str, torch.Tensor], obs_dim: int, act_dim: int, label: str) -> tuple[list[int], dict]:
    """(hidden sizes from the shapes, the policy's state dict in GaussianMLPPolicy's names) from SB3's."""
    for key in state:
        if not (_POLICY_KEY.match(key) or _IGNORED_KEY.match(key) or key in _READ_KEYS):
            raise SourceError(f"{label}: policy.pth has '{key}', which a Flatten-extractor MlpPolicy without gSDE "
                              "does not (not supported)")
    for key in _READ_KEYS:
        if key not in state:
            raise SourceError(f"{label}: policy.pth lacks '{key}'")
    indices = sorted({int(m.group(1)) for k in state if (m := _POLICY_KEY.match(k))})
    if indices != list(range(0, 2 * len(indices), 2)):
        raise SourceError(f"{label}: policy_net layers at {indices}: expected Linear layers at 0, 2, 4, ...")
    out: dict[str, torch.Tensor] = {}
    hidden, width = [], obs_dim
    for i in indices:
        weight, bias = (state.get(f"mlp_extractor.policy_net.{i}.{part}") for part in ("weight", "bias"))
        if weight is None or bias is None or weight.dim() != 2 or weight.shape[1] != width \
                or tuple(bias.shape) != (weight.shape[0],):
            raise SourceError(f"{label}: policy_net.{i} does not take {width} inputs as a Linear layer")
        out[f"body.{i}.weight"], out[f"body.{i}.bias"] = weight, bias
        width = int(weight.shape[0])
        hidden.append(width)
    shapes = {"action_net.weight": (act_dim, width), "action_net.bias": (act_dim,), "log_std": (act_dim,)}
    for key, shape in shapes.items():
        if tuple(state[key].shape) != shape:
            raise SourceError(f"{label}: policy.pth {key} has shape {tuple(state[key].shape)}, expected {shape}")
    out["mean_head.weight"], out["mean_head.bias"] = state["action_net.weight"], state["action_net.bias"]
    out["log_std"] = state["log_std"]
    for key, value in out.items():
        if not value.is_floating_point() or not torch.isfinite(value).all():
            raise SourceError(f"{label}: policy.pth has NaN, infinite or non-float values ({_sb3_name(key)})")
    return hidden, {k: v.to(torch.float32) for k, v in out.items()}


def _sb3_name(key: str) -> str:
    head, _, rest = key.partition(".")
    return {"body": f"mlp_extractor.policy_net.{rest}", "mean_head": f"action_net.{rest}"}.get(head, key)


def _policy(hidden: list[int], weights: dict, activation: str, norm: ObsNorm | None, task: Any) -> GaussianMLPPolicy:
    config = PolicyConfig(obs_dim=task.obs_dim, act_dim=task.act_dim, hidden=tuple(hidden), activation=activation,
                          normalise=norm is not None, norm_eps=norm.epsilon if norm else 1e-8,
                          norm_clip=norm.clip if norm else None)
    policy = GaussianMLPPolicy(config)
    state = dict(weights)
    if norm is not None:
        state.update({"obs_norm.mean": torch.as_tensor(norm.mean, dtype=torch.float32),
                      "obs_norm.var": torch.as_tensor(norm.var, dtype=torch.float32),
                      "obs_norm.count": torch.tensor(float(norm.count), dtype=torch.float32)})
    policy.load_state_dict(state, strict=True)
    return policy.freeze()


def read_sb3(path: Path, options: SB3Options, context: ReadContext) -> Imported:
    """An SB3 PPO or A2C MlpPolicy zip (and its normaliser) as a frozen Gaussian MLP policy of the context's task."""
    task, label = context.task, f"sb3 {path}"
    raw = read_bytes(path, "sb3")
    members = _members(raw, label)
    data = _data(members["data"], label)
    policy_class = _policy_class(data, label)
    algorithm = _algorithm(data, label)
    if data.get("use_sde") is True:
        raise SourceError(f"{label}: trained with gSDE (use_sde), whose action noise is state-dependent: not "
                          "supported")
    _space(data, "observation_space", task.obs_dim, label)
    _check_action_bounds(_space(data, "action_space", task.act_dim, label), task, label)
    kwargs = _readable(data, "policy_kwargs")
    _check_kwargs(kwargs, label)
    activation, activation_from = _activation(kwargs, options, algorithm, label)
    hidden, weights = _layers(_state(members["policy.pth"], label), task.obs_dim, task.act_dim, label)
    in_zip = _zip_net_arch(kwargs, label)
    if in_zip is not None and in_zip != hidden:
        raise SourceError(f"{label}: policy.pth's layers {hidden} are not policy_kwargs.net_arch {in_zip}")
    norm = read_obs_norm(options.obs_norm, task.obs_dim, context) if options.obs_norm is not None else None
    policy = _policy(hidden, weights, activation, norm, task)
    version = members.get("_stable_baselines3_version", b"").decode("utf-8", "replace").strip()[:40]
    record = {"kind": "sb3", "file": path.name, "sha256": sha256_bytes(raw),
              "algorithm": algorithm, "policy_class": policy_class, "sb3_version": version or None,
              "net_arch": hidden, "activation": activation, "activation_from": activation_from,
              "normalisation": norm.record() if norm is not None else None}
    steps, seed = data.get("num_timesteps"), data.get("seed")
    return Imported(policy=policy, record=record, env_steps=steps if isinstance(steps, int) else 0,
                    seed=seed if isinstance(seed, int) and not isinstance(seed, bool) else 0)


SOURCE = Source(key="sb3", options=SB3Options, read=read_sb3,
                description="a Stable-Baselines3 PPO or A2C MlpPolicy zip (model.save)")

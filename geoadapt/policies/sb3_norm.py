"""The observation normalisation of a Stable-Baselines3 policy: VecNormalize's statistics.

VecNormalize normalises ``clip((obs - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)`` with ``mean`` and ``var``
from ``obs_rms``, the form of :class:`geoadapt.policies.mlp.RunningNorm`. SB3 saves them only as a pickle
(``VecNormalize.save``), so the spec's ``obs_norm`` names an npz of four arrays, made from a VecNormalize in three
lines (docs/bring_your_own.md)::

    import numpy as np
    venv = VecNormalize.load("vecnormalize.pkl", venv)
    np.savez("obs_norm.npz", mean=venv.obs_rms.mean, var=venv.obs_rms.var, clip=venv.clip_obs, epsilon=venv.epsilon)

read with ``np.load(allow_pickle=False)`` (``count`` may be there too). A ``.pkl`` is read only when the user gives
``--unpickle``, and then by an unpickler that rebuilds nothing but what a VecNormalize file holds (VecNormalize,
RunningMeanStd and Box as plain records, numpy arrays and scalars): any other object in the file is refused before
it is built, so even then no code of the file's choosing runs, and SB3 need not be installed.
"""

from __future__ import annotations

import io
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from geoadapt.policies.sources import ReadContext, SourceError, read_bytes, sha256_bytes

NPZ_ARRAYS = ("mean", "var", "clip", "epsilon")
OPTIONAL_ARRAYS = ("count",)


@dataclass(frozen=True)
class ObsNorm:
    """VecNormalize's observation statistics, checked: ``mean`` and ``var`` (>= 0) of the task's size, ``clip`` > 0,
    ``epsilon`` >= 0, all finite."""

    mean: np.ndarray
    var: np.ndarray
    clip: float
    epsilon: float
    count: float
    file: str
    sha256: str

    def record(self) -> dict[str, Any]:
        """What the manifest's ``source.normalisation`` records."""
        return {"file": self.file, "sha256": self.sha256, "form": "clip((obs - mean) / sqrt(var + epsilon), -clip, "
                "clip)", "clip": self.clip, "epsilon": self.epsilon}


def _checked(values: dict[str, Any], obs_dim: int, path: Path, raw: bytes) -> ObsNorm:
    label = f"obs_norm {path}"
    arrays: dict[str, np.ndarray] = {}
    for key in (*NPZ_ARRAYS, *OPTIONAL_ARRAYS):
        if key not in values:
            if key in OPTIONAL_ARRAYS:
                continue
            raise SourceError(f"{label}: no '{key}' (an obs_norm npz holds {', '.join(NPZ_ARRAYS)})")
        array = np.asarray(values[key])
        if array.dtype.kind not in "fiu":
            raise SourceError(f"{label}: '{key}' is {array.dtype}, not numbers")
        arrays[key] = array.astype(np.float64)
        if not np.isfinite(arrays[key]).all():
            raise SourceError(f"{label}: '{key}' has NaN or infinite values")
    for key in ("mean", "var"):
        if arrays[key].shape != (obs_dim,):
            raise SourceError(f"{label}: '{key}' has shape {arrays[key].shape}, the task's observations have "
                              f"({obs_dim},)")
    for key in ("clip", "epsilon", *[k for k in OPTIONAL_ARRAYS if k in arrays]):
        if arrays[key].size != 1:
            raise SourceError(f"{label}: '{key}' must be one number, has shape {arrays[key].shape}")
    clip, epsilon = float(arrays["clip"].reshape(())), float(arrays["epsilon"].reshape(()))
    if (arrays["var"] < 0).any():
        raise SourceError(f"{label}: 'var' has negative values")
    if not clip > 0 or not epsilon >= 0:
        raise SourceError(f"{label}: 'clip' must be > 0 and 'epsilon' >= 0 (got {clip}, {epsilon})")
    count = float(arrays["count"].reshape(())) if "count" in arrays else 1.0
    return ObsNorm(mean=arrays["mean"], var=arrays["var"], clip=clip, epsilon=epsilon, count=count, file=path.name,
                   sha256=sha256_bytes(raw))


def _npz(raw: bytes, path: Path) -> dict[str, Any]:
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
            unknown = [k for k in npz.files if k not in (*NPZ_ARRAYS, *OPTIONAL_ARRAYS)]
            if unknown:
                raise SourceError(f"obs_norm {path}: unknown array '{unknown[0]}' (an obs_norm npz holds "
                                  f"{', '.join(NPZ_ARRAYS)} and optionally count)")
            return {k: npz[k] for k in npz.files}
    except SourceError:
        raise
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:  # ValueError: an object array (a pickle)
        raise SourceError(f"obs_norm {path}: not a readable npz of numbers ({exc})") from None


# -- the opt-in pickle ---------------------------------------------------------------------------------------------
class _Record:
    """What the VecNormalize unpickler builds for SB3's and Gymnasium's classes: their attributes and nothing else."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def __setstate__(self, state: Any) -> None:
        parts = state if isinstance(state, tuple) else (state,)  # (dict, slots), or a random generator's own tuple
        for part in parts:
            if isinstance(part, dict):
                self.__dict__.update(part)


_RECORDS = {
    ("stable_baselines3.common.vec_env.vec_normalize", "VecNormalize"),
    ("stable_baselines3.common.running_mean_std", "RunningMeanStd"),
    ("gymnasium.spaces.box", "Box"),
}
_MULTIARRAY = getattr(np, "_core", None) or np.core  # numpy 2 names it _core; a pickle may say either
_NUMPY = {
    ("numpy", "dtype"): np.dtype,
    ("numpy", "ndarray"): np.ndarray,
    **{(f"numpy.{core}.multiarray", name): getattr(_MULTIARRAY.multiarray, name)
       for core in ("_core", "core") for name in ("_reconstruct", "scalar")},
}


class _VecNormalizeUnpickler(pickle.Unpickler):
    """Rebuilds only a VecNormalize file's objects (module docstring); any other global is refused unbuilt."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _RECORDS or module.startswith("numpy.random."):  # an unused Box's random generator
            return _Record
        if (module, name) in _NUMPY:
            return _NUMPY[(module, name)]
        raise pickle.UnpicklingError(f"it holds {module}.{name}, which a VecNormalize file does not")


def _vecnormalize(raw: bytes, path: Path, context: ReadContext) -> dict[str, Any]:
    label = f"obs_norm {path}"
    if not context.unpickle:
        raise SourceError(f"{label}: a pickle; reading it means unpickling: give --unpickle to allow it, or turn it "
                          "into an npz of mean, var, clip, epsilon (docs/bring_your_own.md)")
    try:
        venv = _VecNormalizeUnpickler(io.BytesIO(raw)).load()
    except Exception as exc:  # a hostile or broken pickle raises anything; all mean "refused"
        raise SourceError(f"{label}: refused ({type(exc).__name__}: {str(exc)[:200]})") from None
    rms = getattr(venv, "obs_rms", None)
    if not isinstance(venv, _Record) or not isinstance(rms, _Record):
        raise SourceError(f"{label}: not a VecNormalize with observation statistics (obs_rms)")
    if getattr(venv, "norm_obs", True) is False:
        raise SourceError(f"{label}: this VecNormalize does not normalise observations (norm_obs=False): leave "
                          "obs_norm out")
    return {"mean": getattr(rms, "mean", None), "var": getattr(rms, "var", None), "count": getattr(rms, "count", 1.0),
            "clip": getattr(venv, "clip_obs", None), "epsilon": getattr(venv, "epsilon", None)}


def read_obs_norm(value: str, obs_dim: int, context: ReadContext) -> ObsNorm:
    """The statistics the spec's ``obs_norm`` names (an npz; a VecNormalize pickle only with ``--unpickle``)."""
    path = context.path(value, "obs_norm")
    raw = read_bytes(path, "obs_norm")
    values = _vecnormalize(raw, path, context) if path.suffix == ".pkl" else _npz(raw, path)
    if any(v is None for v in values.values()):
        missing = [k for k, v in values.items() if v is None]
        raise SourceError(f"obs_norm {path}: no {missing[0]}")
    return _checked(values, obs_dim, path, raw)


__all__ = ["NPZ_ARRAYS", "ObsNorm", "read_obs_norm"]

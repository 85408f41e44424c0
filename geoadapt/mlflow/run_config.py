"""A trial run's config in MLflow: the flat params a user filters and groups by, and the same config once as JSON
(the run's ``run_config`` param), which the report reads back. The encoding and its decoding live here alone.

The params are the config flattened (:func:`flatten_params`: nested dicts as ``env.friction``, lists joined by
commas); ``run_config`` is the config itself as compact JSON, with its JSON types (a goal stays a list, None stays
null). MLflow caps a param at :data:`PARAM_LIMIT` characters: a config whose JSON is longer is not logged as JSON,
and a reader falls back to the flat params, as it does for runs logged before ``run_config`` existed.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

#: The param that holds a trial run's config as JSON.
RUN_CONFIG_PARAM = "run_config"
#: MLflow's limit on a param value's length.
PARAM_LIMIT = 6000


def flatten_params(config: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Every config field as an MLflow param; nested dicts (``optim``) as ``optim.lr``."""
    out: dict[str, str] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            if not value:
                out[name] = "{}"
            out.update(flatten_params(value, f"{name}."))
        elif isinstance(value, (tuple, list)):
            out[name] = ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)
        else:
            out[name] = str(value)
    return out


def encode_run_config(config: Mapping[str, Any]) -> str | None:
    """``config`` as the ``run_config`` param's value; None when it would not fit in a param."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"), default=str)
    return text if len(text) <= PARAM_LIMIT else None


def decode_run_config(params: Mapping[str, str]) -> dict[str, Any] | None:
    """The config a run's params hold as JSON (None: the run has none, or it is not a JSON object)."""
    text = params.get(RUN_CONFIG_PARAM)
    if not text:
        return None
    try:
        config = json.loads(text)
    except ValueError:
        return None
    return config if isinstance(config, dict) else None


#: How a flat param says "not set" (a None, an empty dict or an empty list, flattened by :func:`flatten_params`).
UNSET = ("None", "{}", "")


def _given(config: Mapping[str, Any]) -> dict[str, Any]:
    """``config`` without its unset fields, at every depth (a section left with none is unset too)."""
    out: dict[str, Any] = {}
    for key, value in config.items():
        if isinstance(value, Mapping):
            value = _given(value)
        if value is not None and value != {} and value != []:
            out[key] = value
    return out


def run_params(params: Mapping[str, str]) -> dict[str, str]:
    """A run's flat params as the config it logged says them, the fields it left unset (None, an empty section)
    left out: from ``run_config`` when the run has it (the config flattened, with no ``run_config`` among them),
    else the params as logged, read by how :func:`flatten_params` writes an unset field (:data:`UNSET`)."""
    config = decode_run_config(params)
    if config is None:
        return {k: v for k, v in params.items() if k != RUN_CONFIG_PARAM and v not in UNSET}
    return flatten_params(_given(config))

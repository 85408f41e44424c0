"""Kinds of stored base policy, by name: :data:`POLICY_KINDS` is the only list.

A manifest entry's ``policy`` record names its kind (``kind``; a record without one, as every manifest written
before kinds existed, is a ``gaussian_mlp``). A kind's class is an ``nn.Module`` with the interface the adapters
use of a base (``config.obs_dim`` / ``config.act_dim``, ``forward``, ``obs_norm``, ``log_std``, ``freeze``, and
``features`` / ``head`` / ``mean_head`` where it has them) and three methods that the store calls:

* ``save_weights(path)``: write the entry's weights file;
* ``check_config(record)`` (static): ``ValueError`` when the manifest's ``policy`` record is not one of this kind;
* ``load_weights(path, record)`` (class method): the module, or ``ValueError`` naming the problem. It must not
  unpickle (``torch.load(weights_only=True)`` or a format that carries no Python objects).

A new kind is one module and one line here.
"""

from __future__ import annotations

import importlib
from typing import Any

#: kind name -> "module:Class"
POLICY_KINDS: dict[str, str] = {
    "gaussian_mlp": "geoadapt.policies.mlp:GaussianMLPPolicy",
    "torchscript": "geoadapt.policies.torchscript:ScriptPolicy",
}
#: the kind of a ``policy`` record that names none
DEFAULT_KIND = "gaussian_mlp"


def kind_of(record: dict[str, Any]) -> str:
    """The kind a manifest's ``policy`` record names; ``ValueError`` for an unknown one."""
    kind = record.get("kind", DEFAULT_KIND)
    if kind not in POLICY_KINDS:
        raise ValueError(f"unknown policy kind {kind!r} (known: {', '.join(POLICY_KINDS)})")
    return kind


def policy_class(kind: str) -> Any:
    """The class of ``kind`` (imported on first use)."""
    module, _, name = POLICY_KINDS[kind].partition(":")
    return getattr(importlib.import_module(module), name)

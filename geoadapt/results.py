"""What a trial function returns (:class:`TrialResult`), in a module of its own: the sweep's trial actors hand
results on without loading the training stack (torch, the adapters) when their trial function needs none."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class TrialResult:
    """A trial's final metrics, its info (what the trial chose and why) and the kept adapter's parameters."""

    metrics: dict[str, float]
    info: dict[str, Any] = field(default_factory=dict)
    adapter_state: dict[str, np.ndarray] = field(default_factory=dict)

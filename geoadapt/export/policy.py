"""What every export writes: the executed policy of a loaded adapter as one traced graph, its signature, and the check
that a written file acts as ``load_adapter(...).act`` does.

:class:`ExecutedPolicy` is ``clip(nan_to_num(adapter.step(obs, state)))``: the frozen bases (their observation
normalisers included), the adapter's own parameters and the task's action box, with the state of a class that keeps
one (:attr:`geoadapt.adapters.Adapter.state_name`) as an explicit input and output. :func:`trace_policy` records it
with ``torch.jit.trace`` under :func:`geoadapt.kernels.torch_reference`: geoadapt's tanh hands big tensors to NumPy,
which a trace cannot follow, so the graph holds torch's own ``tanh`` (the two agree within 1 ulp). A trace follows the
one path its example took; :func:`verify` therefore runs the written file on probe batches of other sizes and on
several steps, and compares with ``act``.
"""

from __future__ import annotations

import copy
import dataclasses
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from geoadapt.kernels import torch_reference

#: The largest |file - act| an export accepts on its probes (the contract: equal within 1e-5).
TOLERANCE = 1e-5
#: Probe batch sizes: one row, a few, and enough rows that geoadapt's tanh takes NumPy's kernel in a 64-wide layer.
PROBE_BATCHES = (1, 3, 300)
#: Steps per probe batch (a stateful class carries its state across them).
PROBE_STEPS = 4
#: Rows of the example the trace records (a size no probe has, so a batch size baked into the graph shows).
TRACE_ROWS = 2
#: Observation scales of the probes: near the normaliser's mean, and far enough that actions leave the action box.
PROBE_SCALES = (1.0, 5.0, 20.0)

#: A loaded file as a function: (observations, state or None) -> (executed actions, next state or None), as NumPy.
Runner = Callable[[np.ndarray, "np.ndarray | None"], "tuple[np.ndarray, np.ndarray | None]"]


class ExecutedPolicy(nn.Module):
    """``forward(obs[, state]) -> action[, next_state]``: the action the env executes (module docstring)."""

    def __init__(self, adapter: Any) -> None:
        super().__init__()
        self.adapter = adapter
        # The adapter keeps its frozen bases unregistered; registered here, their weights are the graph's parameters
        # (named initialisers in ONNX) rather than anonymous constants.
        self.bases = nn.ModuleList(adapter.bases)

    def forward(self, obs: torch.Tensor, state: torch.Tensor | None = None):
        action, next_state = self.adapter.step(obs.to(torch.float32), state)
        executed = self.adapter.clip(torch.nan_to_num(action, nan=0.0))
        return executed if state is None else (executed, next_state)


@dataclass(frozen=True)
class Signature:
    """The file's inputs and outputs, each ``{"name", "dtype", "shape"}`` with ``"batch"`` for the batch axis, and
    what it was made from; embedded in the file as JSON (:meth:`as_dict`) and printed by ``geoadapt export``."""

    inputs: list[dict[str, Any]]
    outputs: list[dict[str, Any]]
    about: dict[str, Any] = field(default_factory=dict)

    @property
    def input_names(self) -> list[str]:
        return [i["name"] for i in self.inputs]

    @property
    def output_names(self) -> list[str]:
        return [o["name"] for o in self.outputs]

    @property
    def stateful(self) -> bool:
        return len(self.inputs) > 1

    def as_dict(self) -> dict[str, Any]:
        return {"format": "geoadapt-policy", "version": 1, "inputs": self.inputs, "outputs": self.outputs,
                **self.about}


def signature_of(loaded: Any) -> Signature:
    """The signature of ``loaded``'s executed policy (:class:`Signature`): observations to actions, and the class's
    state in and out where it keeps one."""
    adapter, task = loaded.adapter, loaded.config.task_spec
    low, high = adapter.action_box
    inputs = [{"name": "obs", "dtype": "float32", "shape": ["batch", int(task.obs_dim)]}]
    outputs = [{"name": "action", "dtype": "float32", "shape": ["batch", len(low)], "low": list(low),
                "high": list(high)}]
    initial = adapter.initial_state(1)
    if initial is not None:
        name = adapter.state_name or "state"
        state = {"dtype": str(initial.dtype).removeprefix("torch."), "shape": ["batch", *initial.shape[1:]],
                 "initial": initial.reshape(-1)[0].item(), "help": adapter.state_help}
        inputs.append({"name": name, **state})
        outputs.append({"name": f"next_{name}", **state})
    about = {"target_class": loaded.config.target_class, "task": loaded.config.task, "source": loaded.source}
    return Signature(inputs, outputs, about)


def trace_policy(loaded: Any) -> tuple[torch.jit.ScriptModule, tuple[torch.Tensor, ...], list[str]]:
    """The executed policy of ``loaded`` traced (module docstring), the example it was traced on, and the tracer's
    warnings (a trace that may not hold for other inputs says so there). The loaded adapter is left untouched: the
    trace is of a frozen copy."""
    adapter = copy.deepcopy(loaded.adapter).eval().requires_grad_(False)
    policy = ExecutedPolicy(adapter).eval()
    obs = torch.as_tensor(probe_observations(int(loaded.config.task_spec.obs_dim), TRACE_ROWS, 0))
    state = adapter.initial_state(TRACE_ROWS)
    example = (obs,) if state is None else (obs, state)
    with warnings.catch_warnings(record=True) as caught, torch_reference(), torch.no_grad():
        warnings.simplefilter("always")
        traced = torch.jit.trace(policy, example, check_trace=False)
    notes = [str(w.message).splitlines()[0] for w in caught if issubclass(w.category, torch.jit.TracerWarning)]
    return traced, example, notes


def probe_observations(obs_dim: int, rows: int, step: int) -> np.ndarray:
    """Seeded float32 observations ``[rows, obs_dim]`` for step ``step``: each row at one of :data:`PROBE_SCALES`."""
    rng = np.random.default_rng([obs_dim, rows, step])
    scale = np.asarray(PROBE_SCALES)[np.arange(rows) % len(PROBE_SCALES)][:, None]
    return (rng.normal(size=(rows, obs_dim)) * scale).astype(np.float32)


def verify(run: Runner, loaded: Any, signature: Signature) -> float:
    """The largest |file - act| over the probes (inf where the file gives a NaN or a wrong shape): for each batch of
    :data:`PROBE_BATCHES`, :data:`PROBE_STEPS` steps from fresh episodes, the file carrying its own state."""
    obs_dim = signature.inputs[0]["shape"][1]
    worst = 0.0
    for rows in PROBE_BATCHES:
        reference = dataclasses.replace(loaded, adapter=copy.deepcopy(loaded.adapter))
        reference.adapter.reset(np.ones(rows, dtype=bool))
        initial = reference.adapter.initial_state(rows)
        state = None if initial is None else initial.numpy()
        for step in range(PROBE_STEPS):
            obs = probe_observations(obs_dim, rows, step + 1)
            expected = reference.act(obs)
            actions, state = run(obs, state)
            if actions.shape != expected.shape:
                return float("inf")
            diff = np.abs(actions.astype(np.float64) - expected)
            worst = max(worst, float(diff.max()) if np.isfinite(diff).all() else float("inf"))
    return worst

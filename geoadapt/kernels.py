"""The two CPU kernels every network and fit in geoadapt goes through: the tanh activation and Adam.

* :class:`Tanh` is ``nn.Tanh`` with NumPy's SIMD ``tanh`` on tensors of at least :data:`NUMPY_TANH_MIN` elements.
  torch 2.13's CPU ``tanh`` evaluates about 5 ns per float32 element, NumPy's about 0.6 ns (same machine, one
  thread: ``geoadapt bench kernels``), and the adapters' fits spend up to 40% of their time in it (``geoadapt
  bench trial``). The two agree to within 1 ulp (|difference| <= 6e-8); below the threshold torch's own kernel is
  kept, since the conversion costs more than it saves there. The gradient is ``tanh_backward`` on the saved output,
  as ``nn.Tanh``'s, also under ``torch.func``'s ``vmap`` (CEM's population losses), whose batch it takes whole.
* :func:`adam` is ``torch.optim.Adam`` fused into one kernel where this torch supports it, else ``foreach``.

Both change results in their last bits only; a seed's trajectory may still part from the one before them, so the
sweeps were re-measured with them (docs/benchmarks.md, "The paper in an hour").
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from contextlib import contextmanager

import numpy as np
import torch
from torch import nn

#: elements from which :class:`Tanh` uses NumPy's kernel (a 64-wide layer on 64 rows)
NUMPY_TANH_MIN = 4096

_reference = False  # inside torch_reference(): torch's own kernels
#: whether a tensor is a ``torch.func`` wrapper (a vmapped or grad-tracked view); where this torch lacks the check, a
#: wrapper fails NumPy's conversion instead and takes torch's kernel
_is_wrapped = getattr(torch._C._functorch, "is_functorch_wrapped_tensor", lambda x: False)


@contextmanager
def torch_reference() -> Iterator[None]:
    """torch's own tanh and default Adam inside this block (``geoadapt bench kernels`` times the two ways)."""
    global _reference
    before, _reference = _reference, True
    try:
        yield
    finally:
        _reference = before


def _numpy_tanh(x: torch.Tensor) -> torch.Tensor:
    """NumPy's tanh of a plain CPU float tensor; torch's where ``x`` is not one (a functorch wrapper, a GPU tensor)."""
    if x.device.type != "cpu" or x.dtype not in (torch.float32, torch.float64):
        return torch.tanh(x)
    try:
        array = x.detach().numpy()
    except (RuntimeError, TypeError):
        return torch.tanh(x)
    return torch.from_numpy(np.tanh(array))


class _NumpyTanh(torch.autograd.Function):
    """NumPy's tanh in eager autograd, its output saved for ``tanh_backward``."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        y = _numpy_tanh(x)
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        (y,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(grad, y)


class _BatchedTanh(torch.autograd.Function):
    """The same under ``torch.func`` transforms: its vmap rule applies :func:`tanh` to the whole batch at once."""

    @staticmethod
    def forward(x: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        return torch.tanh(x)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:  # type: ignore[override]
        ctx.save_for_backward(output)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        (y,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(grad, y)

    @staticmethod
    def vmap(info, in_dims, x: torch.Tensor):  # type: ignore[override]
        return tanh(x), in_dims[0]


def tanh(x: torch.Tensor) -> torch.Tensor:
    """``torch.tanh(x)``, through NumPy's kernel where ``x`` has at least :data:`NUMPY_TANH_MIN` elements."""
    if _reference:
        return torch.tanh(x)
    if _is_wrapped(x):
        return _BatchedTanh.apply(x)
    if x.numel() < NUMPY_TANH_MIN:
        return torch.tanh(x)
    if x.requires_grad and torch.is_grad_enabled():
        return _NumpyTanh.apply(x)
    return _numpy_tanh(x)


class Tanh(nn.Module):
    """``nn.Tanh`` through :func:`tanh` (no parameters or buffers: state dicts are unchanged)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return tanh(x)


def adam(params: Iterable[torch.Tensor], **options: float) -> torch.optim.Adam:
    """Adam over ``params`` with ``options`` (lr, eps, weight_decay), fused into one kernel where this torch supports
    it on these tensors (a step 2.6x faster than the per-tensor loop on a (64, 64) MLP), else ``foreach``."""
    params = list(params)
    if _reference:
        return torch.optim.Adam(params, **options)
    try:
        return torch.optim.Adam(params, fused=True, **options)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, foreach=True, **options)

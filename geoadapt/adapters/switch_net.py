"""Small seeded MLPs: the switching weight network W_theta(s, tau) and the residual's f_theta(s)."""

from __future__ import annotations

import torch
from torch import nn

from geoadapt.kernels import Tanh
from geoadapt.policies.mlp import init_linear_


def small_mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int, generator: torch.Generator,
              last_gain: float = 0.01) -> nn.Sequential:
    """tanh MLP with orthogonal init from ``generator`` (no global random state); the last layer's gain
    ``last_gain`` (0 = zero output at start)."""
    layers: list[nn.Module] = []
    sizes = (in_dim, *hidden)
    for i in range(len(sizes) - 1):
        layers += [init_linear_(nn.Linear(sizes[i], sizes[i + 1]), 2**0.5, generator), Tanh()]
    last = nn.Linear(sizes[-1], out_dim)
    if last_gain == 0.0:
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
    else:
        init_linear_(last, last_gain, generator)
    layers.append(last)
    return nn.Sequential(*layers)

"""Small seeded MLPs: the switching weight network W_theta(s, tau) and the residual's f_theta(s)."""

from __future__ import annotations

import torch
from torch import nn


def small_mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int, generator: torch.Generator | None,
              last_gain: float = 0.01) -> nn.Sequential:
    """tanh MLP with orthogonal init from ``generator`` (no global random state); the last layer's gain
    ``last_gain`` (0 = zero output at start)."""
    layers: list[nn.Module] = []
    sizes = (in_dim, *hidden)
    for i in range(len(sizes) - 1):
        lin = nn.Linear(sizes[i], sizes[i + 1])
        nn.init.orthogonal_(lin.weight, gain=2**0.5, generator=generator)
        nn.init.zeros_(lin.bias)
        layers += [lin, nn.Tanh()]
    last = nn.Linear(sizes[-1], out_dim)
    if last_gain == 0.0:
        nn.init.zeros_(last.weight)
    else:
        nn.init.orthogonal_(last.weight, gain=last_gain, generator=generator)
    nn.init.zeros_(last.bias)
    layers.append(last)
    return nn.Sequential(*layers)

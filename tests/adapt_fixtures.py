"""Seeded random base policies (store-shaped entries) for the adapter, loss, optimiser and trial tests."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig
from geoadapt.tasks import BASE_GOALS, CarGoal


def random_base(seed: int, log_std: float = -1.0) -> GaussianMLPPolicy:
    gen = torch.Generator().manual_seed(seed)
    policy = GaussianMLPPolicy(PolicyConfig.of_task(CarGoal))
    with torch.no_grad():
        for p in policy.parameters():
            p.copy_(torch.randn(p.shape, generator=gen) * 0.5)
        policy.log_std.fill_(log_std)
    policy.obs_norm.update(torch.randn((256, 8), generator=gen) * 4.0 + 1.0)
    return policy.freeze()


def random_entries(n: int = 3, seed: int = 0) -> list[SimpleNamespace]:
    """Objects with the store's BasePolicy fields (name, goal, policy, manifest)."""
    return [SimpleNamespace(name=f"base{i}", goal=BASE_GOALS[i % 3], policy=random_base(seed + i), manifest={})
            for i in range(n)]


def random_obs(n: int, seed: int = 1) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.randn((n, 8), generator=gen) * 5.0


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """One torch thread: small batched ops on a shared 2-core machine are far slower with a thread pool."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)

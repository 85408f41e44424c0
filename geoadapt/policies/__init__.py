"""Policies: the Gaussian MLP base policy and the frozen base-policy store."""

from geoadapt.policies.mlp import GaussianMLPPolicy, PolicyConfig, RunningNorm

__all__ = ["GaussianMLPPolicy", "PolicyConfig", "RunningNorm"]

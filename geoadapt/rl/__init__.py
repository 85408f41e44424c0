"""Reinforcement learning: the PPO that trains base policies and any adapter exposing ``distribution``."""

from geoadapt.rl.ppo import PPOResult, ValueNet, train_ppo
from geoadapt.rl.ppo_config import PPOConfig
from geoadapt.rl.ppo_rollout import compute_gae, sample_action
from geoadapt.rl.ppo_update import ppo_loss

__all__ = ["PPOConfig", "PPOResult", "ValueNet", "compute_gae", "ppo_loss", "sample_action", "train_ppo"]

"""Reinforcement learning: the PPO that trains base policies and any adapter exposing ``distribution``."""

from geoadapt.rl.ppo import PPOConfig, PPOResult, ValueNet, compute_gae, ppo_loss, sample_action, train_ppo

__all__ = ["PPOConfig", "PPOResult", "ValueNet", "compute_gae", "ppo_loss", "sample_action", "train_ppo"]

"""Reinforcement learning: PPO training with TorchRL."""

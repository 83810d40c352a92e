"""Stable-Baselines3's DQN with the training diagnostics of IQN and DRIQN (``train/grad_norm``)."""

from sb3_driqn.dqn.dqn import DQN

__all__ = ["DQN"]

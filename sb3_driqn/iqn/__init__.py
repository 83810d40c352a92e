"""IQN: implicit quantile networks for Stable-Baselines3, with CVaR risk-aware action selection."""

from sb3_driqn.iqn.iqn import IQN, quantile_huber_loss
from sb3_driqn.iqn.policies import (
    CnnPolicy,
    ImplicitQuantileNetwork,
    IQNPolicy,
    MlpPolicy,
    MultiInputPolicy,
    NavigationPolicy,
    load_original_iqn_weights,
)

__all__ = [
    "IQN",
    "CnnPolicy",
    "IQNPolicy",
    "ImplicitQuantileNetwork",
    "MlpPolicy",
    "MultiInputPolicy",
    "NavigationPolicy",
    "load_original_iqn_weights",
    "quantile_huber_loss",
]

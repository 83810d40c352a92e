"""sb3-driqn: implicit quantile networks (IQN) and their distributionally robust variant (DRIQN) for Stable-Baselines3."""

__version__ = "0.1.0"

__all__ = ["__version__"]

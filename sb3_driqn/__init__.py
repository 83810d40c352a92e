"""sb3-driqn: implicit quantile networks (IQN) and their distributionally robust variant (DRIQN) for Stable-Baselines3."""

__version__ = "0.2.0"

from sb3_driqn.driqn import DRIQN  # noqa: E402
from sb3_driqn.iqn import IQN  # noqa: E402

__all__ = ["DRIQN", "IQN", "__version__"]

"""usv_nav: the marine (USV) navigation simulator of Lin et al. 2023 as a Gymnasium environment.

Depends on numpy, gymnasium and matplotlib only (never on Stable-Baselines3 or torch).
"""

__version__ = "0.1.0"

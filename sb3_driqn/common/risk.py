"""Risk levels for quantile-based action selection: CVaR distortion of quantile fractions and the adaptive level.

An implicit quantile network returns the return quantile ``Z_tau(s, a)`` for any fraction ``tau`` in ``[0, 1]``.
Acting on the mean over fractions ``tau -> eta * tau`` (``0 < eta <= 1``) ranks actions by their CVaR at level
``eta``: the mean of the worst ``eta`` share of outcomes. ``eta = 1`` is the risk-neutral (greedy) policy.
The adaptive strategy of Lin et al. (2023) lowers ``eta`` near obstacles: ``eta = min(1, d_min / sonar_range)``,
with ``d_min`` the distance to the nearest sonar reflection (``eta = 1`` when no beam hits anything).
"""

from __future__ import annotations

import numpy as np
import torch as th

__all__ = [
    "RISK_STRATEGIES",
    "adaptive_cvar",
    "check_cvar",
    "check_strategy",
    "cvar_distorted_fractions",
    "evenly_spaced_fractions",
]

#: Strategies accepted by ``predict(strategy=...)``: "greedy" (eta = 1) and "adaptive" (eta from the sonar).
RISK_STRATEGIES = ("greedy", "adaptive")


def check_strategy(strategy: str) -> str:
    """
    Validate a risk strategy name.

    :param strategy: "greedy" or "adaptive"
    :return: the strategy, unchanged
    """
    if strategy not in RISK_STRATEGIES:
        raise ValueError(f"strategy={strategy!r} is not a risk strategy; allowed: {', '.join(map(repr, RISK_STRATEGIES))}")
    return strategy


def check_cvar(cvar: float | np.ndarray) -> np.ndarray:
    """
    Validate CVaR levels: every value must lie in (0, 1].

    :param cvar: one level or an array of levels (one per observation)
    :return: the levels as a float array
    """
    if isinstance(cvar, (float, int)) and 0.0 < cvar <= 1.0:  # fast path: predict() calls this at every step
        return np.asarray(cvar, dtype=np.float64)
    levels = np.asarray(cvar, dtype=np.float64)
    if levels.size == 0 or not np.all(np.isfinite(levels)) or np.any(levels <= 0.0) or np.any(levels > 1.0):
        raise ValueError(f"cvar={cvar!r} is not a CVaR level; allowed: values in (0, 1] (1 = risk-neutral)")
    return levels


def adaptive_cvar(
    observation: np.ndarray,
    sonar_slice: slice = slice(4, None),
    sonar_range: float = 10.0,
) -> np.ndarray:
    """
    CVaR level of the adaptive strategy of Lin et al. (2023): ``eta = min(1, d_min / sonar_range)``.

    The sonar part of the observation holds one (x, y) point per beam in the robot frame, ``(0, 0)`` meaning
    "no reflection". ``d_min`` is the distance of the nearest reflected point; ``eta = 1`` when no beam hits.

    :param observation: one observation of shape (obs_dim,) or a batch of shape (n, obs_dim)
    :param sonar_slice: where the sonar points are in the observation (an even number of values)
    :param sonar_range: range of the sonar in metres (10 m in the navigation environment)
    :return: the level per observation: shape () for one observation, (n,) for a batch
    """
    if not sonar_range > 0:
        raise ValueError(f"sonar_range={sonar_range!r} must be a positive distance in metres")
    obs = np.asarray(observation, dtype=np.float64)
    if obs.ndim not in (1, 2):
        raise ValueError(f"observation has shape {obs.shape}; expected (obs_dim,) or (n_envs, obs_dim)")
    sonar = obs[..., sonar_slice]
    if sonar.shape[-1] == 0 or sonar.shape[-1] % 2 != 0:
        raise ValueError(
            f"sonar_slice={sonar_slice!r} selects {sonar.shape[-1]} values of an observation of shape {obs.shape}; "
            "expected a positive, even number of values (x, y per beam)"
        )
    points = sonar.reshape(*sonar.shape[:-1], -1, 2)  # (..., n_beams, 2)
    distances = np.linalg.norm(points, axis=-1)
    # A beam without reflection reads exactly (0, 0): it does not count as an obstacle.
    distances = np.where(distances > 0.0, distances, np.inf)
    nearest = distances.min(axis=-1)
    return np.minimum(1.0, nearest / sonar_range).astype(np.float32)


def evenly_spaced_fractions(n_fractions: int, batch_size: int, device: th.device | str = "cpu") -> th.Tensor:
    """
    The fractions ``(k + 0.5) / n`` for ``k = 0..n-1``, repeated for each batch entry.

    :param n_fractions: number of fractions n
    :param batch_size: number of rows
    :param device: torch device
    :return: tensor of shape (batch_size, n_fractions)
    """
    fractions = (th.arange(n_fractions, device=device, dtype=th.float32) + 0.5) / n_fractions
    return fractions.unsqueeze(0).expand(batch_size, n_fractions)


def cvar_distorted_fractions(fractions: th.Tensor, cvar: float | th.Tensor) -> th.Tensor:
    """
    CVaR distortion of quantile fractions: ``tau -> eta * tau``.

    :param fractions: fractions of shape (batch_size, n) in [0, 1]
    :param cvar: one level eta, or one level per row as a tensor of shape (batch_size,)
    :return: distorted fractions, shape (batch_size, n)
    """
    if isinstance(cvar, th.Tensor) and cvar.ndim == 1:
        return fractions * cvar.unsqueeze(1)
    return fractions * cvar

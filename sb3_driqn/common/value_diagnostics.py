"""What a value-based model believes at given states: the value of its greedy action and its action gap.

The value bias of a policy is what it predicts at the start of an episode minus the discounted return it then
realises: a learner whose values drift upward away from the truth shows a bias that grows over training, long
before its success rate falls. The action gap (best minus second-best action value) says how firmly the greedy
action is preferred; a small gap next to large values means a small relative error flips the choice.

These functions read any model with a Q-function: IQN and DRIQN (the mean over the K evenly spaced fractions that
``predict(deterministic=True)`` acts on), SB3's DQN (``q_net``) and sb3-contrib's QR-DQN (the mean over its
quantiles). They know nothing of the task: the navigation protocol pairs them with realised returns.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th

__all__ = ["action_values", "greedy_values", "has_q_function", "value_bias"]


def has_q_function(model: Any) -> bool:
    """Whether :func:`action_values` can read ``model`` (an IQN/DRIQN, DQN or QR-DQN model; a planner cannot)."""
    policy = getattr(model, "policy", None)
    return policy is not None and (hasattr(policy, "quantile_net") or hasattr(policy, "q_net"))


def action_values(model: Any, observations: Any) -> np.ndarray:
    """The action values of ``model`` at a batch of observations, shape (batch, n_actions).

    :param model: an IQN/DRIQN model (values at the K evenly spaced fractions, risk-neutral), SB3's DQN or
        sb3-contrib's QR-DQN (the mean of its quantiles)
    :param observations: a batch of observations as the model's ``predict`` takes them (arrays or a dict of arrays)
    :return: the values (float64)
    """
    policy = getattr(model, "policy", None)
    if policy is None:
        raise ValueError(f"{type(model).__name__} has no policy; give an IQN, DRIQN, DQN or QR-DQN model")
    observation_tensor, _ = policy.obs_to_tensor(observations)
    with th.no_grad():
        if hasattr(policy, "quantile_net") and hasattr(policy.quantile_net, "q_values"):  # IQN, DRIQN
            values = policy.quantile_net.q_values(observation_tensor)
        elif hasattr(policy, "quantile_net"):  # QR-DQN: (batch, n_quantiles, n_actions)
            values = policy.quantile_net(observation_tensor).mean(dim=1)
        elif hasattr(policy, "q_net"):  # DQN
            values = policy.q_net(observation_tensor)
        else:
            raise ValueError(
                f"{type(model).__name__}'s policy has no Q-function (q_net or quantile_net); value diagnostics need "
                "an IQN, DRIQN, DQN or QR-DQN model"
            )
    return values.cpu().double().numpy()


def greedy_values(model: Any, observations: Any) -> tuple[np.ndarray, np.ndarray]:
    """The value of the greedy action and the action gap at each observation.

    :param model: see :func:`action_values`
    :param observations: a batch of observations
    :return: ``(values, gaps)``, each of shape (batch,); the gap is 0 with a single action
    """
    values = action_values(model, observations)
    if values.shape[1] < 2:
        return values[:, 0], np.zeros(values.shape[0])
    top_two = -np.sort(-values, axis=1)[:, :2]
    return top_two[:, 0], top_two[:, 0] - top_two[:, 1]


def value_bias(predicted: Sequence[float] | np.ndarray, realised: Sequence[float] | np.ndarray) -> float:
    """Mean of predicted minus realised discounted return over episodes (positive: the model overestimates).

    :param predicted: the predicted value of each episode's start state
    :param realised: the discounted return each episode realised
    """
    predicted, realised = np.asarray(predicted, dtype=np.float64), np.asarray(realised, dtype=np.float64)
    if predicted.shape != realised.shape or predicted.ndim != 1 or predicted.size == 0:
        raise ValueError(
            f"predicted and realised must be 1-D with one entry per episode; got shapes {predicted.shape} and {realised.shape}"
        )
    return float(np.mean(predicted - realised))

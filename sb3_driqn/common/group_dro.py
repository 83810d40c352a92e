"""Online group weights of group DRO (Sagawa et al. 2020, "Distributionally Robust Neural Networks for Group Shifts",
Algorithm 1): exponentiated-gradient ascent of the group weights q on the simplex, one step per gradient step.

Like :mod:`sb3_driqn.common.qp` it knows nothing of RL: the weights, this step's groups and their losses in, the new
weights and this step's loss weights out. The rule is ``q_g <- q_g * exp(step_size * L_g)``, then renormalised;
the model then minimises ``sum_g q_g L_g``. Decisions where the paper assumes every group in every batch:

- the weights are kept as logarithms, so that a group whose loss stays below the others' for long keeps a tiny
  positive weight instead of underflowing to exactly 0 (from where the multiplicative rule could never bring it back);
- a group absent from the step (not sampled, or its loss NaN or infinite) keeps its weight; the groups present share
  the mass they had, reweighted by the rule, and the step's loss weights are their weights renormalised over them
  (with every group present that is exactly the paper's rule and its ``q``);
- a group id seen for the first time enters at ``1 / J`` (J the groups known then, it included) and the others
  shrink in proportion, so that groups known from the start (all of them, in the common case) start uniform.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["OnlineGroupWeightsStep", "initial_log_weights", "online_group_weights_step"]


@dataclass(frozen=True)
class OnlineGroupWeightsStep:
    """One step of :func:`online_group_weights_step`.

    :param log_weights: ``log q`` after the step, indexed by group id (``-inf``: an id not known yet); the weights
        of the known groups sum to one
    :param weights: this step's loss weights, one per group of the step (in its order): the new ``q`` of the groups
        with a finite loss, renormalised over them; 0 for a group whose loss is not finite (all zeros when none is)
    :param active: which groups of the step had a finite loss (boolean, shape ``(len(group_ids),)``)
    """

    log_weights: np.ndarray
    weights: np.ndarray
    active: np.ndarray

    @property
    def group_weights(self) -> np.ndarray:
        """``q`` after the step, indexed by group id (0 for an id not known yet)."""
        return np.exp(self.log_weights)


def _logsumexp(values: np.ndarray) -> float:
    largest = float(np.max(values))
    return largest + float(np.log(np.sum(np.exp(values - largest))))


def initial_log_weights(n_groups: int | None) -> np.ndarray:
    """``log q`` before the first step: uniform over ``0..n_groups-1``, or no group known (``n_groups=None``)."""
    if n_groups is None:
        return np.zeros(0, dtype=np.float64)
    return np.full(int(n_groups), -np.log(int(n_groups)), dtype=np.float64)


def online_group_weights_step(
    log_weights: np.ndarray, group_ids: Sequence[int], losses: np.ndarray, step_size: float
) -> OnlineGroupWeightsStep:
    """One update of the online group weights: ``q_g <- q_g exp(step_size * L_g)`` for the groups of the step with a
    finite loss, renormalised to the mass those groups had (the others keep their weight).

    :param log_weights: ``log q`` before the step, indexed by group id (``-inf`` or beyond its end: not known yet);
        not modified
    :param group_ids: the groups of this step, distinct non-negative ids
    :param losses: their losses ``L_g`` (shape ``(len(group_ids),)``); a NaN or infinite loss leaves its group out
    :param step_size: ``eta_q`` (> 0; Sagawa et al.'s default 0.01)
    :return: the new weights and this step's loss weights
    """
    ids = np.asarray(group_ids, dtype=np.int64)
    losses = np.asarray(losses, dtype=np.float64)
    if ids.shape != losses.shape or ids.ndim != 1:
        raise ValueError(f"group_ids and losses must be two vectors of one length; got {ids.shape} and {losses.shape}")
    size = max(len(log_weights), int(ids.max()) + 1 if ids.size else 0)
    updated = np.full(size, -np.inf, dtype=np.float64)
    updated[: len(log_weights)] = log_weights
    entering = ids[~np.isfinite(updated[ids])]
    if entering.size:  # new groups enter at 1/J; the weights already known shrink by (J - entering) / J
        known = np.isfinite(updated)
        total = int(known.sum()) + entering.size
        if known.any():
            updated[known] += np.log((total - entering.size) / total)
        updated[entering] = -np.log(total)
    scaled = step_size * losses
    active = np.isfinite(scaled)  # a finite loss whose scaled value overflows counts as not finite too
    weights = np.zeros(len(ids), dtype=np.float64)
    if not active.any():
        return OnlineGroupWeightsStep(updated, weights, active)
    present = ids[active]
    exponents = updated[present] + scaled[active]  # log(q_g exp(step_size L_g))
    normaliser = _logsumexp(exponents)
    updated[present] = exponents - normaliser + _logsumexp(updated[present])  # the mass of the groups present kept
    known = np.isfinite(updated)
    updated[known] -= _logsumexp(updated[known])  # rounding only: the known weights sum to one
    weights[active] = np.exp(exponents - normaliser)
    return OnlineGroupWeightsStep(updated, weights, active)

"""The action-selection strategies of the evaluation protocol and the rule for which ones a method is evaluated with.

A model with risk-aware action selection (``supports_cvar = True``: IQN, DRIQN) is evaluated with the greedy and the
adaptive strategy unless told otherwise (:func:`default_strategies`); any other policy (DQN, a planner) greedily.
:func:`resolve_strategy` turns a strategy into the keyword arguments of ``predict``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["DEFAULT_RISK_STRATEGIES", "PLANNER_LABELS", "STRATEGIES", "default_strategies", "resolve_strategy"]

#: Action-selection strategies: "greedy" (risk-neutral, eta = 1), "adaptive" (eta from the sonar, the paper's rule)
#: and "adaptive_robust" (eta from a noise-robust obstacle distance, our extension; see ``common.risk``).
STRATEGIES = ("greedy", "adaptive", "adaptive_robust")

#: The strategies of a risk-aware model when none are asked for.
DEFAULT_RISK_STRATEGIES = ("greedy", "adaptive")
#: The paper's row label of each planner (``--planner`` name -> label): the artificial potential field and Bug.
PLANNER_LABELS = {"apf": "APF", "bug": "BA"}


def default_strategies(policy: Any, strategies: Sequence[str] | None = None) -> list[str]:
    """The strategies to evaluate ``policy`` with: ``strategies`` when given, else greedy and adaptive for a model (or
    class) with ``supports_cvar``, greedy for any other.

    :param policy: a model, an algorithm class or a planner
    :param strategies: the strategies asked for (``None`` or empty: the default)
    """
    if strategies:
        return list(strategies)
    return list(DEFAULT_RISK_STRATEGIES) if getattr(policy, "supports_cvar", False) else ["greedy"]


def resolve_strategy(policy: Any, strategy: str = "greedy", cvar: float | None = None) -> dict[str, Any]:
    """Keyword arguments for ``policy.predict`` that select the strategy (empty for models without CVaR).

    :raises ValueError: an unknown strategy, a CVaR level outside (0, 1], or a risk-aware strategy asked of a
        policy that has no ``supports_cvar``
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy={strategy!r} is not a strategy; allowed: {', '.join(map(repr, STRATEGIES))}")
    if cvar is not None and not (isinstance(cvar, int | float | np.floating) and 0.0 < float(cvar) <= 1.0):
        raise ValueError(f"cvar={cvar!r} must be a CVaR level in (0, 1] or None")
    if getattr(policy, "supports_cvar", False):
        return {"strategy": strategy, "cvar": None if cvar is None else float(cvar)}
    if strategy != "greedy" or cvar is not None:
        raise ValueError(
            f"{type(policy).__name__} has no risk-aware action selection (supports_cvar is not set); "
            f"use strategy='greedy' and cvar=None (got strategy={strategy!r}, cvar={cvar!r})"
        )
    return {}

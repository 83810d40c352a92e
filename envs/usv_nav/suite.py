"""Fixed evaluation suites of the navigation task: :func:`make_eval_suite`.

A suite is defined by the environment: the scenarios a ``MarineNavEnv`` draws on its resets from one seed. This
module therefore sits above :mod:`usv_nav.env` (which sits above :mod:`usv_nav.scenario`), so that no module of
``usv_nav`` imports one that imports it back.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from usv_nav.env import MarineNavEnv
from usv_nav.scenario import Scenario

__all__ = ["make_eval_suite"]


def make_eval_suite(n_scenarios: int = 15, seed: int = 0, **env_kwargs: Any) -> list[Scenario]:
    """A fixed evaluation suite: ``n_scenarios`` scenarios drawn from ``seed`` (the paper uses 15).

    The scenarios are exactly those a ``MarineNavEnv(**env_kwargs)`` produces on ``reset(seed=seed)``
    followed by ``n_scenarios - 1`` resets without a seed.

    :param n_scenarios: number of scenarios (>= 1)
    :param seed: seed of the suite
    :param env_kwargs: arguments of :class:`usv_nav.env.MarineNavEnv` (defaults: the paper preset), e.g.
        ``map_config=usv_nav.MapConfig(...)`` or the single map keywords
    """
    if isinstance(n_scenarios, bool) or not isinstance(n_scenarios, (int, np.integer)) or n_scenarios < 1:
        raise ValueError(f"make_eval_suite: n_scenarios={n_scenarios!r} must be a positive integer")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"make_eval_suite: seed={seed!r} must be a non-negative integer")
    env = MarineNavEnv(**env_kwargs)
    suite = []
    for i in range(int(n_scenarios)):
        env.reset(seed=int(seed) if i == 0 else None)
        scenario = env.scenario
        suite.append(
            Scenario(
                start=scenario.start,
                goal=scenario.goal,
                initial_heading=scenario.initial_heading,
                initial_speed=scenario.initial_speed,
                cores=scenario.cores,
                obstacles=scenario.obstacles,
                name=f"eval_{i}",
                seed=int(seed),
            )
        )
    env.close()
    return suite

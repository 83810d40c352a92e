"""The scenario suites of the evaluation protocol and their seeds: the fixed suite evaluated during training, the
held-out suite of the final evaluations, the reset seed of every episode and the noise condition of every scenario.

Every evaluation of a run is made on :func:`evaluation_suite` (``n`` scenarios drawn from ``DEFAULT_EVAL_SUITE_SEED``
unless told otherwise) or :func:`heldout_suite` (from ``DEFAULT_HELDOUT_SUITE_SEED``), so that every method sees the
same scenarios; :func:`scenario_seed` and :func:`pair_seed` give each episode its reset seed, so that it sees the same
noise too.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from usv_nav import make_eval_suite

__all__ = [
    "DEFAULT_EVAL_SUITE_SEED",
    "DEFAULT_HELDOUT_SUITE_SEED",
    "STABILITY_SCREEN_SUITE_SEED",
    "DRO_PILOT_SUITE_SEED",
    "NOISE_GROUP_ASSIGNMENTS",
    "assign_noise_groups",
    "evaluation_episodes",
    "evaluation_suite",
    "heldout_suite",
    "pair_seed",
    "scenario_seed",
]

#: The seed of the suite evaluated during training and at the end of it (the paper's protocol: the same for all).
DEFAULT_EVAL_SUITE_SEED = 20_240_601
#: The seed of the held-out suite (scenarios never seen by the periodic evaluations that pick the best checkpoint).
DEFAULT_HELDOUT_SUITE_SEED = 90_210_357
#: The seed of the stability screen's grid (issue 33): the screen chooses among its arms, so it has a suite of its own
#: that neither training, the periodic evaluations, the held-out suite nor any pilot uses.
STABILITY_SCREEN_SUITE_SEED = 47_110_733
#: The seed of the DRO setting pilot's grid (issue 35 item 1, ``results/dro-study-3/PILOT.md``): the pilot chooses the
#: noise setting of the third DRO study, so it has a suite of its own that neither training, the periodic evaluations,
#: the held-out suite nor the stability screen uses.
DRO_PILOT_SUITE_SEED = 61_803_398
#: How scenarios get their noise condition: "all" (every scenario under every condition: the paired grid),
#: "round_robin" (scenario i -> i mod J) or "random" (drawn once from the seed); or an explicit list.
NOISE_GROUP_ASSIGNMENTS = ("all", "round_robin", "random")


def evaluation_suite(n_scenarios: int, seed: int = DEFAULT_EVAL_SUITE_SEED, **scenario_kwargs: Any) -> list[Any]:
    """The evaluation suite: ``n_scenarios`` scenarios drawn from ``seed`` (:func:`usv_nav.make_eval_suite`).

    :param n_scenarios: how many scenarios
    :param seed: the suite's seed
    :param scenario_kwargs: the map geometry keywords of :func:`usv_nav.make_eval_suite`
    """
    return make_eval_suite(n_scenarios, seed=seed, **scenario_kwargs)


def heldout_suite(n_scenarios: int, seed: int = DEFAULT_HELDOUT_SUITE_SEED) -> list[Any]:
    """The held-out suite of the final evaluations: :func:`evaluation_suite` from the held-out seed."""
    return evaluation_suite(n_scenarios, seed=seed)


def scenario_seed(seed: int, index: int) -> int:
    """The reset seed of scenario ``index`` in a suite evaluated with ``seed`` (independent streams per scenario)."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed={seed!r} must be a non-negative integer")
    return int(np.random.SeedSequence(int(seed), spawn_key=(int(index),)).generate_state(1, np.uint32)[0])


def pair_seed(seed: int, index: int, group: int) -> int:
    """The reset seed of scenario ``index`` under noise condition ``group`` on the grid evaluated with ``seed``.

    It depends on the suite seed, the scenario and the condition only (an independent stream per pair, distinct from
    every :func:`scenario_seed`), so each (scenario, condition) pair has the same noise for every method and every
    ``n_envs``.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed={seed!r} must be a non-negative integer")
    sequence = np.random.SeedSequence(int(seed), spawn_key=(int(index), int(group)))
    return int(sequence.generate_state(1, np.uint32)[0])


def assign_noise_groups(
    n_scenarios: int, n_groups: int, mode: str | Sequence[int] = "round_robin", seed: int = 0
) -> list[int]:
    """The noise group of every scenario of a suite, one condition per scenario (for the grid of every scenario
    under every condition, ``"all"``, see :func:`evaluation_episodes`).

    :param n_scenarios: number of scenarios
    :param n_groups: number of noise conditions J
    :param mode: ``"round_robin"`` (scenario ``i`` gets ``i mod J``: balanced, independent of the seed),
        ``"random"`` (drawn uniformly once from ``seed``), or an explicit list of groups, one per scenario
    :param seed: the suite seed (for ``"random"``)
    """
    if n_groups < 1:
        raise ValueError(f"n_groups={n_groups!r} must be >= 1")
    if isinstance(mode, str):
        if mode == "all":
            raise ValueError("noise_groups='all' gives every scenario every condition; use evaluation_episodes for it")
        if mode == "round_robin":
            return [index % n_groups for index in range(n_scenarios)]
        if mode == "random":
            rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(2**31 - 1,)))
            return [int(group) for group in rng.integers(0, n_groups, size=n_scenarios)]
        raise ValueError(f"noise_groups={mode!r} is not an assignment; allowed: {NOISE_GROUP_ASSIGNMENTS} or a list of ints")
    groups = [int(group) for group in mode]
    if len(groups) != n_scenarios:
        raise ValueError(f"noise_groups has {len(groups)} entries for {n_scenarios} scenarios; give one per scenario")
    if any(not 0 <= group < n_groups for group in groups):
        raise ValueError(f"noise_groups={groups!r} must lie in [0, {n_groups - 1}] (one of the {n_groups} conditions)")
    return groups


def evaluation_episodes(
    n_scenarios: int, n_groups: int | None, noise_groups: str | Sequence[int] = "round_robin", seed: int = 0
) -> list[tuple[int, int | None, int]]:
    """The episodes of an evaluation, in order: ``(scenario index, noise group or None, reset seed)``.

    Without noise (``n_groups`` ``None``) each scenario once, with :func:`scenario_seed`. With ``noise_groups="all"``
    every scenario under every condition, scenario-major (``n_scenarios * n_groups`` episodes), each pair with its
    :func:`pair_seed`; otherwise each scenario once under the condition of :func:`assign_noise_groups`, with
    :func:`scenario_seed`.

    :param n_scenarios: number of scenarios
    :param n_groups: number of noise conditions J (``None``: no noise)
    :param noise_groups: ``"all"``, ``"round_robin"``, ``"random"`` or one group per scenario
    :param seed: the suite seed
    """
    if n_groups is None:
        return [(index, None, scenario_seed(seed, index)) for index in range(n_scenarios)]
    if isinstance(noise_groups, str) and noise_groups == "all":
        return [
            (index, group, pair_seed(seed, index, group)) for index in range(n_scenarios) for group in range(int(n_groups))
        ]
    groups = assign_noise_groups(n_scenarios, int(n_groups), noise_groups, seed)
    return [(index, group, scenario_seed(seed, index)) for index, group in enumerate(groups)]

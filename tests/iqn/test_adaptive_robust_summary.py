"""The summary of benchmarks/bench_adaptive_robust.py on made-up units: one entry per method and noise setting over
its seeds (a sweep folder at two levels is not pooled), with the SR and the worst-condition SR per strategy."""

from __future__ import annotations

import pytest

from benchmarks import bench_adaptive_robust as bench


def _unit(successes: list[int]) -> dict:
    """A unit of 2 scenarios x 2 conditions: its episodes (scenario, condition, success) and summary."""
    episodes = [(scenario, condition, successes[2 * scenario + condition]) for scenario in (0, 1) for condition in (0, 1)]
    by_condition = {str(c): sum(v for _, cc, v in episodes if cc == c) / 2 for c in (0, 1)}
    summary = {"SR": sum(successes) / 4, "SR_by_condition": by_condition, "SR_worst": min(by_condition.values())}
    return {"episodes": episodes, "summary": summary}


def test_over_seeds_is_per_method_and_setting_with_the_worst_condition_sr():
    units, labels = {}, {}
    for level, greedy in (("0.4", [1, 1, 1, 0]), ("0.2", [1, 0, 1, 0])):
        setting = f"IQN:gaussian+poisson-{level}"
        for seed in (0, 1):
            label = f"{setting}/seed_{seed}"
            labels.setdefault(setting, []).append(label)
            units[f"{label}|greedy"] = _unit(greedy)
            units[f"{label}|adaptive"] = _unit([0, 0, 0, 0])
            units[f"{label}|adaptive_robust"] = _unit([1, 0, 1, 0] if seed == 0 else [1, 1, 1, 0])
    over = bench.summarise(units, labels)["over_seeds"]
    assert sorted(over) == ["IQN:gaussian+poisson-0.2", "IQN:gaussian+poisson-0.4"]
    at_04 = over["IQN:gaussian+poisson-0.4"]
    assert at_04["SR"]["greedy"]["mean"] == pytest.approx(0.75) and at_04["SR_worst"]["greedy"]["mean"] == pytest.approx(0.5)
    assert over["IQN:gaussian+poisson-0.2"]["SR_worst"]["greedy"]["mean"] == pytest.approx(0.0)
    # adaptive_robust - greedy, worst condition: seed 0 (0.0 vs 0.5) and seed 1 (0.5 vs 0.5)
    assert at_04["paired_SR_worst"]["adaptive_robust - greedy"]["mean"] == pytest.approx(-0.25)
    assert at_04["paired"]["adaptive - greedy"]["mean"] == pytest.approx(-0.75)

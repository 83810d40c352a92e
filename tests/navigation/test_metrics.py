"""Metrics on hand-built episode records, including all-failure and all-timeout suites."""

import math

import numpy as np
import pytest

from sb3_driqn.navigation.metrics import (
    EpisodeRecord,
    aggregate_summaries,
    discounted_return,
    format_metric,
    metric_score,
    normalize_outcome,
    summarize_by_noise_group,
    summarize_episodes,
)


def record(outcome, length=10, fcr=0.0, energy=None, group=None, scenario=0):
    return EpisodeRecord(
        scenario_id=scenario,
        outcome=outcome,
        length=length,
        discounted_return=fcr,
        time=float(length),
        energy=float(length if energy is None else energy),
        noise_group=group,
    )


def test_discounted_return():
    assert discounted_return([1.0, 1.0, 1.0], gamma=0.99) == pytest.approx(1 + 0.99 + 0.99**2)
    assert discounted_return([5.0, -2.0], gamma=0.0) == 5.0
    assert discounted_return([]) == 0.0
    with pytest.raises(ValueError, match="gamma"):
        discounted_return([1.0], gamma=1.5)


def test_mixed_suite_rates_and_success_only_averages():
    episodes = [
        record("success", length=40, fcr=50.0, energy=60.0),
        record("success", length=60, fcr=30.0, energy=100.0),
        record("collision", length=20, fcr=-45.0, energy=30.0),
        record("timeout", length=1000, fcr=-99.0, energy=900.0),
    ]
    summary = summarize_episodes(episodes)
    assert (summary["SR"], summary["CR"], summary["TR"]) == (0.5, 0.25, 0.25)
    assert summary["FCR"] == pytest.approx((50 + 30 - 45 - 99) / 4)
    assert summary["AT"] == 50.0 and summary["AE"] == 80.0  # successful episodes only
    assert summary["n_success"] == 2 and summary["mean_length"] == pytest.approx(280.0)


def test_all_collisions_leave_time_and_energy_undefined():
    summary = summarize_episodes([record("collision", fcr=-50.0), record("collision", fcr=-48.0)])
    assert (summary["SR"], summary["CR"], summary["TR"]) == (0.0, 1.0, 0.0)
    assert summary["AT"] is None and summary["AE"] is None
    assert format_metric(summary["AT"]) == "n/a" and format_metric(summary["CR"]) == "1.00"


def test_all_timeouts():
    summary = summarize_episodes([record("timeout", length=1000, fcr=-99.99)] * 3)
    assert summary["TR"] == 1.0 and summary["SR"] == 0.0 and summary["AT"] is None
    assert summary["FCR"] == pytest.approx(-99.99)


def test_outcome_names_of_the_original_code_and_bad_values():
    assert normalize_outcome("reach goal") == "success" and normalize_outcome("too long episode") == "timeout"
    with pytest.raises(ValueError, match="not an episode outcome"):
        record("crashed")
    with pytest.raises(ValueError, match="at least one episode"):
        summarize_episodes([])
    with pytest.raises(ValueError, match="unknown episode record fields"):
        summarize_episodes([{"scenario_id": 0, "outcome": "success", "length": 1, "discounted_return": 0, "foo": 1}])


def test_records_from_dicts_and_to_dict_round_trip():
    original = record("success", group=1)
    original.trajectory = np.zeros((11, 2))
    as_dict = original.to_dict()
    assert "trajectory" not in as_dict and as_dict["noise_group"] == 1
    assert summarize_episodes([as_dict]) == summarize_episodes([original])
    assert len(original.to_dict(include_trajectory=True)["trajectory"]) == 11


def test_summary_by_noise_group():
    episodes = [record("success", group=0), record("collision", group=1), record("collision", group=1)]
    per_group = summarize_by_noise_group(episodes)
    assert per_group[0]["SR"] == 1.0 and per_group[1]["CR"] == 1.0 and per_group[1]["AT"] is None


def test_aggregate_over_seeds_skips_undefined_values():
    summaries = [{"SR": 0.2, "AT": 100.0}, {"SR": 0.4, "AT": None}, {"SR": 0.6, "AT": math.nan}]
    aggregated = aggregate_summaries(summaries, metrics=("SR", "AT", "AE"))
    assert aggregated["SR"]["mean"] == pytest.approx(0.4)
    assert aggregated["SR"]["std"] == pytest.approx(0.2), "the sample std (ddof=1) of 0.2, 0.4, 0.6"
    assert aggregated["AT"] == {"mean": 100.0, "std": None, "n": 1}, "one value has no sample std"
    assert aggregated["AE"] == {"mean": None, "std": None, "n": 0}


def test_metric_score_direction():
    assert metric_score("SR", 0.5) > metric_score("SR", 0.4)
    assert metric_score("CR", 0.1) > metric_score("CR", 0.2)
    assert metric_score("AT", None) == -math.inf
    with pytest.raises(ValueError, match="not a summary metric"):
        metric_score("XX", 1.0)


def test_summary_has_the_sr_per_condition_and_the_worst_condition():
    episodes = [
        EpisodeRecord(0, "success", 10, 1.0, noise_group=0, noise_condition="gaussian"),
        EpisodeRecord(1, "collision", 10, 1.0, noise_group=0, noise_condition="gaussian"),
        EpisodeRecord(0, "success", 10, 1.0, noise_group=1, noise_condition="poisson"),
        EpisodeRecord(1, "success", 10, 1.0, noise_group=1, noise_condition="poisson"),
    ]
    summary = summarize_episodes(episodes)
    assert summary["SR_by_condition"] == {"gaussian": 0.5, "poisson": 1.0}
    assert summary["SR_worst"] == 0.5 and summary["worst_condition"] == "gaussian" and summary["SR"] == 0.75
    clean = summarize_episodes([record("success"), record("collision")])
    assert clean["SR_worst"] == clean["SR"] == 0.5 and "SR_by_condition" not in clean
    aggregated = aggregate_summaries([summary, summary], metrics=("SR[poisson]", "SR_worst"))
    assert aggregated["SR[poisson]"]["mean"] == 1.0 and aggregated["SR_worst"] == {"mean": 0.5, "std": 0.0, "n": 2}

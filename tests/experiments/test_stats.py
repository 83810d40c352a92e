"""The statistics over seeds (sb3_driqn.experiments.stats): Student-t intervals against scipy, the exact sign-flip
test, the percentile bootstrap, paired comparisons and the smoothing of learning curves."""

import math

import numpy as np
import pytest

from sb3_driqn.experiments.stats import exponential_moving_average


def test_exponential_moving_average():
    values = np.array([1.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(exponential_moving_average(values, span=25), values)  # no bias toward zero
    step = np.array([0.0, 0.0, 1.0, 1.0, 1.0])
    smoothed = exponential_moving_average(step, span=3)  # alpha = 0.5
    np.testing.assert_allclose(smoothed[:2], 0.0)
    assert smoothed[2] == pytest.approx(1.0 / (1 + 0.5 + 0.25))
    assert np.all(np.diff(smoothed[2:]) > 0) and smoothed[-1] < 1.0
    np.testing.assert_allclose(exponential_moving_average(step, span=1), step)
    batch = exponential_moving_average(np.stack([step, 2 * step]), span=3)
    np.testing.assert_allclose(batch[1], 2 * smoothed)
    with_nan = exponential_moving_average(np.array([np.nan, 2.0, np.nan, 4.0]), span=3)
    assert math.isnan(with_nan[0]) and with_nan[1] == 2.0 and with_nan[2] == 2.0
    with pytest.raises(ValueError, match="span"):
        exponential_moving_average(step, span=0.5)


def test_bootstrap_ci_is_the_percentile_interval_of_resampled_means():
    from sb3_driqn.experiments.stats import bootstrap_ci

    values = [0.47, 0.87, 0.87, 0.73, 0.67]
    low, high = bootstrap_ci(values, n_resamples=20_000, seed=3)
    # the same interval by hand: percentiles of the means of 200,000 resamples with replacement
    rng = np.random.default_rng(0)
    means = np.asarray(values)[rng.integers(0, 5, size=(200_000, 5))].mean(axis=1)
    assert low == pytest.approx(np.percentile(means, 2.5), abs=0.01)
    assert high == pytest.approx(np.percentile(means, 97.5), abs=0.01)
    assert min(values) <= low < np.mean(values) < high <= max(values)
    assert bootstrap_ci(values, n_resamples=20_000, seed=3) == (low, high), "the same seed gives the same interval"
    narrower = bootstrap_ci(values, confidence=0.5, seed=3)
    assert low < narrower[0] < narrower[1] < high


def test_bootstrap_ci_of_equal_values_is_that_value_and_bad_input_is_refused():
    from sb3_driqn.experiments.stats import bootstrap_ci

    assert bootstrap_ci([1.0, 1.0, 1.0]) == (1.0, 1.0)
    assert bootstrap_ci([0.3]) == (0.3, 0.3)
    with pytest.raises(ValueError, match="non-empty 1-D"):
        bootstrap_ci([])
    with pytest.raises(ValueError, match="must be finite"):
        bootstrap_ci([0.5, float("nan")])
    with pytest.raises(ValueError, match=r"confidence=1\.5 must be a number in \(0, 1\)"):
        bootstrap_ci([0.1, 0.2], confidence=1.5)


def test_t_interval_matches_scipy_student_t():
    from scipy import stats

    from sb3_driqn.experiments.stats import t_interval

    values = [0.10, 0.53, 0.57, 0.36, 0.53]
    for confidence in (0.95, 0.8):
        expected = stats.t.interval(confidence, df=4, loc=np.mean(values), scale=stats.sem(values))
        assert t_interval(values, confidence) == pytest.approx(expected, rel=1e-12)
    assert t_interval(values) == pytest.approx((0.1754, 0.6606), abs=1e-4)
    assert t_interval([0.4, 0.4, 0.4]) == (pytest.approx(0.4), pytest.approx(0.4))
    assert all(math.isnan(bound) for bound in t_interval([0.3])), "undefined with one value"
    with pytest.raises(ValueError, match="confidence"):
        t_interval(values, confidence=95)
    with pytest.raises(ValueError, match="finite"):
        t_interval([0.1, math.nan])


def test_sign_flip_p_value_is_exact_for_small_n():
    import itertools

    from sb3_driqn.experiments.stats import sign_flip_p_value

    differences = np.array([-0.38, -0.30, -0.13, -0.24, 0.05])
    observed = abs(differences.mean())
    flips = [abs(np.mean(np.array(signs) * differences)) for signs in itertools.product((-1, 1), repeat=5)]
    expected = sum(value >= observed - 1e-12 for value in flips) / 32
    assert sign_flip_p_value(differences) == expected == 4 / 32
    assert sign_flip_p_value([-0.2, -0.1, -0.3, -0.25, -0.15]) == 2 / 32, "all one sign: the smallest p for 5 pairs"
    assert sign_flip_p_value([0.0, 0.0, 0.0]) == 1.0
    sampled = sign_flip_p_value(np.linspace(-0.1, 0.5, 20), n_resamples=20_000, seed=1)
    assert 0.0 < sampled < 0.01, "20 pairs are sampled, not enumerated"


def test_format_signed_writes_a_real_minus_and_no_negative_zero():
    from sb3_driqn.experiments.stats import format_signed

    assert format_signed(-0.256) == "\u22120.26"
    assert format_signed(0.256, 1) == "0.3"
    assert format_signed(-0.001) == "0.00", "a value that rounds to zero loses its sign"
    assert format_signed(-12.0, 0) == "\u221212"


def test_paired_difference_pairs_by_seed_and_writes_the_sentence():
    from sb3_driqn.experiments.stats import format_paired_difference, paired_difference

    driqn = {0: 0.10, 1: 0.53, 2: 0.57, 3: 0.36, 4: 0.53, 9: 0.99}
    iqn = {4: 0.70, 3: 0.60, 2: 0.70, 1: 0.80, 0: 0.48}
    result = paired_difference(driqn, iqn)
    assert result["seeds"] == [0, 1, 2, 3, 4] and result["n"] == 5, "seed 9 has no pair"
    assert result["mean"] == pytest.approx(-0.238) and result["p_value"] == 2 / 32
    assert result["low"] < result["mean"] < result["high"] < 0
    sentence = format_paired_difference("DRIQN", "IQN", result)
    assert sentence == "DRIQN \u2212 IQN: \u22120.24 [\u22120.36, \u22120.12], p = 0.062 (5 paired seeds)"
    with pytest.raises(ValueError, match="share no seed"):
        paired_difference({0: 1.0}, {1: 1.0})
    with pytest.raises(ValueError, match="align"):
        paired_difference([0.1, 0.2], [0.3])


def test_welch_difference_is_welchs_interval_and_an_exact_permutation_test_over_runs():
    from itertools import combinations

    from scipy.stats import t

    from sb3_driqn.experiments.stats import welch_difference

    first, second = [0.9, 0.7, 0.8], [0.5, 0.9, 0.2, 0.4, 0.6]
    result = welch_difference(first, second)
    a, b = np.asarray(first), np.asarray(second)
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    dof = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))  # Welch-Satterthwaite
    half = t.ppf(0.975, dof) * math.sqrt(va + vb)
    assert result["mean"] == pytest.approx(a.mean() - b.mean())
    assert (result["low"], result["high"]) == pytest.approx((a.mean() - b.mean() - half, a.mean() - b.mean() + half))
    # exact: every way of choosing which 3 of the 8 pooled runs are "first"
    pooled = np.concatenate([a, b])
    observed = abs(a.mean() - b.mean())
    splits = [abs(pooled[list(index)].mean() - np.delete(pooled, list(index)).mean()) for index in combinations(range(8), 3)]
    assert result["p_value"] == pytest.approx(np.mean(np.asarray(splits) >= observed - 1e-12))
    assert (result["n_first"], result["n_second"]) == (3, 5)
    same = welch_difference([0.0, 0.0], [0.0, 0.0, 0.0])
    assert same["mean"] == 0.0 and math.isnan(same["low"]) and same["p_value"] == 1.0
    with pytest.raises(ValueError, match="at least 2 runs per group"):
        welch_difference([0.5], [0.1, 0.2])
    with pytest.raises(ValueError, match="must be finite"):
        welch_difference([0.5, float("nan")], [0.1, 0.2])

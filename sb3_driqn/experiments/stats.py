"""Statistics over seeds, the one home of them in this package: Student-t intervals, the exact sign-flip test,
paired comparisons of two rows, the percentile bootstrap and the smoothing of learning curves.

Over seeds the interval of a mean is the Student-t interval (:func:`t_interval`); two rows are compared by the paired
difference over seeds with its t-interval and an exact sign-flip permutation test (:func:`paired_difference`,
:func:`format_paired_difference`). :func:`bootstrap_ci` (percentile bootstrap) is kept as a named option; with 5
seeds it covers about 83%, not 95%, so it is never called a 95% CI. Learning curves use the bias-corrected
exponential moving average (:func:`exponential_moving_average`).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from sb3_driqn.experiments.presets import get_table
from sb3_driqn.navigation.metrics import is_missing, summary_value

__all__ = [
    "EXACT_PERMUTATION_MAX_N",
    "INTERVALS",
    "bootstrap_ci",
    "compare_by_seed",
    "comparison_sentence",
    "format_comparison",
    "format_number",
    "mean_interval",
    "method_values_by_seed",
    "paired_comparison",
    "sr_intervals",
    "values_by_seed",
    "exponential_moving_average",
    "format_paired_difference",
    "format_signed",
    "paired_difference",
    "sign_flip_p_value",
    "t_interval",
    "welch_difference",
]


def _finite_sample(values: Sequence[float] | np.ndarray, name: str = "values") -> np.ndarray:
    sample = np.asarray(values, dtype=np.float64)
    if sample.ndim != 1 or sample.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D sequence (got shape {sample.shape})")
    if not np.all(np.isfinite(sample)):
        raise ValueError(f"{name} must be finite (got {sample.tolist()})")
    return sample


def _check_confidence(confidence: float) -> float:
    if isinstance(confidence, bool) or not isinstance(confidence, int | float | np.floating) or not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence={confidence!r} must be a number in (0, 1), e.g. 0.95")
    return float(confidence)


def t_interval(values: Sequence[float] | np.ndarray, confidence: float = 0.95) -> tuple[float, float]:
    """Student-t confidence interval of the mean of ``values`` (e.g. one SR per seed).

    ``mean -+ t_{(1 + confidence) / 2, n - 1} * s / sqrt(n)`` with the sample std ``s`` (``ddof=1``). It is the
    interval of every table and page of this package. With one value it is undefined: ``(nan, nan)``.

    :param values: the sample (finite numbers)
    :param confidence: the confidence level in (0, 1)
    :return: ``(low, high)``
    """
    from scipy.stats import t

    sample = _finite_sample(values)
    confidence = _check_confidence(confidence)
    if sample.size < 2:
        return math.nan, math.nan
    mean = float(np.mean(sample))
    half_width = (
        float(t.ppf(0.5 + confidence / 2.0, df=sample.size - 1)) * float(np.std(sample, ddof=1)) / math.sqrt(sample.size)
    )
    return mean - half_width, mean + half_width


#: Up to this many pairs the sign-flip test enumerates all 2^n sign vectors (exact, 2^16 x 16 floats); above, it samples.
EXACT_PERMUTATION_MAX_N = 16


def sign_flip_p_value(differences: Sequence[float] | np.ndarray, n_resamples: int = 100_000, seed: int = 0) -> float:
    """Two-sided p-value of the paired sign-flip permutation test that the mean difference is 0.

    Under the null hypothesis each paired difference is as likely to have either sign; the p-value is the fraction of
    the ``2^n`` sign assignments whose mean difference is at least as far from 0 as the observed one (the observed
    assignment included, so it is never 0). For ``n <= 16`` all assignments are enumerated and the p-value is exact;
    for larger ``n`` it is estimated from ``n_resamples`` random assignments (``(1 + hits) / (1 + n_resamples)``).
    With n pairs the smallest possible exact p-value is ``2 / 2^n`` (0.0625 for 5 seeds).

    :param differences: the paired differences (e.g. SR of method A minus SR of method B, per seed)
    :param n_resamples: random sign assignments when ``n > 16``
    :param seed: seed of those
    """
    sample = _finite_sample(differences, "differences")
    n = sample.size
    observed = abs(float(np.mean(sample)))
    tolerance = 1e-12 * max(1.0, float(np.max(np.abs(sample))))
    if n <= EXACT_PERMUTATION_MAX_N:
        codes = np.arange(2**n, dtype=np.int64)[:, None]
        signs = 1.0 - 2.0 * ((codes >> np.arange(n, dtype=np.int64)) & 1)  # (2^n, n), every sign vector once
        means = np.abs(signs @ sample) / n
        return float(np.mean(means >= observed - tolerance))
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, int | np.integer) or n_resamples < 1:
        raise ValueError(f"n_resamples={n_resamples!r} must be a positive integer")
    rng = np.random.default_rng(seed)
    hits = 0
    for start in range(0, int(n_resamples), 10_000):  # in blocks, so memory stays small for many pairs
        signs = rng.choice(np.array([-1.0, 1.0]), size=(min(10_000, int(n_resamples) - start), n))
        hits += int(np.sum(np.abs(signs @ sample) / n >= observed - tolerance))
    return (1 + hits) / (1 + int(n_resamples))


def paired_difference(
    first: Mapping[Any, float] | Sequence[float], second: Mapping[Any, float] | Sequence[float], confidence: float = 0.95
) -> dict[str, Any]:
    """The paired comparison of two rows over seeds: mean difference ``first - second``, its Student-t interval
    (:func:`t_interval` of the per-seed differences) and the exact sign-flip permutation p-value
    (:func:`sign_flip_p_value`).

    :param first: values per seed, as ``{seed: value}`` (paired by seed; seeds missing from either side are left out)
        or as a sequence aligned with ``second``
    :param second: the same for the other row
    :param confidence: the interval's confidence level
    :return: ``{"n", "seeds" (or None for sequences), "differences", "mean", "low", "high", "p_value", "confidence"}``
    """
    if isinstance(first, Mapping) != isinstance(second, Mapping):
        raise ValueError("first and second must both be {seed: value} mappings or both be sequences")
    if isinstance(first, Mapping):
        seeds = sorted(set(first) & set(second), key=str)
        if not seeds:
            raise ValueError(
                f"first and second share no seed (first: {sorted(first, key=str)}, second: {sorted(second, key=str)})"
            )
        differences = np.array([float(first[seed]) - float(second[seed]) for seed in seeds])
    else:
        if len(first) != len(second):
            raise ValueError(f"first has {len(first)} values and second {len(second)}; paired values must align")
        seeds = None
        differences = np.asarray(first, dtype=np.float64) - np.asarray(second, dtype=np.float64)
    differences = _finite_sample(differences, "differences")
    low, high = t_interval(differences, confidence)
    return {
        "n": int(differences.size),
        "seeds": seeds,
        "differences": differences.tolist(),
        "mean": float(np.mean(differences)),
        "low": low,
        "high": high,
        "p_value": sign_flip_p_value(differences),
        "confidence": float(confidence),
    }


def welch_difference(
    first: Sequence[float] | np.ndarray, second: Sequence[float] | np.ndarray, confidence: float = 0.95
) -> dict[str, Any]:
    """The comparison of two groups of runs that share no randomness: the difference of their means ``first -
    second``, Welch's t-interval (``scipy.stats.ttest_ind(equal_var=False)``) and the two-sided permutation test of
    the absolute difference in means over runs (``scipy.stats.permutation_test``: exact, every split of the pooled runs, when
    there are at most 10,000 of them).

    :param first: one value per run of the first group (at least 2)
    :param second: the same for the second group
    :param confidence: the interval's confidence level
    :return: ``{"n_first", "n_second", "mean", "low", "high", "p_value", "confidence"}``; the interval is NaN when
        both groups have no spread (Welch's interval is undefined then), the p-value is still exact
    """
    from scipy import stats  # imported here so that the module loads fast

    confidence = _check_confidence(confidence)
    first_sample = _finite_sample(first, "first")
    second_sample = _finite_sample(second, "second")
    if first_sample.size < 2 or second_sample.size < 2:
        raise ValueError(
            f"Welch's interval needs at least 2 runs per group (first has {first_sample.size}, second {second_sample.size})"
        )
    difference = float(first_sample.mean() - second_sample.mean())
    if first_sample.std() == 0.0 and second_sample.std() == 0.0:
        low = high = math.nan
    else:
        with warnings.catch_warnings():  # scipy's note on nearly identical values in one group: the interval stands
            warnings.simplefilter("ignore", RuntimeWarning)
            interval = stats.ttest_ind(first_sample, second_sample, equal_var=False).confidence_interval(confidence)
        low, high = float(interval.low), float(interval.high)
    test = stats.permutation_test(
        (first_sample, second_sample),
        # two-sided as |difference| >= |observed| (scipy's "two-sided" doubles the smaller tail instead, which differs
        # when the groups' sizes make the null distribution asymmetric)
        lambda x, y, axis: np.abs(np.mean(x, axis=axis) - np.mean(y, axis=axis)),
        permutation_type="independent",
        alternative="greater",
        n_resamples=10_000,
        vectorized=True,
        random_state=0,
    )
    return {
        "n_first": int(first_sample.size),
        "n_second": int(second_sample.size),
        "mean": difference,
        "low": low,
        "high": high,
        "p_value": float(test.pvalue),
        "confidence": confidence,
    }


def format_signed(value: float, digits: int = 2) -> str:
    """``value`` with ``digits`` decimals as the reports write numbers: a real minus sign, and never "−0.00".

    :param value: the number
    :param digits: decimals
    """
    text = f"{value:.{digits}f}"
    if float(text) == 0.0:
        text = f"{0.0:.{digits}f}"  # no "-0.00"
    return text.replace("-", "\u2212")


def format_paired_difference(first: str, second: str, comparison: Mapping[str, Any], digits: int = 2) -> str:
    """The sentence of a paired comparison, e.g. ``"DRIQN − IQN: −0.25 [−0.50, 0.00], p = 0.06 (5 paired seeds)"``.

    :param first: the name of the first row
    :param second: the name of the second row
    :param comparison: the result of :func:`paired_difference`
    :param digits: decimals of the difference and its interval
    """
    mean = format_signed(comparison["mean"], digits)
    if is_missing(comparison["low"]):
        interval = "[interval undefined with one pair]"
    else:
        interval = f"[{format_signed(comparison['low'], digits)}, {format_signed(comparison['high'], digits)}]"
    p_value = float(comparison["p_value"])
    p_text = f"{p_value:.2f}" if p_value >= 0.095 else f"{p_value:.3f}"
    n = int(comparison["n"])
    return f"{first} \u2212 {second}: {mean} {interval}, p = {p_text} ({n} paired seed{'s' if n != 1 else ''})"


def bootstrap_ci(
    values: Sequence[float] | np.ndarray, confidence: float = 0.95, n_resamples: int = 10_000, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``values`` (e.g. one SR per seed): a named option, not the default.

    With few values it is too narrow: for 5 normal values a nominal 95% percentile interval covers the mean about
    83% of the time, so it is never reported as a 95% CI; :func:`t_interval` is the default interval.

    Uses :func:`scipy.stats.bootstrap` (percentile method: BCa is undefined when every resample mean is equal,
    as for 5 seeds that all reached SR 1). One value gives ``(value, value)``.

    :param values: the sample (finite numbers)
    :param confidence: the confidence level in (0, 1)
    :param n_resamples: bootstrap resamples
    :param seed: seed of the resampling (the interval is reproducible)
    :return: ``(low, high)``
    """
    from scipy.stats import bootstrap

    sample = _finite_sample(values)
    confidence = _check_confidence(confidence)
    if sample.size == 1 or np.all(sample == sample[0]):
        return float(sample[0]), float(sample[0])
    result = bootstrap(
        (sample,),
        np.mean,
        confidence_level=confidence,
        n_resamples=int(n_resamples),
        method="percentile",
        random_state=np.random.default_rng(seed),
    )
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def exponential_moving_average(values: Sequence[float] | np.ndarray, span: float = 25.0) -> np.ndarray:
    """Bias-corrected exponential moving average along the last axis (like pandas ``ewm(span).mean()``).

    ``alpha = 2 / (span + 1)``; the value at ``t`` is ``sum_k (1-alpha)^k x_{t-k} / sum_k (1-alpha)^k`` over the
    defined (non-NaN) past values, so the start is not pulled toward zero or toward the first value. A
    ``span`` of 1 returns the input. Leading NaNs stay NaN.

    :param values: the raw curve(s), shape ``(..., T)``
    :param span: the EMA span in evaluation points (the paper's smoothing factor; 25 by default)
    """
    if not span >= 1.0:
        raise ValueError(f"span={span!r} must be >= 1")
    values = np.asarray(values, dtype=np.float64)
    if values.ndim == 0:
        raise ValueError("values must have at least one dimension")
    decay = 1.0 - 2.0 / (span + 1.0)
    smoothed = np.full_like(values, np.nan)
    weighted_sum = np.zeros(values.shape[:-1])
    weight_total = np.zeros(values.shape[:-1])
    for t in range(values.shape[-1]):
        current = values[..., t]
        defined = ~np.isnan(current)
        weighted_sum = decay * weighted_sum + np.where(defined, current, 0.0)
        weight_total = decay * weight_total + defined
        with np.errstate(invalid="ignore", divide="ignore"):
            smoothed[..., t] = np.where(weight_total > 0, weighted_sum / np.where(weight_total > 0, weight_total, 1.0), np.nan)
    return smoothed


# ----------------------------------------------------------------------------------------------------------------------
# Over the run records of a sweep (``result.json`` contents): values per seed, intervals, paired comparisons
# ----------------------------------------------------------------------------------------------------------------------


def method_values_by_seed(records: dict[str, dict], method: str, source: str, strategy: str, metric: str) -> dict[int, float]:
    """``{seed: value}`` of one entry of one evaluation of ``method``'s runs (missing entries left out)."""
    values = {}
    for record in records.values():
        if record.get("method") != method:
            continue
        entry = (record.get(source) or {}).get(strategy)
        value = None if entry is None else summary_value(entry, metric)
        if not is_missing(value):
            values[int(record["seed"])] = float(value)
    return dict(sorted(values.items()))


def mean_interval(values: dict[int, float], confidence: float = 0.95) -> dict[str, Any]:
    """``{"seeds", "values", "mean", "low", "high"}`` of ``{seed: value}``: the mean and its Student-t interval
    (NaN with fewer than 2 values)."""
    sample = list(values.values())
    low, high = t_interval(sample, confidence) if len(sample) >= 2 else (math.nan, math.nan)
    return {
        "seeds": list(values),
        "values": sample,
        "mean": sum(sample) / len(sample) if sample else math.nan,
        "low": low,
        "high": high,
    }


def compare_by_seed(first: dict[int, float], baseline: dict[int, float], confidence: float = 0.95) -> dict[str, Any] | None:
    """The paired comparison ``first - baseline`` over their common seeds (``None`` with fewer than 2)."""
    if len(set(first) & set(baseline)) < 2:
        return None
    return paired_difference(first, baseline, confidence)


def format_number(value: float, digits: int = 2) -> str:
    """``value`` as the project's reports write numbers (a real minus, no "−0.00"); "n/a" when missing."""
    return "n/a" if value is None or not math.isfinite(value) else format_signed(value, digits)


def format_comparison(comparison: dict[str, Any] | None) -> str:
    """A paired comparison as ``"+0.09 [−0.03, +0.21]"`` (signed, a real minus); ``"n/a"`` for ``None``."""
    if comparison is None:
        return "n/a"
    return f"{comparison['mean']:+.2f} [{comparison['low']:+.2f}, {comparison['high']:+.2f}]".replace("-", "−")


#: Intervals over seeds: the Student-t interval (the default) or the percentile bootstrap (a named option).
INTERVALS = ("t", "bootstrap")


def values_by_seed(
    results: dict[str, Any], source: str, metric: str = "SR", table: int | str = 1
) -> dict[str, dict[int, float]]:
    """Per row of ``table`` (Table 1 by default; a table number or a study's name): ``{seed: value}`` of one summary
    entry (``"SR"``, ``"SR_worst"``, ``"SR[gaussian]"``, or of the sonar reliance: ``"SR_clean"``, ``"SR_blanked"``,
    ``"SR_drop"``) in one evaluation of the run records.

    :param results: the run records (``run_id -> result.json`` contents, one noise setting)
    :param source: ``"final"``, ``"heldout"``, ``"heldout_sonar"``, or ``"best"``/``"best_sonar"`` of
        :func:`_best_heldout_records`
    :param metric: the entry
    :param table: whose rows
    """
    spec = get_table(table)
    found: dict[str, dict[int, float]] = {}
    for _, record in sorted(results.items()):
        for method, strategy in spec.rows:
            entry = (record.get(source) or {}).get(strategy or "none") if record.get("method") == method else None
            value = None if entry is None else summary_value(entry, metric)
            if not is_missing(value):
                found.setdefault(spec.row_label(method, strategy), {})[int(record.get("seed", 0))] = float(value)
    order = [spec.row_label(method, strategy) for method, strategy in spec.rows]
    return {label: found[label] for label in order if label in found}


def sr_intervals(
    results: dict[str, Any],
    source: str,
    confidence: float = 0.95,
    interval: str = "t",
    metric: str = "SR",
    table: int | str = 1,
) -> dict[str, dict[str, Any]]:
    """Per table row: the values per seed of ``metric`` (default SR), their mean and an interval of the mean over seeds.

    :param results: the run records
    :param source: which evaluation (see :func:`values_by_seed`)
    :param confidence: the confidence level
    :param interval: ``"t"``: the Student-t interval (:func:`~sb3_driqn.navigation.metrics.t_interval`; undefined, NaN,
        for one run), or ``"bootstrap"``: the percentile bootstrap (:func:`~sb3_driqn.navigation.metrics.bootstrap_ci`;
        too narrow for few seeds: about 83% coverage for 5, so never a 95% CI)
    :param metric: the summary entry
    :param table: whose rows (Table 1 by default)
    :return: ``{row: {"seeds", "values", "mean", "low", "high", "n"}}``
    """
    if interval not in INTERVALS:
        raise ValueError(f"interval={interval!r} is not an interval; allowed: {', '.join(map(repr, INTERVALS))}")
    intervals = {}
    for label, per_seed in values_by_seed(results, source, metric, table).items():
        values = list(per_seed.values())
        low, high = (t_interval if interval == "t" else bootstrap_ci)(values, confidence=confidence)
        intervals[label] = {
            "seeds": list(per_seed),
            "values": values,
            "mean": float(np.mean(values)),
            "low": low,
            "high": high,
            "n": len(values),
        }
    return intervals


def paired_comparison(
    results: dict[str, Any],
    first: str,
    second: str,
    source: str = "heldout",
    metric: str = "SR",
    confidence: float = 0.95,
    table: int | str = 1,
) -> dict[str, Any]:
    """The paired comparison of two Table 1 rows over seeds: the difference ``first - second`` of ``metric`` per seed,
    its mean, Student-t interval and exact sign-flip permutation p-value
    (:func:`~sb3_driqn.navigation.metrics.paired_difference`); seeds are paired by number.

    :raises ValueError: a row without values, or two rows without a common seed
    """
    by_seed = values_by_seed(results, source, metric, table)
    for label in (first, second):
        if label not in by_seed:
            raise ValueError(f"row {label!r} has no {metric} in {source!r}; rows with values: {sorted(by_seed)}")
    return paired_difference(by_seed[first], by_seed[second], confidence=confidence)


def comparison_sentence(
    results: dict[str, Any], first: str, second: str, source: str = "heldout", metric: str = "SR", table: int | str = 1
) -> str:
    """:func:`paired_comparison` as a sentence: ``"DRIQN-greedy − IQN-greedy: −0.25 [−0.50, 0.00], p = 0.06 (5 paired
    seeds)"``."""
    return format_paired_difference(first, second, paired_comparison(results, first, second, source, metric, table=table))

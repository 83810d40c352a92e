"""Navigation metrics of the paper (METHOD section 6): per-episode records and the summary SR, CR, TR, FCR, AT, AE.

An episode ends in one of three outcomes: ``success`` (goal reached), ``collision`` or ``timeout`` (cut at the
step limit). Over a set of episodes:

- SR, CR, TR: the fractions of episodes with each outcome (they sum to 1);
- FCR: the mean discounted return ``sum_t gamma^t r_t`` (gamma 0.99), over all episodes;
- AT, AE: the mean time (s) and energy of the *successful* episodes only. With no success they are undefined:
  ``None`` here, ``"n/a"`` in tables (never 0, never NaN).

Under noise the summary also has the SR of each noise condition (``SR_by_condition``) and the worst of them
(``SR_worst``, with ``worst_condition``): the minimum over conditions of the per-condition SR, what group DRO claims to
improve. A per-condition SR is a table column ``"SR[<condition>]"`` (:func:`summary_value`).

Summaries of several runs (seeds) aggregate to mean and sample standard deviation (``ddof=1``) per metric
(:func:`aggregate_summaries`). Over seeds the interval of a mean is the Student-t interval (:func:`t_interval`); two
rows are compared by the paired difference over seeds with its t-interval and an exact sign-flip permutation test
(:func:`paired_difference`, :func:`format_paired_difference`). :func:`bootstrap_ci` (percentile bootstrap) is kept
as a named option; with 5 seeds it covers about 83%, not 95%, so it is never called a 95% CI. Learning curves use the
bias-corrected exponential moving average (:func:`exponential_moving_average`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "HIGHER_IS_BETTER",
    "METRIC_NAMES",
    "OUTCOMES",
    "EpisodeRecord",
    "WORST_SR",
    "aggregate_summaries",
    "bootstrap_ci",
    "condition_sr_column",
    "discounted_return",
    "exponential_moving_average",
    "format_metric",
    "format_paired_difference",
    "format_signed",
    "higher_is_better",
    "is_missing",
    "metric_score",
    "normalize_outcome",
    "paired_difference",
    "sign_flip_p_value",
    "summarize_by_noise_group",
    "summarize_episodes",
    "summary_value",
    "t_interval",
]

#: The three episode outcomes, in the order used for integer codes (0, 1, 2).
OUTCOMES = ("success", "collision", "timeout")
#: The summary metrics, in the paper's column order.
METRIC_NAMES = ("SR", "CR", "TR", "FCR", "AT", "AE")
#: Direction of each metric: True when a larger value is better.
HIGHER_IS_BETTER = {"SR": True, "CR": False, "TR": False, "FCR": True, "AT": False, "AE": False}
#: The summary entry of the worst-condition SR (the minimum over noise conditions of the per-condition SR).
WORST_SR = "SR_worst"

# Outcome spellings of the original simulator and of our environment's info["outcome"].
_OUTCOME_ALIASES = {
    "success": "success",
    "reach goal": "success",
    "goal": "success",
    "collision": "collision",
    "timeout": "timeout",
    "too long episode": "timeout",
    "truncated": "timeout",
}


def normalize_outcome(outcome: str) -> str:
    """Map an outcome name (ours or the original code's, e.g. ``"reach goal"``) to one of :data:`OUTCOMES`."""
    key = str(outcome).strip().lower()
    if key not in _OUTCOME_ALIASES:
        raise ValueError(f"outcome={outcome!r} is not an episode outcome; allowed: {', '.join(map(repr, OUTCOMES))}")
    return _OUTCOME_ALIASES[key]


def discounted_return(rewards: Sequence[float] | np.ndarray, gamma: float = 0.99) -> float:
    """``sum_t gamma^t r_t`` over one episode's rewards (the paper's FCR of one episode)."""
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma={gamma!r} must be in [0, 1]")
    rewards = np.asarray(rewards, dtype=np.float64).reshape(-1)
    if rewards.size == 0:
        return 0.0
    return float(np.sum(rewards * gamma ** np.arange(rewards.size, dtype=np.float64)))


@dataclass
class EpisodeRecord:
    """One evaluation episode.

    :param scenario_id: which scenario of the suite (its index or name)
    :param outcome: ``"success"``, ``"collision"`` or ``"timeout"``
    :param length: number of actions taken
    :param discounted_return: ``sum_t gamma^t r_t`` (the episode's FCR)
    :param total_reward: the undiscounted sum of rewards
    :param time: episode time in seconds (``length`` actions of 1 s each in the paper's simulator)
    :param energy: total energy ``sum_t |a_t|/max|a| + |w_t|/max|w|``
    :param noise_group: index of the episode's noise condition (``None`` without noise)
    :param noise_condition: name of the episode's noise condition (``None`` without noise)
    :param seed: the seed the episode was reset with
    :param trajectory: robot positions ``(length + 1, 2)`` (start included) when recorded, else ``None``
    :param actions: the action indices ``(length,)`` when recorded, else ``None``
    """

    scenario_id: int | str
    outcome: str
    length: int
    discounted_return: float
    total_reward: float = math.nan
    time: float = math.nan
    energy: float = math.nan
    noise_group: int | None = None
    noise_condition: str | None = None
    seed: int | None = None
    trajectory: np.ndarray | None = field(default=None, repr=False)
    actions: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self.outcome = normalize_outcome(self.outcome)
        if int(self.length) < 0:
            raise ValueError(f"length={self.length!r} must be >= 0")
        self.length = int(self.length)

    @property
    def success(self) -> bool:
        return self.outcome == "success"

    def to_dict(self, include_trajectory: bool = False) -> dict[str, Any]:
        """Plain-type dictionary (JSON-ready); the trajectory and actions only when asked for."""
        data = asdict(self)
        for key in ("trajectory", "actions"):
            value = data.pop(key)
            if include_trajectory:
                data[key] = None if value is None else np.asarray(value).tolist()
        return data

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> EpisodeRecord:
        """Build a record from a dictionary with the field names (unknown keys are an error)."""
        known = set(cls.__dataclass_fields__)
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown episode record fields {sorted(unknown)}; allowed: {sorted(known)}")
        return cls(**dict(data))


def _as_records(episodes: Iterable[EpisodeRecord | Mapping[str, Any]]) -> list[EpisodeRecord]:
    return [episode if isinstance(episode, EpisodeRecord) else EpisodeRecord.from_mapping(episode) for episode in episodes]


def summarize_episodes(episodes: Iterable[EpisodeRecord | Mapping[str, Any]]) -> dict[str, float | int | None]:
    """The paper's summary of a set of episodes.

    Returns ``SR``, ``CR``, ``TR`` (rates), ``FCR`` (mean discounted return over all episodes), ``AT`` and ``AE``
    (mean time and energy over successful episodes; ``None`` when none succeeded), plus ``n_episodes``,
    ``n_success`` and ``mean_length``.

    :param episodes: :class:`EpisodeRecord` objects or dictionaries with their fields
    """
    records = _as_records(episodes)
    if not records:
        raise ValueError("summarize_episodes needs at least one episode (got none)")
    count = len(records)
    outcomes = [record.outcome for record in records]
    successes = [record for record in records if record.success]
    summary: dict[str, Any] = {
        "SR": outcomes.count("success") / count,
        "CR": outcomes.count("collision") / count,
        "TR": outcomes.count("timeout") / count,
        "FCR": float(np.mean([record.discounted_return for record in records])),
        "AT": float(np.mean([record.time for record in successes])) if successes else None,
        "AE": float(np.mean([record.energy for record in successes])) if successes else None,
        "n_episodes": count,
        "n_success": len(successes),
        "mean_length": float(np.mean([record.length for record in records])),
    }
    by_condition = _success_rate_by_condition(records)
    if by_condition:
        worst = min(by_condition, key=by_condition.get)
        summary["SR_by_condition"] = by_condition
        summary[WORST_SR] = by_condition[worst]
        summary["worst_condition"] = worst
    else:  # no noise: one condition, the clean one
        summary[WORST_SR] = summary["SR"]
        summary["worst_condition"] = None
    return summary


def _condition_names(records: Sequence[EpisodeRecord]) -> dict[int, str]:
    """A name per noise group: the condition's name, or ``"<name> (group k)"`` where two groups share a name."""
    names: dict[int, str] = {}
    for record in records:
        if record.noise_group is not None:
            names.setdefault(int(record.noise_group), record.noise_condition or f"group {record.noise_group}")
    taken = [name for name in names.values()]
    return {group: (name if taken.count(name) == 1 else f"{name} (group {group})") for group, name in names.items()}


def _success_rate_by_condition(records: Sequence[EpisodeRecord]) -> dict[str, float]:
    """``{condition name: SR}`` over the episodes of each noise group present, in group order (empty without noise)."""
    names = _condition_names(records)
    rates = {}
    for group in sorted(names):
        outcomes = [record.success for record in records if record.noise_group is not None and record.noise_group == group]
        rates[names[group]] = float(np.mean(outcomes))
    return rates


def condition_sr_column(condition: str) -> str:
    """The table column of the SR under one noise condition: ``"SR[<condition>]"``."""
    return f"SR[{condition}]"


def summary_value(summary: Mapping[str, Any], metric: str) -> Any:
    """One entry of a summary: a metric (``"SR"``, ``"SR_worst"``...) or a per-condition SR ``"SR[<condition>]"``
    (from ``SR_by_condition``; ``None`` when the summary has no such condition)."""
    if metric in summary:
        return summary[metric]
    if metric.startswith("SR[") and metric.endswith("]"):
        return (summary.get("SR_by_condition") or {}).get(metric[3:-1])
    return None


def higher_is_better(metric: str) -> bool:
    """Whether a larger value of ``metric`` is better: the paper's metrics, ``SR_worst`` and ``SR[<condition>]``."""
    if metric in HIGHER_IS_BETTER:
        return HIGHER_IS_BETTER[metric]
    if metric == WORST_SR or (metric.startswith("SR[") and metric.endswith("]")):
        return True
    raise ValueError(
        f"metric={metric!r} is not a summary metric; allowed: {', '.join(METRIC_NAMES)}, {WORST_SR!r} or 'SR[<condition>]'"
    )


def summarize_by_noise_group(
    episodes: Iterable[EpisodeRecord | Mapping[str, Any]],
) -> dict[int | None, dict[str, float | int | None]]:
    """:func:`summarize_episodes` per noise group (key ``None`` for episodes without noise)."""
    groups: dict[int | None, list[EpisodeRecord]] = {}
    for record in _as_records(episodes):
        groups.setdefault(record.noise_group, []).append(record)
    return {group: summarize_episodes(records) for group, records in sorted(groups.items(), key=lambda item: str(item[0]))}


def is_missing(value: Any) -> bool:
    """True for ``None`` and NaN (an undefined metric)."""
    if value is None:
        return True
    try:
        return math.isnan(float(value))
    except (TypeError, ValueError):
        return False


def format_metric(value: float | None, digits: int = 2, missing: str = "n/a") -> str:
    """Format a metric value with ``digits`` decimals; ``missing`` (``"n/a"``) for ``None`` or NaN."""
    if is_missing(value):
        return missing
    return f"{float(value):.{digits}f}"


def metric_score(metric: str, value: float | None) -> float:
    """A "higher is better" score for a metric value (negated for CR, TR, AT, AE; ``-inf`` when undefined)."""
    if metric not in HIGHER_IS_BETTER:
        raise ValueError(f"metric={metric!r} is not a summary metric; allowed: {', '.join(METRIC_NAMES)}")
    if is_missing(value):
        return -math.inf
    return float(value) if HIGHER_IS_BETTER[metric] else -float(value)


def aggregate_summaries(
    summaries: Sequence[Mapping[str, Any]], metrics: Sequence[str] = METRIC_NAMES
) -> dict[str, dict[str, float | int | None]]:
    """Mean and sample standard deviation (``ddof=1``) of each metric over several summaries (e.g. seeds).

    Undefined values (an AT of a run without success) are left out; ``n`` says how many values entered. A metric
    undefined in every run has ``mean`` and ``std`` ``None``; with one value the std is ``None`` (undefined).

    :param summaries: the per-run summaries (dictionaries with metric names)
    :param metrics: which metrics to aggregate (see :func:`summary_value`: ``"SR_worst"`` and ``"SR[<condition>]"``
        too)
    :return: ``{metric: {"mean": ..., "std": ..., "n": ...}}``
    """
    if len(summaries) == 0:
        raise ValueError("aggregate_summaries needs at least one summary (got none)")
    aggregated: dict[str, dict[str, float | int | None]] = {}
    for metric in metrics:
        values = [
            float(summary_value(summary, metric)) for summary in summaries if not is_missing(summary_value(summary, metric))
        ]
        if values:
            std = float(np.std(values, ddof=1)) if len(values) > 1 else None
            aggregated[metric] = {"mean": float(np.mean(values)), "std": std, "n": len(values)}
        else:
            aggregated[metric] = {"mean": None, "std": None, "n": 0}
    return aggregated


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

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
(:func:`aggregate_summaries`); the intervals and tests over seeds are in :mod:`sb3_driqn.experiments.stats`.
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
    "condition_sr_column",
    "discounted_return",
    "format_metric",
    "higher_is_better",
    "is_missing",
    "metric_score",
    "normalize_outcome",
    "summarize_by_noise_group",
    "summarize_episodes",
    "summary_value",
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
    """One entry of a summary: a metric (``"SR"``, ``"SR_worst"``...) or a per-condition value ``"<name>[<condition>]"``
    from the summary's ``<name>_by_condition`` (``"SR[gaussian]"`` from ``SR_by_condition``, ``"SR_drop[gaussian]"``
    from the sonar reliance's ``SR_drop_by_condition``); ``None`` when the summary has no such entry."""
    if metric in summary:
        return summary[metric]
    name, bracket, condition = metric.partition("[")
    if bracket and condition.endswith("]"):
        return (summary.get(f"{name}_by_condition") or {}).get(condition[:-1])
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

"""What the registered analyses share: the QP diagnostics of a run's training log and their table, and the writing
of an analysis (its JSON, its markdown tables, its sentences printed)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from sb3_driqn.common.io import atomic_write_json, atomic_write_text
from sb3_driqn.experiments.plots import read_run_progress
from sb3_driqn.experiments.stats import format_number, format_signed, paired_difference, welch_difference

__all__ = [
    "DIAGNOSTICS",
    "difference_text",
    "finite_mean",
    "number_or_na",
    "qp_diagnostics",
    "qp_table",
    "welch_and_paired",
    "write_analysis",
]


#: The QP diagnostics read from progress.csv (``train/<key>``), when the run logged them.
DIAGNOSTICS = (
    "lambda_entropy",
    "lambda_max",
    "lambda_max_ge_0.9",
    "qp_loss_share",
    "group_grad_cosine",
    "highest_loss_group_weight",
    "qp_eta",
)


def qp_diagnostics(run_dir: Path) -> dict[str, Any]:
    """Means of the QP diagnostics and of each ``lambda_<g>`` over the dumps of a run, all and second half.

    The dumps are the run's whole training log (:func:`sb3_driqn.experiments.plots.read_run_progress`): for a run
    resumed from a checkpoint, its earlier segments (``progress-until-<steps>.csv``) as well as ``progress.csv``.
    """
    log = read_run_progress(run_dir)
    steps = log.get("time/total_timesteps")
    if steps is None:
        return {}
    finite_steps = steps[np.isfinite(steps)]
    half = finite_steps.max() / 2 if finite_steps.size else math.inf
    keys = [key[len("train/") :] for key in log if key.startswith("train/lambda_")]
    keys += [key for key in DIAGNOSTICS if key not in keys]
    result: dict[str, Any] = {}
    for key in keys:
        values = log.get(f"train/{key}")
        if values is None:
            continue
        logged = np.isfinite(values)
        if not logged.any():
            continue
        late = logged & (steps > half)
        result[key] = {
            "mean": float(values[logged].mean()),
            "mean_second_half": float(values[late].mean()) if late.any() else math.nan,
            "dumps": int(logged.sum()),
        }
    return result


def qp_table(qp: dict[str, dict[str, Any]], arms: tuple[str, ...] | list[str]) -> list[str]:
    """Markdown lines of the QP diagnostics of ``qp`` (run id -> :func:`qp_diagnostics`) for the ``arms`` that have
    runs: the mean over seeds of each run's mean over its dumps, all of training / second half; none without runs."""
    runs_by_arm: dict[str, list[dict[str, Any]]] = {}
    for run_id, diagnostics in qp.items():
        runs_by_arm.setdefault(run_id.split("/")[0], []).append(diagnostics)
    lines: list[str] = []
    if runs_by_arm:
        arms = [arm for arm in arms if arm in runs_by_arm]
        keys = sorted({key for runs in runs_by_arm.values() for run in runs for key in run if key.startswith("lambda_")})
        keys = [key for key in keys if key not in DIAGNOSTICS] + list(DIAGNOSTICS)
        lines += [
            "",
            "QP diagnostics: the mean over seeds of each run's mean over its dumps, all of training / second half "
            "(n/a: not logged by those runs).",
            "",
            "| diagnostic | " + " | ".join(arms) + " |",
            "|---|" + "---|" * len(arms),
        ]
        for key in keys:
            cells = []
            for arm in arms:
                found = [run[key] for run in runs_by_arm[arm] if key in run]
                if not found:
                    cells.append("n/a")
                    continue
                digits = 4 if key == "qp_eta" else 2
                overall = format_number(sum(item["mean"] for item in found) / len(found), digits)
                late = format_number(sum(item["mean_second_half"] for item in found) / len(found), digits)
                cells.append(f"{overall} / {late}")
            lines.append(f"| `{key}` | " + " | ".join(cells) + " |")
    return lines


def write_analysis(stem: Path, analysis: dict[str, Any], markdown: str, lines: list[str]) -> None:
    """Write ``<stem>.json`` (the analysis) and ``<stem>.md`` (its tables), atomically, and print the sentences."""
    atomic_write_json(stem.with_name(stem.name + ".json"), analysis)
    atomic_write_text(stem.with_name(stem.name + ".md"), markdown)
    print("\n".join(lines))


def number_or_na(value: float | None, digits: int = 2) -> str:
    """``value`` to ``digits`` decimals, or ``n/a`` for None and NaN."""
    return format_number(value, digits) if value is not None and math.isfinite(value) else "n/a"


def finite_mean(values: list[float]) -> float:
    """The mean of the finite values (NaN when there is none)."""
    finite = [value for value in values if math.isfinite(value)]
    return float(np.mean(finite)) if finite else math.nan


def welch_and_paired(first: list[dict[str, Any]], second: list[dict[str, Any]], metric: str) -> dict[str, Any] | None:
    """``first - second`` in ``metric`` over two arms' runs (dicts with ``seed`` and ``metric``): Welch's interval and
    the permutation test over runs (``"welch"``), and the paired difference by seed where at least 2 seeds are shared
    (``"paired"``, else None); None with fewer than 2 runs a side."""
    if len(first) < 2 or len(second) < 2:
        return None
    welch = welch_difference([run[metric] for run in first], [run[metric] for run in second])
    by_seed = [{run["seed"]: run[metric] for run in side} for side in (first, second)]
    paired = paired_difference(*by_seed) if len(set(by_seed[0]) & set(by_seed[1])) >= 2 else None
    return {"welch": welch, "paired": paired}


def difference_text(comparison: dict[str, Any] | None) -> str:
    """One line for a :func:`welch_and_paired` result."""
    if comparison is None:
        return "fewer than 2 runs"
    welch, paired = comparison["welch"], comparison["paired"]
    text = (
        f"{format_signed(welch['mean'])} [{number_or_na(welch['low'])}, {number_or_na(welch['high'])}], "
        f"p = {number_or_na(welch['p_value'], 3)} (Welch, {welch['n_first']} vs {welch['n_second']} runs)"
    )
    if paired is not None:
        text += (
            f"; paired by seed {format_signed(paired['mean'])} [{number_or_na(paired['low'])}, "
            f"{number_or_na(paired['high'])}], p = {number_or_na(paired['p_value'], 3)}"
        )
    return text

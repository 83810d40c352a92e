"""The pre-registered analysis of the stability confirmation (issue 33 item 4), written with its registration
(``results/stability-confirm/PREREGISTRATION.md``) after its sweep started and before any of its outcomes was read.

The confirmation trains the screen's choice, the soft target update, on IQN and DRIQN (``IQN-soft``, ``DRIQN-soft``)
beside the packaged DQN at gaussian + poisson 0.6 and 0.4, seeds 1000-1004, and evaluates each final model on the
held-out grid (100 scenarios, each under both conditions, greedy). Per run it reads what the screen reads
(:func:`~sb3_driqn.experiments.analysis.stability_screen.run_metrics`: final SR, fallen, the held-out value bias, the
SR spread over the last 10 periodic evaluations, ...) and the periodic ``eval/value_bias``: at the last evaluation
(500,000 steps) and its mean over the last 10.

The registered targets, for IQN-soft and DRIQN-soft:

- **T1**: none of an arm's runs (both levels) fell (final held-out SR < 0.3);
- **T2**: ``eval/value_bias`` at the last periodic evaluation within ±20 in every run of the arm;
- **T3**: per level, the arm's mean SR spread over the last 10 periodic evaluations at most 1.5x DQN's;
- **T4**: per level, the arm's mean final SR at least DQN's (point estimates), with the difference given by Welch's
  95% t-interval and the two-sided permutation test over runs (a paired analysis by seed as secondary).

**Reading rule**: an arm is *confirmed* when T1-T4 all hold. It is *adopted* as the stable default of its
algorithm's navigation entries when it has no fallen run, no run whose last ``eval/value_bias`` exceeds +20, and at
neither level a Welch interval of arm − DQN that lies entirely below 0.

Usage: ``python -m sb3_driqn.experiments.analysis.stability_confirm results/stability-confirm`` writes
``analysis.json`` and ``analysis.md``. It refuses an incomplete study (an arm and level with fewer than 5 finished
runs) unless ``--allow-incomplete``, which marks the output ``"complete": false`` and decides nothing.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from sb3_driqn.experiments.analysis.shared import (
    difference_text,
    finite_mean,
    welch_and_paired,
    write_analysis,
)
from sb3_driqn.experiments.analysis.shared import number_or_na as _number
from sb3_driqn.experiments.analysis.stability_screen import fall_rate_upper_bound, run_metrics
from sb3_driqn.experiments.plots import read_greedy_evaluations
from sb3_driqn.experiments.presets import STABILITY_CONFIRM_METHODS, STUDIES
from sb3_driqn.experiments.sweep import load_results

STUDY = "stability-confirm"
REFERENCE = "DQN"
#: The arms whose targets are tested (DQN is the reference).
ARMS = tuple(method for method in STABILITY_CONFIRM_METHODS if method != REFERENCE)
N_SEEDS = 5
BIAS_LIMIT = 20.0
SPREAD_FACTOR = 1.5
LAST_EVALUATIONS = 10


def levels() -> tuple[float, ...]:
    """The study's noise levels (one setting per level, both conditions at that level)."""
    return tuple(float(np.max(setting.level)) for setting in STUDIES[STUDY].settings)


def periodic_value_bias(run_dir: Path) -> list[tuple[int, float]]:
    """``(timesteps, eval/value_bias)`` of the greedy rows of a run's ``evaluations.csv``, in order of steps (rows
    without a value are left out; none without the file)."""
    if not (run_dir / "evaluations.csv").is_file():
        return []
    return [(int(steps), float(bias)) for steps, bias in zip(*read_greedy_evaluations(run_dir, "value_bias"))]


def confirm_run_metrics(record: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    """The screen's per-run metrics plus the periodic value bias (last, mean of the last 10), the held-out sonar
    reliance under the same noise and the level."""
    metrics = run_metrics(record, run_dir, run_dir)
    biases = periodic_value_bias(run_dir)
    last = [value for _, value in biases[-LAST_EVALUATIONS:]]
    sonar_noise = (record.get("heldout_sonar_noise") or {}).get("greedy") or {}
    return {
        **metrics,
        "level": float(record["setting"]["level"]),
        "eval_value_bias_last": last[-1] if last else math.nan,
        "eval_value_bias_last_steps": biases[-1][0] if biases else None,
        "eval_value_bias_last10_mean": float(np.mean(last)) if len(last) == LAST_EVALUATIONS else math.nan,
        "SR_drop_worst_under_noise": float(sonar_noise.get("SR_drop_worst", math.nan)),
    }


def level_summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    srs = [run["SR"] for run in runs]
    biases = [run["eval_value_bias_last"] for run in runs]
    return {
        "n_runs": len(runs),
        "seeds": [run["seed"] for run in runs],
        "fallen": sum(run["fallen"] for run in runs),
        "learned": sum(run["learned"] for run in runs),
        "SR_mean": finite_mean(srs),
        "SR_worst_seed": min(srs, default=math.nan),
        "SR_worst_condition_mean": finite_mean([run["SR_worst"] for run in runs]),
        "spread_last_10_mean": finite_mean([run["spread_last_10"] for run in runs]),
        "eval_value_bias_min": min((value for value in biases if math.isfinite(value)), default=math.nan),
        "eval_value_bias_max": max((value for value in biases if math.isfinite(value)), default=math.nan),
        "heldout_value_bias_mean": finite_mean([run["value_bias"] for run in runs]),
        "SR_drop_worst_under_noise_mean": finite_mean([run["SR_drop_worst_under_noise"] for run in runs]),
    }


def targets(arm_levels: dict[float, dict[str, Any]], reference: dict[float, dict[str, Any]]) -> dict[str, Any]:
    """T1-T4 and the adoption rule of one arm, from its per-level entries (``summary``, ``runs``,
    ``vs_reference``) and the reference's."""
    runs = [run for entry in arm_levels.values() for run in entry["runs"]]
    biases = [run["eval_value_bias_last"] for run in runs]
    fallen = sum(run["fallen"] for run in runs)
    t1 = bool(runs) and fallen == 0
    t2 = bool(runs) and all(math.isfinite(value) and abs(value) <= BIAS_LIMIT for value in biases)
    t3 = {}
    t4 = {}
    below = {}
    for level, entry in arm_levels.items():
        spread, reference_spread = entry["summary"]["spread_last_10_mean"], reference[level]["summary"]["spread_last_10_mean"]
        t3[level] = math.isfinite(spread) and math.isfinite(reference_spread) and spread <= SPREAD_FACTOR * reference_spread
        t4[level] = entry["summary"]["SR_mean"] >= reference[level]["summary"]["SR_mean"]
        welch = (entry["vs_reference"] or {}).get("welch")
        below[level] = welch is not None and math.isfinite(welch["high"]) and welch["high"] < 0
    no_high_bias = bool(runs) and all(math.isfinite(value) and value <= BIAS_LIMIT for value in biases)
    return {
        "fallen": fallen,
        "n_runs": len(runs),
        "fall_rate_upper_95": fall_rate_upper_bound(fallen, len(runs)) if runs else math.nan,
        "T1_no_falls": t1,
        "T2_bias_within_20": t2,
        "T3_spread_at_most_1.5x_DQN": t3,
        "T4_SR_at_least_DQN": t4,
        "confirmed": t1 and t2 and all(t3.values()) and all(t4.values()),
        "no_bias_above_20": no_high_bias,
        "SR_interval_below_DQN": below,
        "adopted": t1 and no_high_bias and not any(below.values()),
    }


def analyze(results_dir: Path, n_seeds: int = N_SEEDS, allow_incomplete: bool = False) -> dict[str, Any]:
    """The registered analysis of the confirmation in ``results_dir`` (its ``runs/``).

    :raises ValueError: an arm and level with fewer than ``n_seeds`` finished runs (unless ``allow_incomplete``)
    """
    results_dir = Path(results_dir)
    records = load_results(results_dir / "runs") if (results_dir / "runs").is_dir() else {}
    wanted = levels()
    runs: dict[str, dict[float, list[dict[str, Any]]]] = {
        method: {level: [] for level in wanted} for method in STABILITY_CONFIRM_METHODS
    }
    for identifier, record in sorted(records.items()):
        method = record.get("method")
        if method in runs and float(record["setting"]["level"]) in runs[method]:
            metrics = confirm_run_metrics(record, results_dir / "runs" / identifier)
            runs[method][metrics["level"]].append(metrics)
    missing = {
        f"{method} at {level}": n_seeds - len(level_runs)
        for method, by_level in runs.items()
        for level, level_runs in by_level.items()
        if len(level_runs) < n_seeds
    }
    if missing and not allow_incomplete:
        raise ValueError(
            f"the confirmation is incomplete (runs missing: {missing}); wait for the sweep, or pass --allow-incomplete "
            "for a partial analysis"
        )
    methods: dict[str, dict[float, dict[str, Any]]] = {}
    for method, by_level in runs.items():
        methods[method] = {}
        for level, level_runs in by_level.items():
            entry = {"summary": level_summary(level_runs), "runs": level_runs, "vs_reference": None}
            if method != REFERENCE:
                entry["vs_reference"] = welch_and_paired(level_runs, runs[REFERENCE][level], "SR")
            methods[method][level] = entry
    decisions = {arm: targets(methods[arm], methods[REFERENCE]) for arm in ARMS} if not missing else {}
    between = {level: welch_and_paired(runs["DRIQN-soft"][level], runs["IQN-soft"][level], "SR") for level in wanted}
    return {
        "study": STUDY,
        "complete": not missing,
        "missing": missing,
        "levels": list(wanted),
        "rule": {"bias_limit": BIAS_LIMIT, "spread_factor": SPREAD_FACTOR, "last_evaluations": LAST_EVALUATIONS},
        "methods": {method: {str(level): entry for level, entry in by_level.items()} for method, by_level in methods.items()},
        "targets": {arm: _str_keys(decision) for arm, decision in decisions.items()},
        "DRIQN-soft_vs_IQN-soft": {str(level): comparison for level, comparison in between.items()},
    }


def _str_keys(decision: dict[str, Any]) -> dict[str, Any]:
    return {
        key: ({str(k): v for k, v in value.items()} if isinstance(value, dict) else value) for key, value in decision.items()
    }


def _yes(value: bool) -> str:
    return "met" if value else "not met"


def markdown_tables(analysis: dict[str, Any]) -> str:
    title = "# Stability confirmation: analysis"
    if not analysis["complete"]:
        title += f" (INCOMPLETE: {analysis['missing']})"
    lines = [
        title,
        "",
        "Made by `python -m sb3_driqn.experiments.analysis.stability_confirm` as `PREREGISTRATION.md` says. Greedy,",
        "final models, the held-out grid (100 scenarios, each under both conditions); `eval/value_bias` from the",
        "periodic evaluations.",
        "",
        "| arm | level | runs | fallen | learned first | final SR mean | worst seed | worst-condition SR | spread, last 10 | "
        "last eval/value_bias [min, max] | held-out value bias | sonar drop under noise (worst) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for method, by_level in analysis["methods"].items():
        for level, entry in by_level.items():
            summary = entry["summary"]
            lines.append(
                f"| {method} | {level} | {summary['n_runs']} | {summary['fallen']} | {summary['learned']} | "
                f"{_number(summary['SR_mean'])} | {_number(summary['SR_worst_seed'])} | "
                f"{_number(summary['SR_worst_condition_mean'])} | {_number(summary['spread_last_10_mean'], 3)} | "
                f"[{_number(summary['eval_value_bias_min'], 1)}, {_number(summary['eval_value_bias_max'], 1)}] | "
                f"{_number(summary['heldout_value_bias_mean'], 1)} | {_number(summary['SR_drop_worst_under_noise_mean'])} |"
            )
    lines += [
        "",
        "Per run: final SR and worst-condition SR, fallen, the last `eval/value_bias` and the mean of the last 10, the",
        "held-out value bias, the spread over the last 10 periodic evaluations, the highest periodic SR, and the means",
        "over the last 50,000 steps of `train/quantile_mean`, `train/loss` and `train/grad_norm`.",
        "",
        "| arm | level | seed | SR | SR worst | fallen | last eval bias | last-10 eval bias | held-out bias | spread | "
        "best periodic | quantile_mean | loss | grad_norm |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for method, by_level in analysis["methods"].items():
        for level, entry in by_level.items():
            for run in entry["runs"]:
                lines.append(
                    f"| {method} | {level} | {run['seed']} | {_number(run['SR'])} | {_number(run['SR_worst'])} | "
                    f"{'yes' if run['fallen'] else 'no'} | {_number(run['eval_value_bias_last'], 1)} | "
                    f"{_number(run['eval_value_bias_last10_mean'], 1)} | {_number(run['value_bias'], 1)} | "
                    f"{_number(run['spread_last_10'], 3)} | {_number(run['periodic_best_SR'])} | "
                    f"{_number(run['train_quantile_mean'], 1)} | {_number(run['train_loss'], 1)} | "
                    f"{_number(run['train_grad_norm'], 1)} |"
                )
    lines += ["", "Final SR against DQN, per level:", ""]
    for method, by_level in analysis["methods"].items():
        for level, entry in by_level.items():
            if method != REFERENCE:
                lines.append(f"- {method} − DQN at {level}: {difference_text(entry['vs_reference'])}")
    lines += ["", "DRIQN-soft − IQN-soft (descriptive):", ""]
    for level, comparison in analysis["DRIQN-soft_vs_IQN-soft"].items():
        lines.append(f"- at {level}: {difference_text(comparison)}")
    if analysis["targets"]:
        lines += ["", "| arm | T1 no falls | T2 bias within ±20 | T3 spread ≤ 1.5x DQN | T4 SR ≥ DQN | confirmed | adopted |"]
        lines += ["|---|---|---|---|---|---|---|"]
        for arm, decision in analysis["targets"].items():
            t3 = ", ".join(f"{level}: {_yes(value)}" for level, value in decision["T3_spread_at_most_1.5x_DQN"].items())
            t4 = ", ".join(f"{level}: {_yes(value)}" for level, value in decision["T4_SR_at_least_DQN"].items())
            lines.append(
                f"| {arm} | {_yes(decision['T1_no_falls'])} ({decision['fallen']} of {decision['n_runs']}, fall rate ≤ "
                f"{_number(decision['fall_rate_upper_95'])}) | {_yes(decision['T2_bias_within_20'])} | {t3} | {t4} | "
                f"{'yes' if decision['confirmed'] else 'no'} | {'yes' if decision['adopted'] else 'no'} |"
            )
    return "\n".join(lines) + "\n"


def sentences(analysis: dict[str, Any]) -> list[str]:
    if not analysis["complete"]:
        return [f"PARTIAL analysis: runs missing {analysis['missing']}; nothing is decided."]
    lines = []
    for arm, decision in analysis["targets"].items():
        lines.append(
            f"{arm}: {'confirmed' if decision['confirmed'] else 'not confirmed'} (T1-T4), "
            f"{'adopted' if decision['adopted'] else 'not adopted'} as the stable default by the registered rule."
        )
    return lines


#: The paper-settings IQN runs drawn beside the arms in the figures (Table 1's, seeds 0-4; before the fix), per level,
#: relative to the repository root.
PAPER_IQN_RUNS = {
    0.6: Path("results/table1-level0.6-5e5/runs"),
    0.4: Path("results/table1-levels0.4-0.2-5e5/runs"),
}


def training_figures(results_dir: Path, figures_dir: Path, paper_runs: dict[float, Path] | None = None) -> list[Path]:
    """Per level, the training diagnostics (:func:`~sb3_driqn.experiments.plots.plot_training_diagnostics`) of the
    arms' finished runs and of the paper-settings IQN runs of Table 1 (before the fix; they predate
    ``value_bias``): ``<figures_dir>/training_diagnostics_<level>.png`` and ``.pdf``."""
    import matplotlib.pyplot as plt

    from sb3_driqn.experiments.plots import plot_training_diagnostics  # matplotlib: only when drawing

    paper_runs = PAPER_IQN_RUNS if paper_runs is None else paper_runs
    written = []
    for setting in STUDIES[STUDY].settings:
        level = float(np.max(setting.level))
        runs = {}
        if level in paper_runs:
            runs["IQN (paper settings, Table 1)"] = [
                done.parent for done in sorted((Path(paper_runs[level]) / "IQN" / setting.name).glob("seed_*/done"))
            ]
        for method in STABILITY_CONFIRM_METHODS:
            runs[method] = [
                done.parent for done in sorted((Path(results_dir) / "runs" / method / setting.name).glob("seed_*/done"))
            ]
        runs = {name: run_dirs for name, run_dirs in runs.items() if run_dirs}
        if not runs:
            continue
        path = Path(figures_dir) / f"training_diagnostics_{level:g}"
        plt.close(plot_training_diagnostics(runs, path, title=f"Stability confirmation: {setting.label}"))
        written.append(path.with_name(f"{path.name}.png"))  # not with_suffix: the level has a dot
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results_dir", type=Path, help="the confirmation's results directory (results/stability-confirm)")
    parser.add_argument("--allow-incomplete", action="store_true", help="analyse with runs missing (partial, decides nothing)")
    parser.add_argument("--figures", type=Path, help="also draw the training diagnostics per level into this folder")
    args = parser.parse_args(argv)
    try:
        analysis = analyze(args.results_dir, allow_incomplete=args.allow_incomplete)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    write_analysis(args.results_dir / "analysis", analysis, markdown_tables(analysis), sentences(analysis))
    if args.figures is not None:
        for path in training_figures(args.results_dir, args.figures):
            print(f"figure: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

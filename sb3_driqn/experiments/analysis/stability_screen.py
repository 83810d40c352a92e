"""The pre-registered analysis of the stability screen (issue 33), written with its registration
(``results/stability-screen/PREREGISTRATION.md``) before any of its runs existed.

The screen trains IQN with one change per arm (``sb3_driqn.experiments.presets.STABILITY_SCREEN_METHODS``) at
gaussian + poisson 0.4, and evaluates each final model on the screen's own grid (100 scenarios from
``STABILITY_SCREEN_SUITE_SEED``, each under both conditions; the runs store it where other studies store the held-out
suite). The control arm is Table 1's IQN at 0.4, reused: :func:`evaluate_control` gives its committed final models
the same evaluation, with the same function the sweep's runs use (:func:`~sb3_driqn.experiments.protocol.final_and_heldout`).

Per run (greedy, final model, screening grid):

- **primary**: fallen (final SR < 0.3) and the end value bias (predicted start value minus realised discounted
  return, mean over the grid's episodes);
- **secondary**: final SR and worst-condition SR, the SR spread over the last 10 periodic evaluations (standard
  deviation, ddof 0, of the greedy SR on the periodic suite), whether the run had learned first (highest periodic
  greedy SR >= 0.8), the start value and action gap, the sonar-reliance drop, and the means of
  ``train/quantile_mean``, ``train/loss`` and ``train/grad_norm`` over the last 50,000 steps.

**Reading rule**: an arm passes when none of its runs fell and no run's end value bias exceeds +20. Among the
passing arms the one with the highest mean final SR is chosen; the passing arms within 0.05 of it are listed too.
With no passing arm, the closest (fewest fallen, then lowest maximum bias) is named. Comparisons with the control are
descriptive: fallen counts, with the one-sided 95% Clopper-Pearson upper bound of each arm's fall rate, and the
difference in mean final SR with Welch's interval and the exact permutation test over runs.

Usage: ``python -m sb3_driqn.experiments.analysis.stability_screen results/stability-screen`` evaluates the control
(once; its files go to ``results/stability-screen/control/``), then writes ``analysis.json`` and ``analysis.md``.
It refuses an incomplete screen (an arm with fewer than 3 finished runs) unless ``--allow-incomplete``, which marks
the output ``"complete": false``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_driqn.common.io import atomic_write_json
from sb3_driqn.experiments.analysis.shared import write_analysis
from sb3_driqn.experiments.plots import read_greedy_evaluations, read_run_progress
from sb3_driqn.experiments.presets import STABILITY_SCREEN_METHODS, STABILITY_SCREEN_SUITE, STUDIES, run_id
from sb3_driqn.experiments.stats import format_number, format_signed, welch_difference
from sb3_driqn.experiments.sweep import load_results

STUDY = "stability-screen"
CONTROL = "IQN"
#: Where the control's runs are (Table 1 at 0.4), relative to the repository root.
CONTROL_RUNS = Path("results/table1-levels0.4-0.2-5e5/runs")
CONTROL_SEEDS = (0, 1, 2, 3, 4)
N_SEEDS = 3
FALLEN_SR = 0.3
LEARNED_SR = 0.8
BIAS_LIMIT = 20.0
CLOSE_SR = 0.05
LAST_EVALUATIONS = 10
TAIL_STEPS = 50_000
TRAINING_KEYS = ("quantile_mean", "loss", "grad_norm")
#: The file of a control run's screening-grid evaluation (the record :func:`final_and_heldout` returns).
CONTROL_RESULT = "screening_result.json"


def setting():
    return STUDIES[STUDY].settings[0]


def evaluate_control(control_runs: Path, output_dir: Path, seeds: Sequence[int] = CONTROL_SEEDS) -> list[Path]:
    """Evaluate the control's final models on the screening grid, as the sweep evaluates its runs; skip done ones.

    :param control_runs: the ``runs`` directory holding ``IQN/gaussian+poisson-0.4/seed_<k>/model.zip``
    :param output_dir: the screen's results directory (the files go to ``<output_dir>/control/<run id>/``)
    :return: the control directories evaluated now
    """
    from sb3_driqn.experiments.models import load_model, make_env_factory  # torch: only when evaluating
    from sb3_driqn.experiments.protocol import final_and_heldout, sonar_reliance_env_factory
    from sb3_driqn.navigation.suites import DEFAULT_EVAL_SUITE_SEED

    noise = setting()
    n_scenarios, grid_seed = STABILITY_SCREEN_SUITE
    evaluated = []
    for seed in seeds:
        identifier = run_id(CONTROL, noise, seed)
        source, target = control_runs / identifier, output_dir / "control" / identifier
        if (target / CONTROL_RESULT).is_file():
            continue
        model_path = source / "model.zip"
        if not model_path.is_file():
            raise FileNotFoundError(f"the control run {source} has no model.zip; give --control-runs the Table 1 runs")
        target.mkdir(parents=True, exist_ok=True)
        record = final_and_heldout(
            load_model(model_path, algo="iqn"),
            ["greedy"],
            make_env_factory(noise.env_id, noise.env_kwargs),
            target,
            15,
            DEFAULT_EVAL_SUITE_SEED,
            n_scenarios,
            grid_seed,
            None,
            sonar_env_factory=sonar_reliance_env_factory(noise.env_id, noise.env_kwargs),
        )
        record = {"method": CONTROL, "seed": int(seed), "source": str(source), **record}
        atomic_write_json(target / CONTROL_RESULT, record)
        evaluated.append(target)
    return evaluated


def periodic_greedy_sr(run_dir: Path) -> list[tuple[int, float]]:
    """``(timesteps, SR)`` of the greedy rows of a run's ``evaluations.csv``, in order of steps (none without it)."""
    if not (run_dir / "evaluations.csv").is_file():
        return []
    return [(int(steps), float(sr)) for steps, sr in zip(*read_greedy_evaluations(run_dir, "SR"))]


def training_tail(run_dir: Path, tail_steps: int = TAIL_STEPS) -> dict[str, float]:
    """Means of ``train/<key>`` over the dumps of the last ``tail_steps`` steps (NaN where not logged)."""
    log = read_run_progress(run_dir)
    steps = log.get("time/total_timesteps")
    result = {key: math.nan for key in TRAINING_KEYS}
    if steps is None or not np.isfinite(steps).any():
        return result
    late = np.isfinite(steps) & (steps > np.nanmax(steps) - tail_steps)
    for key in TRAINING_KEYS:
        values = log.get(f"train/{key}")
        if values is not None:
            chosen = values[late & np.isfinite(values)]
            if chosen.size:
                result[key] = float(chosen.mean())
    return result


def run_metrics(record: dict[str, Any], run_dir: Path, periodic_dir: Path) -> dict[str, Any]:
    """The registered per-run metrics from a run's record (``result.json``, or the control's screening record)."""
    grid = record["heldout"]["greedy"]
    values = (record.get("heldout_values") or {}).get("greedy") or {}
    sonar = (record.get("heldout_sonar") or {}).get("greedy") or {}
    periodic = periodic_greedy_sr(periodic_dir)
    last = [sr for _, sr in periodic[-LAST_EVALUATIONS:]]
    return {
        "seed": int(record["seed"]),
        "SR": float(grid["SR"]),
        "SR_worst": float(grid["SR_worst"]),
        "fallen": bool(grid["SR"] < FALLEN_SR),
        "value_bias": float(values.get("value_bias", math.nan)),
        "start_value": float(values.get("start_value", math.nan)),
        "action_gap": float(values.get("action_gap", math.nan)),
        "SR_drop": float(sonar.get("SR_drop", math.nan)),
        "learned": bool(periodic) and max(sr for _, sr in periodic) >= LEARNED_SR,
        "periodic_best_SR": max((sr for _, sr in periodic), default=math.nan),
        "spread_last_10": float(np.std(last)) if len(last) == LAST_EVALUATIONS else math.nan,
        "last_evaluation_steps": [steps for steps, _ in periodic[-LAST_EVALUATIONS:]],
        **{f"train_{key}": value for key, value in training_tail(run_dir).items()},
    }


def fall_rate_upper_bound(fallen: int, n: int, confidence: float = 0.95) -> float:
    """One-sided Clopper-Pearson upper bound of the fall rate after ``fallen`` falls in ``n`` runs."""
    from scipy.stats import binomtest

    return float(binomtest(fallen, n).proportion_ci(confidence_level=2 * confidence - 1, method="exact").high)


def arm_summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    srs = [run["SR"] for run in runs]
    biases = [run["value_bias"] for run in runs]
    fallen = sum(run["fallen"] for run in runs)
    finite_biases = [value for value in biases if math.isfinite(value)]
    spreads = [run["spread_last_10"] for run in runs if math.isfinite(run["spread_last_10"])]
    return {
        "n_runs": len(runs),
        "seeds": [run["seed"] for run in runs],
        "fallen": fallen,
        "fall_rate_upper_95": fall_rate_upper_bound(fallen, len(runs)) if runs else math.nan,
        "learned": sum(run["learned"] for run in runs),
        "value_bias_mean": float(np.mean(finite_biases)) if finite_biases else math.nan,
        "value_bias_min": min(finite_biases, default=math.nan),
        "value_bias_max": max(finite_biases, default=math.nan),
        "SR_mean": float(np.mean(srs)) if srs else math.nan,
        "SR_worst_seed": min(srs, default=math.nan),
        "SR_worst_condition_mean": float(np.mean([run["SR_worst"] for run in runs])) if runs else math.nan,
        "spread_last_10_mean": float(np.mean(spreads)) if spreads else math.nan,
        "passes": bool(runs) and fallen == 0 and len(finite_biases) == len(runs) and max(finite_biases) <= BIAS_LIMIT,
    }


def analyze(
    results_dir: Path, control_dir: Path | None = None, n_seeds: int = N_SEEDS, allow_incomplete: bool = False
) -> dict[str, Any]:
    """The registered analysis of the screen in ``results_dir`` (its ``runs/`` and, for the control, its
    ``control/`` directory made by :func:`evaluate_control`).

    :raises ValueError: an arm with fewer than ``n_seeds`` finished runs (unless ``allow_incomplete``), or no
        control evaluation
    """
    results_dir = Path(results_dir)
    control_dir = Path(control_dir) if control_dir is not None else results_dir / "control"
    records = load_results(results_dir / "runs") if (results_dir / "runs").is_dir() else {}
    noise = setting()
    runs: dict[str, list[dict[str, Any]]] = {}
    for identifier, record in sorted(records.items()):
        method = record.get("method")
        if method in STABILITY_SCREEN_METHODS:
            run_dir = results_dir / "runs" / identifier
            runs.setdefault(method, []).append(run_metrics(record, run_dir, run_dir))
    control = []
    for path in sorted(control_dir.glob(f"{CONTROL}/{noise.name}/seed_*/{CONTROL_RESULT}")):
        record = json.loads(path.read_text())
        source = Path(record["source"])
        control.append(run_metrics(record, source, source))
    if not control:
        raise ValueError(f"no control evaluation under {control_dir}; run without --no-evaluate first")
    missing = {arm: n_seeds - len(runs.get(arm, [])) for arm in STABILITY_SCREEN_METHODS if len(runs.get(arm, [])) < n_seeds}
    if missing and not allow_incomplete:
        raise ValueError(
            f"the screen is incomplete (runs missing: {missing}); wait for the sweep, or pass --allow-incomplete for a "
            "partial analysis"
        )
    arms = {arm: arm_summary(runs.get(arm, [])) for arm in STABILITY_SCREEN_METHODS}
    control_summary = arm_summary(control)
    control_srs = [run["SR"] for run in control]
    for arm, summary in arms.items():
        srs = [run["SR"] for run in runs.get(arm, [])]
        summary["SR_vs_control"] = welch_difference(srs, control_srs) if len(srs) >= 2 and len(control_srs) >= 2 else None
    passing = sorted((arm for arm in arms if arms[arm]["passes"]), key=lambda arm: -arms[arm]["SR_mean"])
    choice: dict[str, Any]
    if passing:
        best = passing[0]
        close = [arm for arm in passing[1:] if arms[best]["SR_mean"] - arms[arm]["SR_mean"] <= CLOSE_SR]
        choice = {"passing": passing, "chosen": best, "within_0.05": close, "closest": None}
    else:
        ranked = sorted(
            (arm for arm in arms if arms[arm]["n_runs"]),
            key=lambda arm: (arms[arm]["fallen"], arms[arm]["value_bias_max"]),
        )
        choice = {"passing": [], "chosen": None, "within_0.05": [], "closest": ranked[0] if ranked else None}
    return {
        "study": STUDY,
        "complete": not missing,
        "missing": missing,
        "grid": {"n_scenarios": STABILITY_SCREEN_SUITE[0], "seed": STABILITY_SCREEN_SUITE[1]},
        "rule": {"fallen_sr": FALLEN_SR, "bias_limit": BIAS_LIMIT, "close_sr": CLOSE_SR, "last_evaluations": LAST_EVALUATIONS},
        "control": {"summary": control_summary, "runs": control},
        "arms": {arm: {"summary": arms[arm], "runs": runs.get(arm, [])} for arm in STABILITY_SCREEN_METHODS},
        "choice": choice,
    }


def _number(value: float, digits: int = 2) -> str:
    return format_number(value, digits) if math.isfinite(value) else "n/a"


def markdown_tables(analysis: dict[str, Any]) -> str:
    lines = [
        f"# Stability screen: analysis{'' if analysis['complete'] else ' (INCOMPLETE: ' + str(analysis['missing']) + ')'}",
        "",
        "Made by `python -m sb3_driqn.experiments.analysis.stability_screen` as `PREREGISTRATION.md` says. Greedy,",
        f"final models, the screening grid ({analysis['grid']['n_scenarios']} scenarios from seed {analysis['grid']['seed']},",
        "each under both conditions). Control: Table 1's IQN at 0.4 (reused runs, evaluated on the same grid).",
        "",
        "| arm | runs | fallen | fall rate, 95% upper | learned first | end value bias mean [min, max] | final SR mean | "
        "worst seed | worst-condition SR | spread, last 10 | passes |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows = [(CONTROL + " (control)", analysis["control"]["summary"])]
    rows += [(arm, entry["summary"]) for arm, entry in analysis["arms"].items()]
    for name, summary in rows:
        lines.append(
            f"| {name} | {summary['n_runs']} | {summary['fallen']} | {_number(summary['fall_rate_upper_95'])} | "
            f"{summary['learned']} | {_number(summary['value_bias_mean'], 1)} [{_number(summary['value_bias_min'], 1)}, "
            f"{_number(summary['value_bias_max'], 1)}] | {_number(summary['SR_mean'])} | "
            f"{_number(summary['SR_worst_seed'])} | "
            f"{_number(summary['SR_worst_condition_mean'])} | {_number(summary['spread_last_10_mean'], 3)} | "
            f"{'yes' if summary['passes'] else 'no'} |"
        )
    lines += [
        "",
        "Per run: SR and worst-condition SR on the grid, end value bias, start value, action gap at the start states,",
        "sonar drop, the highest periodic SR, the spread over the last 10 periodic evaluations, and the means over the",
        "last 50,000 steps of `train/quantile_mean`, `train/loss`, `train/grad_norm` (n/a: not logged by that run).",
        "",
        "| arm | seed | SR | SR worst | fallen | bias | start value | gap | sonar drop | best periodic | spread | "
        "quantile_mean | loss | grad_norm |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    entries = [(CONTROL, analysis["control"]["runs"])] + [(arm, entry["runs"]) for arm, entry in analysis["arms"].items()]
    for name, runs in entries:
        for run in runs:
            lines.append(
                f"| {name} | {run['seed']} | {_number(run['SR'])} | {_number(run['SR_worst'])} | "
                f"{'yes' if run['fallen'] else 'no'} | {_number(run['value_bias'], 1)} | {_number(run['start_value'], 1)} | "
                f"{_number(run['action_gap'], 2)} | {_number(run['SR_drop'])} | {_number(run['periodic_best_SR'])} | "
                f"{_number(run['spread_last_10'], 3)} | {_number(run['train_quantile_mean'], 1)} | "
                f"{_number(run['train_loss'], 1)} | {_number(run['train_grad_norm'], 1)} |"
            )
    lines += ["", "Final SR against the control (Welch's 95% interval, exact permutation p over runs; descriptive):", ""]
    for arm, entry in analysis["arms"].items():
        comparison = entry["summary"]["SR_vs_control"]
        if comparison is None:
            lines.append(f"- {arm}: fewer than 2 runs")
        else:
            lines.append(
                f"- {arm} - {CONTROL}: {format_signed(comparison['mean'])} [{_number(comparison['low'])}, "
                f"{_number(comparison['high'])}], p = {_number(comparison['p_value'], 3)} ({comparison['n_first']} vs "
                f"{comparison['n_second']} runs)"
            )
    return "\n".join(lines) + "\n"


def sentences(analysis: dict[str, Any]) -> list[str]:
    choice = analysis["choice"]
    lines = [] if analysis["complete"] else [f"PARTIAL analysis: runs missing {analysis['missing']}; nothing is chosen."]
    if choice["chosen"] is not None:
        lines.append(f"Passing arms: {', '.join(choice['passing'])}; chosen by the registered rule: {choice['chosen']}.")
        if choice["within_0.05"]:
            lines.append(f"Within 0.05 of its mean final SR: {', '.join(choice['within_0.05'])}.")
    else:
        lines.append(f"No arm passed the screen; the closest by the registered rule: {choice['closest']}.")
    return lines


def training_figure(results_dir: Path, control_runs: Path, figures_dir: Path) -> Path:
    """The periodic greedy SR, ``eval/value_bias``, ``train/quantile_mean`` and ``train/loss`` over training of the
    control's runs and of every arm's (:func:`~sb3_driqn.experiments.plots.plot_training_diagnostics`), as
    ``<figures_dir>/training_diagnostics.png`` and ``.pdf``; the control predates ``value_bias``."""
    from sb3_driqn.experiments.plots import plot_training_diagnostics  # matplotlib: only when drawing

    noise = setting()
    runs = {f"{CONTROL} (control)": sorted((Path(control_runs) / CONTROL / noise.name).glob("seed_*"))}
    for arm in STABILITY_SCREEN_METHODS:
        runs[arm] = sorted((Path(results_dir) / "runs" / arm / noise.name).glob("seed_*/done"))
        runs[arm] = [done.parent for done in runs[arm]]
    runs = {arm: run_dirs for arm, run_dirs in runs.items() if run_dirs}
    path = Path(figures_dir) / "training_diagnostics"
    figure = plot_training_diagnostics(runs, path, title=f"Stability screen: IQN at {noise.label}")
    import matplotlib.pyplot as plt

    plt.close(figure)
    return path.with_suffix(".png")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results_dir", type=Path, help="the screen's results directory (results/stability-screen)")
    parser.add_argument("--control-runs", type=Path, default=CONTROL_RUNS, help="the Table 1 runs directory of the control")
    parser.add_argument("--no-evaluate", action="store_true", help="do not evaluate the control (its files must exist)")
    parser.add_argument("--allow-incomplete", action="store_true", help="analyse a screen with runs missing (partial)")
    parser.add_argument("--figures", type=Path, help="also draw the training diagnostics of every arm into this folder")
    args = parser.parse_args(argv)
    try:
        if not args.no_evaluate:
            evaluate_control(args.control_runs, args.results_dir)
        analysis = analyze(args.results_dir, allow_incomplete=args.allow_incomplete)
    except (ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    write_analysis(args.results_dir / "analysis", analysis, markdown_tables(analysis), sentences(analysis))
    if args.figures is not None:
        print(f"figure: {training_figure(args.results_dir, args.control_runs, args.figures)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The pre-registered analysis of the DRO study (issue 16): one call per setting, after every run has finished.

Written with the pre-registrations (``results/dro-study-gp0.6/PREREGISTRATION.md``,
``results/dro-study-rare-hard/PREREGISTRATION.md``), before any run of the study existed; what it computes is what
they promise, and nothing is chosen after seeing the outcomes.

- **Primary**: per arm, the worst-condition SR of the final model on the paired held-out grid (every held-out scenario
  under every noise condition), greedy strategy, one value per seed; the paired difference against IQN over seeds
  (mean, 95% Student-t interval, exact sign-flip p-value), and the same interval at the Bonferroni level for the three
  comparisons of a setting (1 - 0.05 / 3).
- **Secondary**: the same paired comparisons for the mean SR, the SR per condition, the SR weighted by the conditions'
  training frequencies (setting 2: 0.85 / 0.15), the adaptive strategy, and the sonar reliance (SR clean, SR blanked,
  their drop); the QP diagnostics of every DRIQN-family run from its training log (``progress.csv``, and for a
  resumed run the earlier segments ``progress-until-<steps>.csv`` too; means over all dumps, and over the second half
  of training).
- **Exploratory**: the primary metric for DRIQN-auto - DRIQN (the step scale) and DRIQN - DRIQN-QP-only (the body's
  learning-rate decay and the doubled batch).
- **Manipulation check** (setting 2's premise): IQN's greedy sonar drop on the held-out suite, mean and 95% interval.

Usage: ``python -m sb3_driqn.experiments.analysis.dro_study results/dro-study-rare-hard --study dro-rare-hard`` writes
``analysis.json`` into the results directory, and ``analysis.md`` with its tables (the primary metric seed by seed,
SR per condition, the QP diagnostics), and prints the sentences. It refuses an incomplete study (an arm with
fewer seeds than ``--seeds``) unless ``--allow-incomplete``.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from sb3_driqn.experiments.analysis.shared import qp_diagnostics, qp_table, write_analysis
from sb3_driqn.experiments.presets import NoiseSetting, get_table
from sb3_driqn.experiments.stats import (
    compare_by_seed,
    format_comparison,
    format_number,
    format_paired_difference,
    mean_interval,
    method_values_by_seed,
)
from sb3_driqn.experiments.sweep import load_results

ARMS = ("DRIQN", "DRIQN-auto", "DRIQN-QP-only")
BASELINE = "IQN"
#: Exploratory pairs (what one change does): the step scale eta, and the two differences of DRIQN from the control.
EXPLORATORY = (("DRIQN-auto", "DRIQN"), ("DRIQN", "DRIQN-QP-only"))
#: Amendment 1 of setting 2 (before its first run): the control arm IQN-balanced (IQN with group-balanced
#: batches) and two pre-registered pairs on the primary metric, outside the Bonferroni family of the three
#: comparisons with IQN: what balanced sampling alone does, and what the QP adds to it.
CONTROL = "IQN-balanced"
AMENDMENT_PAIRS = ((CONTROL, "IQN"), ("DRIQN-QP-only", CONTROL))
PRIMARY = "SR_worst"
CONFIDENCE = 0.95


def weighted_sr(records: dict[str, dict], method: str, strategy: str, setting: Any) -> dict[int, float]:
    """The held-out SR weighted by the conditions' training frequencies (uniform weights: the plain mean)."""
    weights = setting.weights or (1.0,) * setting.n_groups
    total = sum(weights)
    by_condition = [method_values_by_seed(records, method, "heldout", strategy, f"SR[{c}]") for c in setting.conditions]
    seeds = set.intersection(*(set(values) for values in by_condition))
    return {s: sum(w * values[s] for w, values in zip(weights, by_condition)) / total for s in sorted(seeds)}


def analyze(results_dir: Path, study: str, n_seeds: int = 5, allow_incomplete: bool = False) -> dict[str, Any]:
    """Every number the pre-registration promises, from the finished runs of ``results_dir/runs``."""

    spec = get_table(study)
    (setting,) = spec.settings
    runs_dir = results_dir / "runs"
    records = {
        run_id: record
        for run_id, record in load_results(runs_dir).items()
        if record and NoiseSetting.from_json(record["setting"]) == setting
    }
    has_control = CONTROL in spec.methods
    methods = (BASELINE, *ARMS, *((CONTROL,) if has_control else ()))
    seeds = {method: sorted(method_values_by_seed(records, method, "heldout", "greedy", PRIMARY)) for method in methods}
    missing = {method: n_seeds - len(found) for method, found in seeds.items() if len(found) < n_seeds}
    if missing and not allow_incomplete:
        raise ValueError(
            f"the study is incomplete: seeds with a held-out {PRIMARY} missing per arm {missing} "
            f"(under {runs_dir}); finish the runs, or pass --allow-incomplete for a look that is not the analysis"
        )
    bonferroni = 1.0 - (1.0 - CONFIDENCE) / len(ARMS)
    metrics = ["SR_worst", "SR", *(f"SR[{condition}]" for condition in setting.conditions)]
    analysis: dict[str, Any] = {
        "study": study,
        "setting": setting.to_json(),
        "label": setting.label,
        "seeds": seeds,
        "complete": not missing,
        "primary": {},
        "exploratory": {},
        "amendment": {},
        "secondary": {},
        "sonar": {},
        "qp": {},
    }
    for strategy in ("greedy", "adaptive"):
        values = {
            method: {metric: method_values_by_seed(records, method, "heldout", strategy, metric) for metric in metrics}
            for method in methods
        }
        for method in methods:
            values[method]["SR_weighted"] = weighted_sr(records, method, strategy, setting)
            for metric in ("SR_clean", "SR_blanked", "SR_drop"):
                values[method][metric] = method_values_by_seed(records, method, "heldout_sonar", strategy, metric)
        section = analysis["secondary"].setdefault(strategy, {})
        for method in methods:
            section[method] = {metric: mean_interval(found) for metric, found in values[method].items() if found}
        for arm in ARMS:
            comparisons = {
                metric: compare_by_seed(values[arm][metric], values[BASELINE][metric])
                for metric in values[arm]
                if values[arm][metric]
            }
            section[f"{arm} - {BASELINE}"] = {metric: c for metric, c in comparisons.items() if c is not None}
            if strategy == "greedy":
                analysis["primary"][arm] = {
                    "comparison": comparisons.get(PRIMARY),
                    "bonferroni": compare_by_seed(values[arm][PRIMARY], values[BASELINE][PRIMARY], bonferroni),
                }
        if strategy == "greedy":
            analysis["sonar"]["iqn_uses_its_sonar"] = mean_interval(values[BASELINE]["SR_drop"])
            for first, second in EXPLORATORY:
                analysis["exploratory"][f"{first} - {second}"] = compare_by_seed(
                    values[first][PRIMARY], values[second][PRIMARY]
                )
            for first, second in AMENDMENT_PAIRS if has_control else ():
                analysis["amendment"][f"{first} - {second}"] = compare_by_seed(values[first][PRIMARY], values[second][PRIMARY])
    for run_id, record in sorted(records.items()):
        if record["method"] in ARMS and (runs_dir / run_id / "progress.csv").is_file():
            analysis["qp"][run_id] = qp_diagnostics(runs_dir / run_id)
    return analysis


def sentences(analysis: dict[str, Any]) -> list[str]:
    """The primary results as sentences (differences over paired seeds)."""

    lines = [f"{analysis['study']}: {analysis['label']}; seeds per arm: {analysis['seeds']}"]
    for arm, primary in analysis["primary"].items():
        if primary["comparison"] is None:
            lines.append(f"{arm} - {BASELINE}: fewer than 2 paired seeds")
            continue
        text = format_paired_difference(f"{arm} greedy worst-condition SR", BASELINE, primary["comparison"])
        bonferroni = primary["bonferroni"]
        lines.append(f"{text}; Bonferroni interval [{bonferroni['low']:+.2f}, {bonferroni['high']:+.2f}]")
    for pair, comparison in analysis.get("amendment", {}).items():
        if comparison is not None:
            first, second = pair.split(" - ")
            lines.append(format_paired_difference(f"{first} greedy worst-condition SR", second, comparison))
    check = analysis["sonar"].get("iqn_uses_its_sonar")
    if check and check["values"]:
        lines.append(
            f"IQN greedy sonar drop (SR clean - SR blanked): {check['mean']:.2f} [{check['low']:.2f}, {check['high']:.2f}]"
        )
    return lines


def markdown_tables(analysis: dict[str, Any]) -> str:
    """The analysis as markdown tables, for the results page: the primary metric seed by seed with each arm's paired
    comparison; SR per condition and sonar drop per arm and strategy (mean [95% t-interval] over seeds); the QP
    diagnostics (the mean over seeds of each run's mean over its dumps, all of training / second half)."""
    greedy = analysis["secondary"]["greedy"]
    methods = list(analysis["seeds"])
    seeds = sorted({seed for found in analysis["seeds"].values() for seed in found})
    lines = [
        f"Greedy {PRIMARY} of the final models on the held-out grid, per seed; each arm paired with {BASELINE} by seed "
        "(mean, 95% t-interval, exact sign-flip p).",
        "",
        "| arm | "
        + " | ".join(f"seed {seed}" for seed in seeds)
        + f" | mean | − {BASELINE} [95%] | p | Bonferroni interval |",
        "|---|" + "---|" * (len(seeds) + 4),
    ]
    amendment = {pair.split(" - ")[0]: comparison for pair, comparison in analysis.get("amendment", {}).items()}
    for method in methods:
        entry = greedy.get(method, {}).get(PRIMARY, {"seeds": [], "values": [], "mean": math.nan})
        by_seed = dict(zip(entry["seeds"], entry["values"]))
        cells = [format_number(by_seed.get(seed, math.nan)) for seed in seeds] + [format_number(entry["mean"])]
        if method == BASELINE:
            cells += ["", "", ""]
        elif method in analysis["primary"]:
            primary = analysis["primary"][method]
            comparison = primary["comparison"]
            p_value = format_number(comparison["p_value"]) if comparison else "n/a"
            bonferroni = primary["bonferroni"]
            band = f"[{format_number(bonferroni['low'])}, {format_number(bonferroni['high'])}]" if bonferroni else "n/a"
            cells += [format_comparison(comparison), p_value, band]
        else:
            comparison = amendment.get(method)
            cells += [
                format_comparison(comparison),
                format_number(comparison["p_value"]) if comparison else "n/a",
                "(amendment)",
            ]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")

    conditions = NoiseSetting.from_json(analysis["setting"]).conditions
    for strategy in ("greedy", "adaptive"):
        section = analysis["secondary"][strategy]
        metrics = [f"SR[{condition}]" for condition in conditions] + ["SR_worst", "SR_drop"]
        lines += ["", f"{strategy.capitalize()}, final models, held-out grid: mean [95% t-interval] over seeds.", ""]
        lines += ["| arm | " + " | ".join(metrics) + " |", "|---|" + "---|" * len(metrics)]
        for method in methods:
            row = section.get(method, {})
            cells = [
                f"{format_number(row[m]['mean'])} [{format_number(row[m]['low'])}, {format_number(row[m]['high'])}]"
                if m in row
                else "n/a"
                for m in metrics
            ]
            lines.append(f"| {method} | " + " | ".join(cells) + " |")
    lines += qp_table(analysis["qp"], ARMS)
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", type=Path, help="the study's output directory of sb3-driqn reproduce")
    parser.add_argument("--study", required=True, help="dro-gp0.6 or dro-rare-hard")
    parser.add_argument("--seeds", type=int, default=5, help="seeds per arm the study has (default 5)")
    parser.add_argument("--allow-incomplete", action="store_true", help="analyse what exists (not the analysis)")
    args = parser.parse_args(argv)

    try:
        analysis = analyze(args.results, args.study, args.seeds, args.allow_incomplete)
    except ValueError as error:
        print(f"dro_study_analysis: error: {error}", file=sys.stderr)
        return 2
    stem = "analysis" if analysis["complete"] else "analysis_incomplete"
    write_analysis(args.results / stem, analysis, markdown_tables(analysis), sentences(analysis))
    return 0


if __name__ == "__main__":
    sys.exit(main())

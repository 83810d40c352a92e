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

Usage: ``python results/dro_study_analysis.py results/dro-study-rare-hard --study dro-rare-hard`` writes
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

import numpy as np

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


def per_seed(records: dict[str, dict], method: str, source: str, strategy: str, metric: str) -> dict[int, float]:
    """``{seed: value}`` of one entry of one evaluation of ``method``'s runs (missing entries left out)."""
    from sb3_driqn.navigation.metrics import is_missing, summary_value

    values = {}
    for record in records.values():
        if record.get("method") != method:
            continue
        entry = (record.get(source) or {}).get(strategy)
        value = None if entry is None else summary_value(entry, metric)
        if not is_missing(value):
            values[int(record["seed"])] = float(value)
    return dict(sorted(values.items()))


def weighted_sr(records: dict[str, dict], method: str, strategy: str, setting: Any) -> dict[int, float]:
    """The held-out SR weighted by the conditions' training frequencies (uniform weights: the plain mean)."""
    weights = setting.weights or (1.0,) * setting.n_groups
    total = sum(weights)
    by_condition = [per_seed(records, method, "heldout", strategy, f"SR[{c}]") for c in setting.conditions]
    seeds = set.intersection(*(set(values) for values in by_condition))
    return {s: sum(w * values[s] for w, values in zip(weights, by_condition)) / total for s in sorted(seeds)}


def _mean_interval(values: dict[int, float]) -> dict[str, Any]:
    from sb3_driqn.experiments.stats import t_interval

    sample = list(values.values())
    low, high = t_interval(sample, CONFIDENCE) if len(sample) >= 2 else (math.nan, math.nan)
    return {
        "seeds": list(values),
        "values": sample,
        "mean": sum(sample) / len(sample) if sample else math.nan,
        "low": low,
        "high": high,
    }


def compare(first: dict[int, float], baseline: dict[int, float], confidence: float = CONFIDENCE) -> dict[str, Any] | None:
    """The paired comparison ``first - baseline`` over their common seeds (``None`` with fewer than 2)."""
    from sb3_driqn.experiments.stats import paired_difference

    if len(set(first) & set(baseline)) < 2:
        return None
    return paired_difference(first, baseline, confidence)


def qp_diagnostics(run_dir: Path) -> dict[str, Any]:
    """Means of the QP diagnostics and of each ``lambda_<g>`` over the dumps of a run, all and second half.

    The dumps are the run's whole training log (:func:`sb3_driqn.experiments.plots.read_run_progress`): for a run
    resumed from a checkpoint, its earlier segments (``progress-until-<steps>.csv``) as well as ``progress.csv``.
    """
    from sb3_driqn.experiments.plots import read_run_progress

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


def analyze(results_dir: Path, study: str, n_seeds: int = 5, allow_incomplete: bool = False) -> dict[str, Any]:
    """Every number the pre-registration promises, from the finished runs of ``results_dir/runs``."""
    from sb3_driqn.experiments.presets import NoiseSetting, get_table
    from sb3_driqn.experiments.sweep import load_results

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
    seeds = {method: sorted(per_seed(records, method, "heldout", "greedy", PRIMARY)) for method in methods}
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
            method: {metric: per_seed(records, method, "heldout", strategy, metric) for metric in metrics}
            for method in methods
        }
        for method in methods:
            values[method]["SR_weighted"] = weighted_sr(records, method, strategy, setting)
            for metric in ("SR_clean", "SR_blanked", "SR_drop"):
                values[method][metric] = per_seed(records, method, "heldout_sonar", strategy, metric)
        section = analysis["secondary"].setdefault(strategy, {})
        for method in methods:
            section[method] = {metric: _mean_interval(found) for metric, found in values[method].items() if found}
        for arm in ARMS:
            comparisons = {
                metric: compare(values[arm][metric], values[BASELINE][metric]) for metric in values[arm] if values[arm][metric]
            }
            section[f"{arm} - {BASELINE}"] = {metric: c for metric, c in comparisons.items() if c is not None}
            if strategy == "greedy":
                analysis["primary"][arm] = {
                    "comparison": comparisons.get(PRIMARY),
                    "bonferroni": compare(values[arm][PRIMARY], values[BASELINE][PRIMARY], bonferroni),
                }
        if strategy == "greedy":
            analysis["sonar"]["iqn_uses_its_sonar"] = _mean_interval(values[BASELINE]["SR_drop"])
            for first, second in EXPLORATORY:
                analysis["exploratory"][f"{first} - {second}"] = compare(values[first][PRIMARY], values[second][PRIMARY])
            for first, second in AMENDMENT_PAIRS if has_control else ():
                analysis["amendment"][f"{first} - {second}"] = compare(values[first][PRIMARY], values[second][PRIMARY])
    for run_id, record in sorted(records.items()):
        if record["method"] in ARMS and (runs_dir / run_id / "progress.csv").is_file():
            analysis["qp"][run_id] = qp_diagnostics(runs_dir / run_id)
    return analysis


def sentences(analysis: dict[str, Any]) -> list[str]:
    """The primary results as sentences (differences over paired seeds)."""
    from sb3_driqn.experiments.stats import format_paired_difference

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


def _interval(comparison: dict[str, Any] | None) -> str:
    if comparison is None:
        return "n/a"
    return f"{comparison['mean']:+.2f} [{comparison['low']:+.2f}, {comparison['high']:+.2f}]".replace("-", "−")


def _number(value: float, digits: int = 2) -> str:
    """``value`` as the project's reports write numbers (a real minus, no "−0.00"); "n/a" when missing."""
    from sb3_driqn.experiments.stats import format_signed

    return "n/a" if value is None or not math.isfinite(value) else format_signed(value, digits)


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
        cells = [_number(by_seed.get(seed, math.nan)) for seed in seeds] + [_number(entry["mean"])]
        if method == BASELINE:
            cells += ["", "", ""]
        elif method in analysis["primary"]:
            primary = analysis["primary"][method]
            comparison = primary["comparison"]
            p_value = _number(comparison["p_value"]) if comparison else "n/a"
            bonferroni = primary["bonferroni"]
            band = f"[{_number(bonferroni['low'])}, {_number(bonferroni['high'])}]" if bonferroni else "n/a"
            cells += [_interval(comparison), p_value, band]
        else:
            comparison = amendment.get(method)
            cells += [_interval(comparison), _number(comparison["p_value"]) if comparison else "n/a", "(amendment)"]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    from sb3_driqn.experiments.presets import NoiseSetting

    conditions = NoiseSetting.from_json(analysis["setting"]).conditions
    for strategy in ("greedy", "adaptive"):
        section = analysis["secondary"][strategy]
        metrics = [f"SR[{condition}]" for condition in conditions] + ["SR_worst", "SR_drop"]
        lines += ["", f"{strategy.capitalize()}, final models, held-out grid: mean [95% t-interval] over seeds.", ""]
        lines += ["| arm | " + " | ".join(metrics) + " |", "|---|" + "---|" * len(metrics)]
        for method in methods:
            row = section.get(method, {})
            cells = [
                f"{_number(row[m]['mean'])} [{_number(row[m]['low'])}, {_number(row[m]['high'])}]" if m in row else "n/a"
                for m in metrics
            ]
            lines.append(f"| {method} | " + " | ".join(cells) + " |")
    lines += qp_table(analysis["qp"], ARMS)
    return "\n".join(lines) + "\n"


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
                overall = _number(sum(item["mean"] for item in found) / len(found), digits)
                late = _number(sum(item["mean_second_half"] for item in found) / len(found), digits)
                cells.append(f"{overall} / {late}")
            lines.append(f"| `{key}` | " + " | ".join(cells) + " |")
    return lines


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


def write_analysis(stem: Path, analysis: dict[str, Any], markdown: str, lines: list[str]) -> None:
    """Write ``<stem>.json`` (the analysis) and ``<stem>.md`` (its tables), atomically, and print the sentences."""
    from sb3_driqn.common.io import atomic_write_json, atomic_write_text

    atomic_write_json(stem.with_name(stem.name + ".json"), analysis)
    atomic_write_text(stem.with_name(stem.name + ".md"), markdown)
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())

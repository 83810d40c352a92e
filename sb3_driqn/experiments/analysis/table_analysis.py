"""The pre-registered analysis of issue 18's sweeps: Table 1 at 0.4 and 0.2, Table 2, Table 3; one call per table,
after every run has finished.

Written on 2026-12-15 with the sweeps under way and none of their trained outcomes read (Table 1 at 0.4 had its two
planners and one DQN run, Tables 2 and 3 nothing new). It computes what the pre-registrations promise and nothing
chosen after seeing the outcomes: ``results/table1-levels0.4-0.2-5e5/PREREGISTRATION.md``,
``results/table2-level0.5-5e5/PREREGISTRATION.md``, ``results/table1-level0.6-5e5/PREREGISTRATION-table3.md``.

- **Primary**: the greedy (or, where registered, adaptive) worst-condition SR of the final model on the paired
  held-out grid, one value per seed; the registered pairs, paired by seed (mean, 95% Student-t interval, exact
  sign-flip p-value), and the same interval at the Bonferroni level of the table's family (Table 1: the two levels;
  Table 2: greedy and adaptive; Table 3: one comparison). Reading: "higher"/"lower" when the 95% interval excludes 0,
  "after the correction" when the Bonferroni interval does too, otherwise "no difference detected".
- **Secondary**: the registered pairs on the mean SR, the worst-condition SR and each condition's SR (Table 3: also
  CR and AT); every row's held-out means with their intervals; which condition was a run's worst (counted over
  seeds); the sonar reliance; the QP diagnostics of every DRIQN-family run from its training log.

The pairs of the page (``sb3-driqn report``) are computed there too; this script adds the Bonferroni intervals, the
readings, the worst conditions and the QP diagnostics, and puts the registered numbers in one file.

Usage (each writes ``analysis-table<N>.json`` and ``analysis-table<N>.md`` into the results directory and prints
the sentences)::

    python -m sb3_driqn.experiments.analysis.table_analysis results/table1-levels0.4-0.2-5e5 --table 1 --levels 0.4 0.2
    python -m sb3_driqn.experiments.analysis.table_analysis results/table2-level0.5-5e5 --table 2
    python -m sb3_driqn.experiments.analysis.table_analysis results/table1-level0.6-5e5 --table 3

It refuses an incomplete table (a row with fewer seeds than ``--seeds``)
unless ``--allow-incomplete``, which writes ``analysis-table<N>-incomplete.*`` instead: a look, not the analysis.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import Counter
from pathlib import Path
from typing import Any

from sb3_driqn.experiments.analysis.shared import qp_diagnostics, qp_table, write_analysis
from sb3_driqn.experiments.presets import METHODS, NoiseSetting, get_table
from sb3_driqn.experiments.stats import (
    compare_by_seed,
    format_comparison,
    format_number,
    format_paired_difference,
    mean_interval,
    method_values_by_seed,
)
from sb3_driqn.experiments.sweep import load_results

Row = tuple[str, str]  # (method, strategy)


PRIMARY = "SR_worst"
CONFIDENCE = 0.95

#: What each pre-registration fixes: the primary pairs (first minus second), the secondary pairs, and extra metrics
#: of the secondary comparisons. Table 1's pairs are made at each level, and its family is the levels.
PLANS: dict[int, dict[str, Any]] = {
    1: {
        "primary": [(("DRIQN", "greedy"), ("IQN", "greedy"))],
        "secondary": [
            (("DRIQN", "adaptive"), ("IQN", "adaptive")),
            (("IQN", "greedy"), ("DQN", "greedy")),
            (("DRIQN", "greedy"), ("DQN", "greedy")),
            (("IQN", "greedy"), ("IQN", "adaptive")),
        ],
        "metrics": (),
    },
    2: {
        "primary": [(("DRIQN", "greedy"), ("IQN", "greedy")), (("DRIQN", "adaptive"), ("IQN", "adaptive"))],
        "secondary": [(("IQN", "greedy"), ("DQN", "greedy")), (("DRIQN", "greedy"), ("DQN", "greedy"))],
        "metrics": (),
    },
    3: {
        "primary": [(("DRIQN-W", "greedy"), ("DRIQN", "greedy"))],
        "secondary": [(("DRIQN-W", "adaptive"), ("DRIQN", "adaptive")), (("DRIQN-W", "greedy"), ("IQN", "greedy"))],
        "metrics": ("CR", "AT"),
    },
}


def label(row: Row) -> str:
    return f"{row[0]}-{row[1]}"


def pair_label(pair: tuple[Row, Row]) -> str:
    return f"{label(pair[0])} - {label(pair[1])}"


def reading(comparison: dict[str, Any] | None, bonferroni: dict[str, Any] | None) -> str:
    """The registered reading of a primary comparison."""
    if comparison is None or not math.isfinite(comparison.get("low", math.nan)):
        return "not enough paired seeds"
    if comparison["low"] > 0 or comparison["high"] < 0:
        direction = "higher" if comparison["low"] > 0 else "lower"
        corrected = bonferroni is not None and (bonferroni["low"] > 0 or bonferroni["high"] < 0)
        return f"{direction} (after the correction)" if corrected else f"{direction} (not after the correction)"
    return "no difference detected"


def _rows(plan: dict[str, Any]) -> list[Row]:
    rows: list[Row] = []
    for pair in (*plan["primary"], *plan["secondary"]):
        rows += [row for row in pair if row not in rows]
    return rows


def _analyse_setting(records: dict[str, dict], setting: Any, plan: dict[str, Any], bonferroni: float) -> dict[str, Any]:
    conditions = list(setting.conditions)
    metrics = ["SR_worst", "SR", *(f"SR[{condition}]" for condition in conditions), *plan["metrics"]]
    rows = _rows(plan)
    values = {
        label(row): {metric: method_values_by_seed(records, row[0], "heldout", row[1], metric) for metric in metrics}
        for row in rows
    }
    for row in rows:
        for metric in ("SR_clean", "SR_blanked", "SR_drop"):
            values[label(row)][metric] = method_values_by_seed(records, row[0], "heldout_sonar", row[1], metric)
    result: dict[str, Any] = {
        "label": setting.label,
        "setting": setting.to_json(),
        "seeds": {label(row): sorted(values[label(row)][PRIMARY]) for row in rows},
        "primary": {},
        "secondary": {},
        "rows": {},
        "worst_condition": {},
        "qp": {},
    }
    for pair in plan["primary"]:
        first, second = values[label(pair[0])][PRIMARY], values[label(pair[1])][PRIMARY]
        comparison = compare_by_seed(first, second)
        corrected = compare_by_seed(first, second, bonferroni)
        result["primary"][pair_label(pair)] = {
            "comparison": comparison,
            "bonferroni": corrected,
            "reading": reading(comparison, corrected),
        }
    for pair in (*plan["primary"], *plan["secondary"]):
        first, second = values[label(pair[0])], values[label(pair[1])]
        found = {metric: compare_by_seed(first[metric], second[metric]) for metric in metrics if first[metric]}
        result["secondary"][pair_label(pair)] = {metric: c for metric, c in found.items() if c is not None}
    for row in rows:
        result["rows"][label(row)] = {metric: mean_interval(found) for metric, found in values[label(row)].items() if found}
        worst = Counter()
        for record in records.values():
            entry = (record.get("heldout") or {}).get(row[1]) if record.get("method") == row[0] else None
            if entry and entry.get("worst_condition") is not None:
                worst[str(entry["worst_condition"])] += 1
        result["worst_condition"][label(row)] = dict(worst.most_common())
    return result


def analyze(
    results_dir: Path, table: int, levels: list[float] | None = None, n_seeds: int = 5, allow_incomplete: bool = False
) -> dict[str, Any]:
    """Every number the table's pre-registration promises, from the finished runs of ``results_dir/runs``."""

    if table not in PLANS:
        raise ValueError(f"table={table!r}: issue 18 registered tables 1, 2 and 3")
    spec = get_table(table)
    if levels:
        if table != 1:
            raise ValueError(f"--levels is for Table 1 (its levels); table {table} has one setting")
        spec = spec.with_levels(levels)
    plan = PLANS[table]
    runs_dir = results_dir / "runs"
    every = {run_id: record for run_id, record in load_results(runs_dir).items() if record}
    family = len(plan["primary"]) * len(spec.settings)
    bonferroni = 1.0 - (1.0 - CONFIDENCE) / family
    analysis: dict[str, Any] = {"table": table, "bonferroni_confidence": bonferroni, "family": family, "settings": {}}
    missing: dict[str, int] = {}
    for setting in spec.settings:
        records = {run_id: record for run_id, record in every.items() if NoiseSetting.from_json(record["setting"]) == setting}
        found = _analyse_setting(records, setting, plan, bonferroni)
        for row_label, seeds in found["seeds"].items():
            if len(seeds) < n_seeds:
                missing[f"{row_label} at {setting.name}"] = n_seeds - len(seeds)
        for run_id, record in sorted(records.items()):
            method = METHODS.get(record["method"])
            if method is not None and method.algo == "driqn" and (runs_dir / run_id / "progress.csv").is_file():
                found["qp"][run_id] = qp_diagnostics(runs_dir / run_id)
        analysis["settings"][setting.name] = found
    if missing and not allow_incomplete:
        raise ValueError(
            f"table {table} is incomplete: seeds with a held-out {PRIMARY} missing per row {missing} (under {runs_dir}); "
            "finish the runs, or pass --allow-incomplete for a look that is not the analysis"
        )
    analysis["complete"] = not missing
    return analysis


def sentences(analysis: dict[str, Any]) -> list[str]:
    """The primary results as sentences, with their registered reading."""

    lines = []
    for found in analysis["settings"].values():
        lines.append(f"Table {analysis['table']}, {found['label']}; seeds per row: {found['seeds']}")
        for pair, primary in found["primary"].items():
            first, second = pair.split(" - ")
            if primary["comparison"] is None:
                lines.append(f"{pair}: fewer than 2 paired seeds")
                continue
            text = format_paired_difference(f"{first} worst-condition SR", second, primary["comparison"])
            band = primary["bonferroni"]
            interval = f"[{format_number(band['low'])}, {format_number(band['high'])}]"
            lines.append(f"{text}; Bonferroni interval ({band['confidence']:.4g}) {interval}: {primary['reading']}")
    return lines


def markdown_tables(analysis: dict[str, Any]) -> str:
    """The analysis as markdown, per setting: the primary metric seed by seed with its comparisons; the secondary
    comparisons; each row's held-out means; the worst conditions; the QP diagnostics (mean over seeds of each run's
    mean over its dumps, all of training / second half)."""
    lines: list[str] = []
    for found in analysis["settings"].values():
        rows = list(found["seeds"])
        seeds = sorted({seed for values in found["seeds"].values() for seed in values})
        lines += [f"### {found['label']}", ""]
        lines += [
            f"Primary: {PRIMARY} of the final models on the held-out grid, per seed; the registered pairs (mean, 95% "
            f"t-interval, exact sign-flip p, Bonferroni interval at {analysis['bonferroni_confidence']:.4g}).",
            "",
            "| row | " + " | ".join(f"seed {seed}" for seed in seeds) + " | mean |",
            "|---|" + "---|" * (len(seeds) + 1),
        ]
        for row in rows:
            entry = found["rows"].get(row, {}).get(PRIMARY, {"seeds": [], "values": [], "mean": math.nan})
            by_seed = dict(zip(entry["seeds"], entry["values"]))
            cells = [format_number(by_seed.get(seed, math.nan)) for seed in seeds] + [format_number(entry["mean"])]
            lines.append(f"| {row} | " + " | ".join(cells) + " |")
        lines += ["", "| pair | difference [95%] | p | Bonferroni interval | reading |", "|---|---|---|---|---|"]
        for pair, primary in found["primary"].items():
            comparison, band = primary["comparison"], primary["bonferroni"]
            p_value = format_number(comparison["p_value"]) if comparison else "n/a"
            interval = f"[{format_number(band['low'])}, {format_number(band['high'])}]" if band else "n/a"
            lines.append(
                f"| {pair.replace(' - ', ' − ')} | {format_comparison(comparison)} | {p_value} | {interval} | "
                f"{primary['reading']} |"
            )
        metrics = sorted({metric for pair in found["secondary"].values() for metric in pair}, key=_metric_order)
        lines += [
            "",
            "Secondary: the registered pairs by metric, difference [95% t-interval] (p).",
            "",
            "| pair | " + " | ".join(metrics) + " |",
            "|---|" + "---|" * len(metrics),
        ]
        for pair, by_metric in found["secondary"].items():
            cells = [
                f"{format_comparison(by_metric[m])} ({format_number(by_metric[m]['p_value'])})" if m in by_metric else "n/a"
                for m in metrics
            ]
            lines.append(f"| {pair.replace(' - ', ' − ')} | " + " | ".join(cells) + " |")
        means = sorted({metric for row in found["rows"].values() for metric in row}, key=_metric_order)
        lines += [
            "",
            "Rows: held-out means [95% t-interval] over seeds; worst condition: how many seeds had it as their worst.",
            "",
            "| row | " + " | ".join(means) + " | worst condition |",
            "|---|" + "---|" * (len(means) + 1),
        ]
        for row in rows:
            entries = found["rows"].get(row, {})
            cells = [
                f"{format_number(entries[m]['mean'])} [{format_number(entries[m]['low'])}, "
                f"{format_number(entries[m]['high'])}]"
                if m in entries
                else "n/a"
                for m in means
            ]
            worst = ", ".join(f"{name} {count}" for name, count in found["worst_condition"].get(row, {}).items()) or "n/a"
            lines.append(f"| {row} | " + " | ".join(cells) + f" | {worst} |")
        lines += qp_table(found["qp"], sorted({run_id.split("/")[0] for run_id in found["qp"]}))
        lines.append("")
    return "\n".join(lines) + "\n"


def _metric_order(metric: str) -> tuple[int, str]:
    """Columns in the order of the pre-registrations: primary, mean SR, per condition, the paper's, sonar reliance."""
    order = ["SR_worst", "SR", "SR[", "CR", "AT", "SR_clean", "SR_blanked", "SR_drop"]
    key = "SR[" if metric.startswith("SR[") else metric
    return (order.index(key) if key in order else len(order)), metric


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", type=Path, help="the table's output directory of sb3-driqn reproduce")
    parser.add_argument("--table", type=int, required=True, choices=sorted(PLANS), help="1, 2 or 3")
    parser.add_argument("--levels", type=float, nargs="+", help="Table 1's levels in this directory (e.g. 0.4 0.2)")
    parser.add_argument("--seeds", type=int, default=5, help="seeds per trained row (default 5)")
    parser.add_argument("--allow-incomplete", action="store_true", help="analyse what exists (not the analysis)")
    args = parser.parse_args(argv)

    try:
        analysis = analyze(args.results, args.table, args.levels, args.seeds, args.allow_incomplete)
    except ValueError as error:
        print(f"table_analysis: error: {error}", file=sys.stderr)
        return 2
    stem = f"analysis-table{args.table}" + ("" if analysis["complete"] else "-incomplete")
    write_analysis(args.results / stem, analysis, markdown_tables(analysis), sentences(analysis))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Every DRIQN - IQN comparison of the committed sweeps, unpaired (issue 35: "paired by seed" shares no randomness
across algorithms, so the page should not lean on a pairing that does not exist).

The registered analyses paired seed k of DRIQN with seed k of IQN. Two algorithms trained from the same seed number
share no randomness beyond, at most, the draw of the training episodes, so this script recomputes each comparison as
what it is: two groups of runs. Per comparison, from the committed runs (nothing is trained or evaluated): the
greedy worst-condition SR on the held-out grid of the final models (the registered primary), and the greedy mean
SR there of the best checkpoints (exploratory; the metric the pages give for them). For each: the difference of the
means with Welch's 95% t-interval and the permutation test over runs
(:func:`~sb3_driqn.experiments.stats.welch_difference`), beside the paired interval the pages give. It chooses
nothing and reads nothing new: the same runs, another test.

Usage: ``python -m sb3_driqn.experiments.analysis.dro_overview [--results results] [--output results/dro-overview]``
writes ``<output>.json`` and ``<output>.md`` and prints one line per comparison.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sb3_driqn.experiments.analysis.shared import difference_text, welch_and_paired, write_analysis
from sb3_driqn.experiments.presets import FOUR_CONDITIONS, MAIN_CONDITIONS, RARE_HARD, NoiseSetting
from sb3_driqn.experiments.protocol import best_heldout_records
from sb3_driqn.experiments.stats import method_values_by_seed
from sb3_driqn.experiments.sweep import load_results

__all__ = ["COMPARISONS", "Comparison", "analyze", "main"]

PRIMARY = "SR_worst"
#: The best checkpoints' metric, as the results pages compare them.
BEST_METRIC = "SR"


@dataclass(frozen=True)
class Comparison:
    """One registered (or reported) DRIQN - IQN comparison: where its runs are and on which setting."""

    name: str
    results_dir: str
    setting: NoiseSetting
    registered: str
    first: str = "DRIQN"
    second: str = "IQN"


#: The comparisons of docs/dro.md, in its order (paths relative to the results folder).
COMPARISONS = (
    Comparison("Table 1 at 0.6", "table1-level0.6-5e5", NoiseSetting(MAIN_CONDITIONS, 0.6), "not registered"),
    Comparison("Table 1 at 0.4", "table1-levels0.4-0.2-5e5", NoiseSetting(MAIN_CONDITIONS, 0.4), "registered"),
    Comparison("Table 1 at 0.2", "table1-levels0.4-0.2-5e5", NoiseSetting(MAIN_CONDITIONS, 0.2), "registered"),
    Comparison("Table 2: four types at 0.5", "table2-level0.5-5e5", NoiseSetting(FOUR_CONDITIONS, 0.5), "registered"),
    Comparison(
        "DRO setting 1: gaussian + poisson 0.6",
        "dro-study-gp0.6",
        NoiseSetting(MAIN_CONDITIONS, 0.6),
        "registered after its runs' outcome was known",
    ),
    Comparison("DRO setting 2: rare, hard", "dro-study-rare-hard", RARE_HARD, "registered"),
)


def _values(comparison: Comparison, runs_dir: Path, source: str, metric: str) -> dict[str, list[dict[str, Any]]]:
    """``{method: [{"seed", metric}, ...]}`` of the comparison's two arms, greedy, from ``source``: the final models'
    held-out grid (``"heldout"``) or the best checkpoints' (``"best"``)."""
    if source == "heldout":
        records = {
            run_id: record
            for run_id, record in load_results(runs_dir).items()
            if record and NoiseSetting.from_json(record["setting"]) == comparison.setting
        }
    else:
        records = best_heldout_records(runs_dir, comparison.setting, (comparison.first, comparison.second))
    return {
        method: [
            {"seed": seed, metric: value}
            for seed, value in method_values_by_seed(records, method, source, "greedy", metric).items()
        ]
        for method in (comparison.first, comparison.second)
    }


def analyze(results: Path, comparisons: tuple[Comparison, ...] = COMPARISONS) -> dict[str, Any]:
    """Each comparison's final-model and best-checkpoint differences, Welch and paired (see the module).

    :raises ValueError: a comparison's results directory is missing
    """
    analysis: dict[str, Any] = {
        "final_metric": f"greedy {PRIMARY} of the final models on the held-out grid (the registered primary)",
        "best_checkpoint_metric": f"greedy {BEST_METRIC} of the best checkpoints on the held-out grid (exploratory)",
        "comparisons": [],
    }
    for comparison in comparisons:
        runs_dir = results / comparison.results_dir / "runs"
        if not runs_dir.is_dir():
            raise ValueError(f"{runs_dir} does not exist: the runs of {comparison.name!r} are not there")
        entry: dict[str, Any] = {
            "name": comparison.name,
            "results_dir": comparison.results_dir,
            "setting": comparison.setting.to_json(),
            "registered": comparison.registered,
            "first": comparison.first,
            "second": comparison.second,
        }
        for source, key, metric in (("heldout", "final", PRIMARY), ("best", "best_checkpoint", BEST_METRIC)):
            values = _values(comparison, runs_dir, source, metric)
            entry[key] = {
                "metric": metric,
                "runs": values,
                "difference": welch_and_paired(values[comparison.first], values[comparison.second], metric),
            }
        analysis["comparisons"].append(entry)
    return analysis


def render(analysis: dict[str, Any]) -> tuple[str, list[str]]:
    """The markdown table and one line per comparison."""
    lines = []
    markdown = [
        "# DRIQN - IQN, unpaired",
        "",
        "Written by `python -m sb3_driqn.experiments.analysis.dro_overview` from the committed runs. DRIQN - IQN, "
        "greedy, on the held-out grid: the final models' worst-condition SR (the registered primary) and the best "
        "checkpoints' mean SR (exploratory, the metric the pages give for them). Each: Welch's 95% interval and the "
        "permutation test over runs (the test to read), then the paired-by-seed interval the pages gave.",
        "",
        "| comparison | registered | final models | best checkpoints |",
        "|---|---|---|---|",
    ]
    for entry in analysis["comparisons"]:
        final = difference_text(entry["final"]["difference"])
        best = difference_text(entry["best_checkpoint"]["difference"])
        markdown.append(f"| {entry['name']} | {entry['registered']} | {final} | {best} |")
        lines.append(f"{entry['name']}: final models {final}; best checkpoints {best}")
    return "\n".join(markdown) + "\n", lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=Path("results"), help="the results folder (default results)")
    parser.add_argument("--output", type=Path, default=Path("results") / "dro-overview", help="stem of the output files")
    args = parser.parse_args(argv)
    try:
        analysis = analyze(args.results)
    except ValueError as error:
        print(f"dro_overview: error: {error}", file=sys.stderr)
        return 2
    markdown, lines = render(analysis)
    write_analysis(args.output, analysis, markdown, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())

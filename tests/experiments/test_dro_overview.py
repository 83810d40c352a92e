"""The unpaired overview of every DRIQN - IQN comparison (issue 35): on the committed runs it reproduces the paired
numbers the registered analyses gave, and adds Welch's interval over the same values."""

from __future__ import annotations

from pathlib import Path

import pytest

from sb3_driqn.experiments.analysis.dro_overview import COMPARISONS, Comparison, analyze, main
from sb3_driqn.experiments.presets import MAIN_CONDITIONS, NoiseSetting
from sb3_driqn.experiments.stats import welch_difference

RESULTS = Path(__file__).resolve().parents[2] / "results"


@pytest.fixture(scope="module")
def overview():
    return {entry["name"]: entry for entry in analyze(RESULTS)["comparisons"]}


@pytest.mark.parametrize(
    ("name", "mean", "low", "high"),
    [
        # the registered primaries as the analyses wrote them (paired by seed)
        ("Table 1 at 0.4", -0.39, -0.86, 0.08),
        ("Table 1 at 0.2", 0.08, -0.19, 0.35),
        ("Table 2: four types at 0.5", 0.09, -0.03, 0.21),
        ("DRO setting 1: gaussian + poisson 0.6", -0.27, -0.42, -0.12),
        ("DRO setting 2: rare, hard", -0.04, -0.35, 0.28),
    ],
)
def test_the_paired_primaries_are_those_of_the_registered_analyses(overview, name, mean, low, high):
    paired = overview[name]["final"]["difference"]["paired"]
    assert (round(paired["mean"], 2), round(paired["low"], 2), round(paired["high"], 2)) == (mean, low, high)


def test_welch_is_computed_on_the_same_five_runs_a_side(overview):
    for entry in overview.values():
        runs = entry["final"]["runs"]
        assert [len(runs["DRIQN"]), len(runs["IQN"])] == [5, 5], entry["name"]
        welch = entry["final"]["difference"]["welch"]
        expected = welch_difference([run["SR_worst"] for run in runs["DRIQN"]], [run["SR_worst"] for run in runs["IQN"]])
        assert welch == expected
    assert len(overview) == len(COMPARISONS)


def test_a_missing_results_directory_is_one_line(tmp_path, capsys):
    missing = (Comparison("nowhere", "no-such-sweep", NoiseSetting(MAIN_CONDITIONS, 0.6), "registered"),)
    with pytest.raises(ValueError, match=r"no-such-sweep/runs does not exist: the runs of 'nowhere' are not there"):
        analyze(tmp_path, missing)
    assert main(["--results", str(tmp_path), "--output", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err.count("\n") == 1

"""Paper-style tables: the Improvement row recomputed from the paper's own Table 1, marks, formats."""

import pytest

from sb3_driqn.experiments.tables import (
    best_and_runner_up,
    improvement_row,
    load_paper_table,
    results_table,
    rows_from_summaries,
    save_results_table,
    split_row_name,
)
from sb3_driqn.navigation.metrics import summarize_episodes

# The Improvement row printed in the paper's Table 1 (TR at 0.4 is printed "--": DRIQN ties IQN at 0.04).
PAPER_IMPROVEMENT = {
    "SR": [13.51, 10.00, 3.28],
    "CR": [12.28, 6.67, -12.12],
    "TR": [66.67, None, 50.00],
    "FCR": [39.24, 121.12, 99.48],
    "AT": [35.46, 27.18, 48.05],
    "AE": [27.99, 37.15, 41.84],
}


@pytest.fixture(scope="module")
def table1(shared_reference):
    return load_paper_table(shared_reference / "paper_results.json")


def test_improvement_row_reproduces_the_papers_percentages(table1):
    rows, levels = table1
    computed = improvement_row(rows, levels=levels)
    assert computed["SR"]["0.6"] == pytest.approx(13.51, abs=0.005)
    assert computed["CR"]["0.6"] == pytest.approx(12.28, abs=0.005)
    assert computed["CR"]["0.2"] == pytest.approx(-12.12, abs=0.005)
    assert computed["FCR"]["0.6"] == pytest.approx(39.24, abs=0.005)
    for column, printed in PAPER_IMPROVEMENT.items():
        for level, value in zip(levels, printed):
            if value is None:
                assert computed[column][level] == pytest.approx(0.0), "a tie gives 0 % improvement"
            else:
                assert computed[column][level] == pytest.approx(value, abs=0.005), (column, level)


def test_marks_follow_the_paper_on_table1(table1):
    rows, levels = table1
    markdown = results_table(rows, levels=levels)
    lines = markdown.splitlines()
    driqn_greedy = next(line for line in lines if line.startswith("| DRIQN | Greedy"))
    iqn_greedy = next(line for line in lines if line.startswith("| IQN | Greedy"))
    assert "**0.42**" in driqn_greedy and "<u>0.37</u>" in iqn_greedy  # SR at 0.6
    ba = next(line for line in lines if line.startswith("| BA |"))
    assert "**0.33**" in ba  # CR at 0.2: a non-DRIQN row is best
    assert "| n/a |" in ba  # FCR is undefined for planners
    improvement = lines[-1]
    assert improvement.startswith("| **Improvement (%)**") and "**13.51**" in improvement and "| -12.12 |" in improvement


def test_best_and_runner_up_when_a_baseline_is_best():
    bold, underline, best_driqn, runner_up = best_and_runner_up(
        {"BA": 0.33, "IQN-greedy": 0.37, "DRIQN-greedy": 0.37, "DRIQN-adaptive": 0.49}, "CR"
    )
    assert bold == {"BA"} and underline == {"IQN-greedy", "DRIQN-greedy"}
    assert (best_driqn, runner_up) == (0.37, 0.33)


def test_latex_output_has_the_papers_structure(table1, tmp_path):
    rows, levels = table1
    latex = results_table(rows, levels=levels, fmt="latex", caption="Overall", label="tab:overall")
    assert r"\textbf{0.42}" in latex and r"\underline{0.37}" in latex
    assert r"\multicolumn{2}{c|}{\textbf{Improvement (\%)}}" in latex and r"\textbf{13.51}" in latex
    assert latex.count(r"\multicolumn{3}") == 6 and r"\label{tab:overall}" in latex
    path = save_results_table(tmp_path / "table1.tex", rows, levels=levels)
    assert path.read_text() == results_table(rows, levels=levels, fmt="latex")


def test_table_from_summaries_mean_std_and_undefined_times():
    def summary(outcomes, time=10.0):
        episodes = [
            {"scenario_id": index, "outcome": outcome, "length": 10, "discounted_return": 1.0, "time": time, "energy": 5.0}
            for index, outcome in enumerate(outcomes)
        ]
        return summarize_episodes(episodes)

    runs = {
        "IQN-greedy": {"0.6": [summary(["success", "collision"]), summary(["success", "success"])]},
        "DRIQN-greedy": {"0.6": [summary(["collision", "timeout"]), summary(["collision", "collision"])]},
    }
    rows, levels = rows_from_summaries(runs)
    assert levels == ["0.6"]
    assert rows["IQN-greedy"]["SR"]["0.6"] == {"mean": 0.75, "std": pytest.approx(0.5**0.5 / 2)}, "sample std (ddof=1)"
    assert rows["DRIQN-greedy"]["AT"]["0.6"]["mean"] is None
    markdown = results_table(rows, levels=levels)
    assert "**0.75 ± 0.35**" in markdown
    driqn_line = next(line for line in markdown.splitlines() if line.startswith("| DRIQN"))
    assert driqn_line.count("n/a") == 2 and " 0.00 ±" not in driqn_line.split("|")[-2]
    assert "nan" not in markdown.lower()


def test_table_without_levels_and_bad_input(shared_reference):
    rows, levels = load_paper_table(shared_reference / "paper_results.json", "table2_four_noise_types_greedy")
    assert levels is None
    markdown = results_table(rows)
    assert "**0.58**" in markdown and "<u>0.54</u>" in markdown
    with pytest.raises(ValueError, match="not a table format"):
        results_table(rows, fmt="html")
    with pytest.raises(ValueError, match="not a summary metric"):
        results_table(rows, columns=["SR", "XX"])
    with pytest.raises(ValueError, match="rows is empty"):
        results_table({})
    with pytest.raises(ValueError, match="available"):
        load_paper_table(shared_reference / "paper_results.json", "table9")
    assert split_row_name("DRIQN-W-adaptive") == ("DRIQN-W", "Adaptive") and split_row_name("APF") == ("APF", "")


def test_plain_text_table_for_terminals_and_the_condition_columns():
    from sb3_driqn.experiments.tables import table_legend
    from sb3_driqn.navigation.metrics import EpisodeRecord

    def summary(gaussian, poisson):
        episodes = [
            EpisodeRecord(0, outcome, 10, 1.0, time=10.0, energy=5.0, noise_group=0, noise_condition="gaussian")
            for outcome in gaussian
        ]
        episodes += [
            EpisodeRecord(0, outcome, 10, 1.0, time=10.0, energy=5.0, noise_group=1, noise_condition="poisson")
            for outcome in poisson
        ]
        return summarize_episodes(episodes)

    columns = ("SR", "SR[gaussian]", "SR[poisson]", "SR_worst", "AT")
    runs = {
        "APF": {None: [summary(["collision", "collision"], ["collision", "collision"])]},
        "IQN-greedy": {None: [summary(["success", "collision"], ["success", "success"])] * 2},
        "DRIQN-greedy": {None: [summary(["success", "success"], ["success", "collision"])] * 2},
    }
    rows, _ = rows_from_summaries(runs, columns)
    assert rows["IQN-greedy"]["SR_worst"] == {"mean": 0.5, "std": 0.0} and rows["APF"]["AT"]["mean"] is None
    assert rows["DRIQN-greedy"]["SR[gaussian]"]["mean"] == 1.0
    text = results_table(rows, columns=columns, fmt="text")
    assert "**" not in text and "<u>" not in text and "|" not in text
    lines = text.splitlines()
    assert lines[0].split() == [
        "Method",
        "Strategy",
        "SR",
        "↑",
        "SR",
        "gaussian",
        "↑",
        "SR",
        "poisson",
        "↑",
        "SR",
        "worst",
        "↑",
        "AT",
        "(s)",
        "↓",
    ]
    assert len({len(line) for line in lines if not line.startswith("APF")}) <= 2, "columns are padded to one width"
    assert lines[2].split()[-1] == "n/a" and "0.75 ± 0.00*" in text and "Improvement (%)" in lines[-1]
    markdown = results_table(rows, columns=columns)
    assert "| Worst-condition SR ↑ |" in markdown and "SR gaussian ↑" in markdown and "**1.00 ± 0.00**" in markdown
    legend = table_legend(columns, text=True)
    for words in ("Improvement (%)", "in seconds", "n/a: undefined", "*: the best row"):
        assert words in legend
    assert table_legend(("SR",), improvement=False).startswith("- bold: the best row") and "AT:" not in table_legend(("SR",))

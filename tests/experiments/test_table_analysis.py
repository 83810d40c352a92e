"""Issue 18's pre-registered analysis (sb3_driqn.experiments.analysis.table_analysis) on made-up runs: the registered
pairs, their Bonferroni family, the readings, the worst conditions and the refusal of an incomplete table."""

import csv
import importlib
import json
from pathlib import Path

import pytest

from sb3_driqn.experiments.presets import FOUR_CONDITIONS, MAIN_CONDITIONS, NoiseSetting
from sb3_driqn.experiments.stats import paired_difference

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def table_analysis():
    return importlib.import_module("sb3_driqn.experiments.analysis.table_analysis")


def write_run(runs: Path, method: str, setting: NoiseSetting, seed: int, sr: dict[str, dict[str, float]], qp=False):
    """A finished run whose held-out summary per strategy has the given SR per condition."""
    run_id = f"{method}/{setting.name}/seed_{seed}"
    run_dir = runs / run_id
    run_dir.mkdir(parents=True)
    heldout, sonar = {}, {}
    for strategy, by_condition in sr.items():
        worst = min(by_condition, key=by_condition.get)
        heldout[strategy] = {
            "SR": sum(by_condition.values()) / len(by_condition),
            "SR_by_condition": by_condition,
            "SR_worst": by_condition[worst],
            "worst_condition": worst,
            "CR": 0.3,
            "AT": 100.0 + seed,
        }
        sonar[strategy] = {"SR_clean": 0.8, "SR_blanked": 0.5, "SR_drop": 0.3}
    record = {"method": method, "setting": setting.to_json(), "seed": seed, "heldout": heldout, "heldout_sonar": sonar}
    (run_dir / "unit.json").write_text(json.dumps({"run_id": run_id, "config": {}}))
    (run_dir / "result.json").write_text(json.dumps(record))
    (run_dir / "done").write_text("")
    if qp:
        with (run_dir / "progress.csv").open("w", newline="") as stream:
            writer = csv.writer(stream)
            writer.writerow(["time/total_timesteps", "train/lambda_0", "train/lambda_max"])
            writer.writerows([[1000, 0.4, 0.6], [2000, 0.6, 0.8]])


def both(by_condition: dict[str, float]) -> dict[str, dict[str, float]]:
    return {"greedy": by_condition, "adaptive": by_condition}


def test_table_2_reads_both_registered_pairs_at_the_bonferroni_level_of_two(tmp_path, table_analysis):
    setting = NoiseSetting(FOUR_CONDITIONS, 0.5)
    noise = [0.10, -0.10, 0.05, -0.05, 0.0]
    for seed in range(5):
        base = {"gaussian": 0.7, "poisson": 0.6, "salt_and_pepper": 0.5, "occlusion": 0.3 + 0.01 * seed}
        write_run(tmp_path / "runs", "IQN", setting, seed, both(base))
        write_run(tmp_path / "runs", "DQN", setting, seed, {"greedy": dict(base, occlusion=0.1)})
        greedy = dict(base, occlusion=base["occlusion"] + 0.05 + 0.01 * seed)  # higher on every seed
        adaptive = dict(base, occlusion=base["occlusion"] + noise[seed])  # no difference
        write_run(tmp_path / "runs", "DRIQN", setting, seed, {"greedy": greedy, "adaptive": adaptive}, qp=True)
    analysis = table_analysis.analyze(tmp_path, 2)
    assert analysis["complete"] and analysis["family"] == 2
    found = analysis["settings"][setting.name]
    greedy = found["primary"]["DRIQN-greedy - IQN-greedy"]
    expected = paired_difference(
        {s: 0.3 + 0.01 * s + 0.05 + 0.01 * s for s in range(5)}, {s: 0.3 + 0.01 * s for s in range(5)}, 0.95
    )
    assert greedy["comparison"]["mean"] == pytest.approx(expected["mean"]) == pytest.approx(0.07)
    assert greedy["bonferroni"]["confidence"] == pytest.approx(0.975) and greedy["bonferroni"]["low"] < expected["low"]
    assert greedy["reading"] == "higher (after the correction)"
    assert found["primary"]["DRIQN-adaptive - IQN-adaptive"]["reading"] == "no difference detected"
    assert found["worst_condition"]["IQN-greedy"] == {"occlusion": 5}
    assert found["secondary"]["IQN-greedy - DQN-greedy"]["SR[occlusion]"]["mean"] == pytest.approx(0.22)
    assert found["qp"]["DRIQN/" + setting.name + "/seed_0"]["lambda_0"]["mean"] == pytest.approx(0.5)
    text = table_analysis.markdown_tables(analysis)
    assert "| DRIQN-greedy − IQN-greedy | +0.07 [" in text and "higher (after the correction)" in text
    assert "occlusion 5" in text and "`lambda_0` | 0.50 / 0.60 |" in text
    lines = table_analysis.sentences(analysis)
    assert any(
        "DRIQN-adaptive worst-condition SR − IQN-adaptive" in line and "no difference detected" in line for line in lines
    )


def test_table_1_makes_the_pair_at_each_level_and_refuses_an_incomplete_sweep(tmp_path, table_analysis):
    for level in (0.4, 0.2):
        setting = NoiseSetting(MAIN_CONDITIONS, level)
        for seed in range(5 if level == 0.4 else 4):
            for method, poisson in (("DQN", 0.2), ("IQN", 0.5), ("DRIQN", 0.4 + 0.01 * seed)):
                strategies = {"greedy": {"gaussian": 0.8, "poisson": poisson}}
                if method != "DQN":
                    strategies["adaptive"] = {"gaussian": 0.7, "poisson": poisson}
                write_run(tmp_path / "runs", method, setting, seed, strategies)
    with pytest.raises(ValueError, match=r"table 1 is incomplete: .*'DQN-greedy at gaussian\+poisson-0\.2': 1"):
        table_analysis.analyze(tmp_path, 1, [0.4, 0.2])
    analysis = table_analysis.analyze(tmp_path, 1, [0.4, 0.2], allow_incomplete=True)
    assert (
        not analysis["complete"]
        and analysis["family"] == 2
        and list(analysis["settings"])
        == [
            "gaussian+poisson-0.4",
            "gaussian+poisson-0.2",
        ]
    )
    primary = analysis["settings"]["gaussian+poisson-0.4"]["primary"]["DRIQN-greedy - IQN-greedy"]
    assert primary["comparison"]["mean"] == pytest.approx(-0.08) and primary["reading"] == "lower (after the correction)"
    assert set(analysis["settings"]["gaussian+poisson-0.4"]["secondary"]) == {
        "DRIQN-greedy - IQN-greedy",
        "DRIQN-adaptive - IQN-adaptive",
        "IQN-greedy - DQN-greedy",
        "DRIQN-greedy - DQN-greedy",
        "IQN-greedy - IQN-adaptive",
    }
    assert table_analysis.main([str(tmp_path), "--table", "1", "--levels", "0.4", "0.2"]) == 2, "incomplete"
    assert not (tmp_path / "analysis-table1.json").exists()
    assert table_analysis.main([str(tmp_path), "--table", "1", "--levels", "0.4", "0.2", "--allow-incomplete"]) == 0
    assert (tmp_path / "analysis-table1-incomplete.json").is_file() and (tmp_path / "analysis-table1-incomplete.md").is_file()
    with pytest.raises(ValueError, match="--levels is for Table 1"):
        table_analysis.analyze(tmp_path, 2, [0.4])


def test_table_3_compares_the_whole_network_substitution_with_driqn_on_its_columns(tmp_path, table_analysis):
    setting = NoiseSetting(MAIN_CONDITIONS, 0.6)
    for seed in range(5):
        write_run(tmp_path / "runs", "IQN", setting, seed, both({"gaussian": 0.6, "poisson": 0.5}))
        write_run(tmp_path / "runs", "DRIQN", setting, seed, both({"gaussian": 0.6, "poisson": 0.45 + 0.02 * seed}))
        write_run(tmp_path / "runs", "DRIQN-W", setting, seed, both({"gaussian": 0.5, "poisson": 0.45 + 0.02 * seed}))
    analysis = table_analysis.analyze(tmp_path, 3)
    found = analysis["settings"][setting.name]
    assert analysis["family"] == 1 and analysis["bonferroni_confidence"] == pytest.approx(0.95)
    assert list(found["primary"]) == ["DRIQN-W-greedy - DRIQN-greedy"]
    assert found["primary"]["DRIQN-W-greedy - DRIQN-greedy"]["reading"] == "no difference detected", "equal worst SRs"
    secondary = found["secondary"]["DRIQN-W-greedy - DRIQN-greedy"]
    assert secondary["SR[gaussian]"]["mean"] == pytest.approx(-0.1) and secondary["AT"]["mean"] == pytest.approx(0.0)
    assert "DRIQN-W-greedy - IQN-greedy" in found["secondary"] and "CR" in found["rows"]["DRIQN-W-adaptive"]


@pytest.mark.parametrize(
    "directory, registration, table",
    [
        ("table1-levels0.4-0.2-5e5", "PREREGISTRATION.md", 1),
        ("table2-level0.5-5e5", "PREREGISTRATION.md", 2),
        ("table1-level0.6-5e5", "PREREGISTRATION-table3.md", 3),
    ],
)
def test_the_registered_comparisons_are_the_scripts(directory, registration, table, table_analysis):
    """Every pair the script calls primary is one its pre-registration names (Table 3's as "DRIQN-W - DRIQN", of the
    greedy rows)."""
    text = (ROOT / "results" / directory / registration).read_text().replace("−", "-")
    primary = text[text.index("Primary") :]
    for first, second in table_analysis.PLANS[table]["primary"]:
        named = f"{table_analysis.label(first)} - {table_analysis.label(second)}" in primary
        assert named or (f"{first[0]} - {second[0]}" in primary and f"`{table_analysis.PRIMARY}`, {first[1]}" in primary)


def test_columns_follow_the_registration_order(table_analysis):
    metrics = ["SR_drop", "SR[poisson]", "AT", "SR", "SR_clean", "SR[gaussian]", "SR_worst", "SR_blanked", "CR"]
    ordered = sorted(metrics, key=table_analysis._metric_order)
    assert ordered == ["SR_worst", "SR", "SR[gaussian]", "SR[poisson]", "CR", "AT", "SR_clean", "SR_blanked", "SR_drop"]

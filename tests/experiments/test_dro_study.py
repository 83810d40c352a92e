"""The DRO study of issue 16: its pre-registered analysis (sb3_driqn.experiments.analysis.dro_study) on made-up runs,
and the pre-registrations' commands (they name the studies, settings and arms that exist)."""

import csv
import importlib
import importlib.util
import json
import re
from pathlib import Path

import pytest

from sb3_driqn.experiments.presets import DRO_STUDY_METHODS, RARE_HARD, STUDIES
from sb3_driqn.experiments.stats import paired_difference

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def study_analysis():
    return importlib.import_module("sb3_driqn.experiments.analysis.dro_study")


def write_run(runs: Path, method: str, seed: int, sr: dict[str, float], drop: float, lambdas: list[float] | None = None):
    run_id = f"{method}/{RARE_HARD.name}/seed_{seed}"
    run_dir = runs / run_id
    run_dir.mkdir(parents=True)
    mean = sum(sr.values()) / len(sr)
    heldout = {"SR": mean, "SR_by_condition": sr, "SR_worst": min(sr.values()), "worst_condition": min(sr, key=sr.get)}
    sonar = {"SR_clean": 0.9, "SR_blanked": 0.9 - drop, "SR_drop": drop}
    record = {"method": method, "setting": RARE_HARD.to_json(), "seed": seed}
    record |= {"heldout": {"greedy": heldout, "adaptive": heldout}, "heldout_sonar": {"greedy": sonar, "adaptive": sonar}}
    (run_dir / "unit.json").write_text(json.dumps({"run_id": run_id, "config": {}}))
    (run_dir / "result.json").write_text(json.dumps(record))
    (run_dir / "done").write_text("")
    if lambdas is not None:
        with (run_dir / "progress.csv").open("w", newline="") as stream:
            writer = csv.writer(stream)
            writer.writerow(["time/total_timesteps", "train/lambda_0", "train/lambda_1", "train/qp_eta"])
            for index, value in enumerate(lambdas):
                writer.writerow([1000 * (index + 1), value, 1 - value, 1.0])
            writer.writerow([1000 * (len(lambdas) + 1), "", "", ""])  # an evaluation row without training values


def test_the_primary_comparison_is_the_paired_worst_condition_sr_against_iqn(tmp_path, study_analysis):
    runs = tmp_path / "runs"
    iqn_worst = [0.30, 0.40, 0.35, 0.20, 0.50]
    for seed, worst in enumerate(iqn_worst):
        write_run(runs, "IQN", seed, {"gaussian": 0.9, "poisson": worst}, drop=0.2 + 0.01 * seed)
        for offset, arm in enumerate(("DRIQN", "DRIQN-auto", "DRIQN-QP-only")):
            write_run(runs, arm, seed, {"gaussian": 0.8, "poisson": worst + 0.05 * offset + 0.01 * seed}, 0.1, [0.6, 0.8])
        write_run(runs, "IQN-balanced", seed, {"gaussian": 0.85, "poisson": worst + 0.02}, 0.1)
    analysis = study_analysis.analyze(tmp_path, "dro-rare-hard")
    assert analysis["complete"] and analysis["seeds"]["IQN"] == [0, 1, 2, 3, 4]
    primary = analysis["primary"]["DRIQN-auto"]["comparison"]
    expected = paired_difference(
        {s: w + 0.05 + 0.01 * s for s, w in enumerate(iqn_worst)}, dict(enumerate(iqn_worst)), confidence=0.95
    )
    assert primary["mean"] == pytest.approx(expected["mean"]) == pytest.approx(0.07)
    assert primary["p_value"] == pytest.approx(0.0625)  # all five seeds agree: the smallest p with 5 pairs
    bonferroni = analysis["primary"]["DRIQN-auto"]["bonferroni"]
    assert bonferroni["confidence"] == pytest.approx(1 - 0.05 / 3) and bonferroni["low"] < primary["low"]
    greedy = analysis["secondary"]["greedy"]
    # the weighted SR uses the training frequencies 0.85 / 0.15
    assert greedy["IQN"]["SR_weighted"]["values"][0] == pytest.approx(0.85 * 0.9 + 0.15 * 0.30)
    assert greedy["DRIQN - IQN"]["SR[gaussian]"]["mean"] == pytest.approx(-0.1)
    assert analysis["sonar"]["iqn_uses_its_sonar"]["mean"] == pytest.approx(0.22)
    qp = analysis["qp"]["DRIQN/rare-hard/seed_0"]
    assert qp["lambda_0"]["mean"] == pytest.approx(0.7) and qp["lambda_0"]["mean_second_half"] == pytest.approx(0.8)
    assert qp["lambda_1"]["dumps"] == 2 and "IQN/rare-hard/seed_0" not in analysis["qp"]
    # amendment 1: balanced sampling alone, and the QP given balanced sampling (outside the Bonferroni family)
    assert analysis["amendment"]["IQN-balanced - IQN"]["mean"] == pytest.approx(0.02)
    assert analysis["amendment"]["DRIQN-QP-only - IQN-balanced"]["mean"] == pytest.approx(0.10 + 0.02 - 0.02)
    assert set(analysis["primary"]) == {"DRIQN", "DRIQN-auto", "DRIQN-QP-only"}
    lines = study_analysis.sentences(analysis)
    assert any(line.startswith("DRIQN-auto greedy worst-condition SR − IQN: 0.07 [") for line in lines)
    assert any(line.startswith("IQN-balanced greedy worst-condition SR − IQN: 0.02 [") for line in lines)


def test_an_incomplete_study_is_refused_unless_asked(tmp_path, study_analysis):
    write_run(tmp_path / "runs", "IQN", 0, {"gaussian": 0.9, "poisson": 0.3}, drop=0.2)
    with pytest.raises(ValueError, match=r"the study is incomplete: .*'IQN': 4"):
        study_analysis.analyze(tmp_path, "dro-rare-hard")
    analysis = study_analysis.analyze(tmp_path, "dro-rare-hard", allow_incomplete=True)
    assert not analysis["complete"] and analysis["primary"]["DRIQN"]["comparison"] is None


@pytest.mark.parametrize("study, directory", [("dro-gp0.6", "dro-study-gp0.6"), ("dro-rare-hard", "dro-study-rare-hard")])
def test_the_preregistration_names_what_exists(study, directory):
    text = (ROOT / "results" / directory / "PREREGISTRATION.md").read_text()
    commands = re.findall(r"^(?:nice -n 10 )?sb3-driqn reproduce .*$", text, flags=re.MULTILINE)
    assert commands and all(f"--study {study} " in command for command in commands)
    assert all(f"--output results/{directory}" in command for command in commands)
    # the registration names the analysis by the script's path of its day (results/dro_study_analysis.py), which
    # issue 32 made the module sb3_driqn.experiments.analysis.dro_study: same code, same arguments
    assert f"python results/dro_study_analysis.py results/{directory} --study {study}" in text
    assert importlib.util.find_spec("sb3_driqn.experiments.analysis.dro_study") is not None
    assert all(f"`{method}`" in text for method in STUDIES[study].methods)
    assert STUDIES[study].methods[: len(DRO_STUDY_METHODS)] == DRO_STUDY_METHODS
    assert "no difference" in text.lower()


def test_the_exploratory_pairs_compare_one_change_each(tmp_path, study_analysis):
    runs = tmp_path / "runs"
    for seed in range(5):
        for offset, method in enumerate(("IQN", "DRIQN", "DRIQN-auto", "DRIQN-QP-only", "IQN-balanced")):
            write_run(runs, method, seed, {"gaussian": 0.9, "poisson": 0.2 + 0.1 * offset + 0.01 * seed**2}, drop=0.2)
    exploratory = study_analysis.analyze(tmp_path, "dro-rare-hard")["exploratory"]
    assert exploratory["DRIQN-auto - DRIQN"]["mean"] == pytest.approx(0.1)
    assert exploratory["DRIQN - DRIQN-QP-only"]["mean"] == pytest.approx(-0.2)


def test_the_qp_diagnostics_of_a_resumed_run_cover_all_its_segments(tmp_path, study_analysis):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    header = "time/total_timesteps,train/lambda_0,train/lambda_1,train/qp_eta\n"
    # resumed from the checkpoint at 2000 steps; the interrupted process had logged 3000 too, a step done again
    (run_dir / "progress-until-2000.csv").write_text(header + "1000,0.2,0.8,1.0\n2000,0.2,0.8,1.0\n3000,0.9,0.1,1.0\n")
    (run_dir / "progress.csv").write_text(header + "3000,0.6,0.4,1.0\n4000,0.6,0.4,1.0\n")
    diagnostics = study_analysis.qp_diagnostics(run_dir)
    assert diagnostics["lambda_0"] == {"mean": pytest.approx(0.4), "mean_second_half": pytest.approx(0.6), "dumps": 4}
    assert diagnostics["qp_eta"]["dumps"] == 4


def test_the_markdown_tables_show_the_seeds_the_comparisons_and_the_diagnostics(tmp_path, study_analysis):
    runs = tmp_path / "runs"
    for seed in range(5):
        write_run(runs, "IQN", seed, {"gaussian": 0.9, "poisson": 0.3 + 0.1 * seed}, drop=0.2)
        for arm in ("DRIQN", "DRIQN-auto", "DRIQN-QP-only"):
            write_run(runs, arm, seed, {"gaussian": 0.8, "poisson": 0.35 + 0.1 * seed}, 0.1, [0.6, 0.8])
        write_run(runs, "IQN-balanced", seed, {"gaussian": 0.85, "poisson": 0.3 + 0.1 * seed}, 0.1)
    assert study_analysis.main([str(tmp_path), "--study", "dro-rare-hard"]) == 0
    text = (tmp_path / "analysis.md").read_text()
    assert "| IQN | 0.30 | 0.40 | 0.50 | 0.60 | 0.70 | 0.50 |  |  |  |" in text
    auto = next(line for line in text.splitlines() if line.startswith("| DRIQN-auto | 0.35 |"))
    assert "| +0.05 [+0.05, +0.05] | 0.06 |" in auto, "the same +0.05 on every seed: a zero-width interval, p = 2/32"
    assert "| IQN-balanced | 0.30 |" in text and "(amendment)" in text
    assert "| `lambda_0` | 0.70 / 0.80 | 0.70 / 0.80 | 0.70 / 0.80 |" in text
    assert "| `qp_eta` | 1.0000 / 1.0000 |" in text and "| `qp_loss_share` | n/a | n/a | n/a |" in text

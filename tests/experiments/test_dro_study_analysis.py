"""The DRO study's pre-registered analysis (results/dro_study_analysis.py) on synthetic finished runs whose numbers
are known, so that every figure it reports can be checked by hand."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "results"))
import dro_study_analysis as analysis_script  # noqa: E402

from sb3_driqn.experiments.presets import RARE_HARD  # noqa: E402

ARMS = ("IQN", "DRIQN", "DRIQN-auto", "DRIQN-QP-only", "IQN-balanced")
#: worst-condition (poisson) SR per arm and seed; gaussian SR = poisson SR + 0.3
POISSON = {
    "IQN": [0.30, 0.40, 0.35, 0.25, 0.20],
    "DRIQN": [0.30, 0.40, 0.35, 0.25, 0.20],  # no difference at all
    "DRIQN-auto": [0.40, 0.45, 0.50, 0.30, 0.35],  # better on every seed
    "DRIQN-QP-only": [0.25, 0.45, 0.30, 0.30, 0.15],
    "IQN-balanced": [0.35, 0.40, 0.40, 0.30, 0.25],
}


def _write_run(runs: Path, method: str, seed: int, poisson: float, lambda_rare: list[float] | None) -> None:
    gaussian = poisson + 0.3
    heldout = {
        "SR": (gaussian + poisson) / 2,
        "SR_by_condition": {"gaussian": gaussian, "poisson": poisson},
        "SR_worst": poisson,
    }
    sonar = {"SR_clean": 0.9, "SR_blanked": 0.9 - 0.2 - 0.01 * seed, "SR_drop": 0.2 + 0.01 * seed}
    run_dir = runs / method / RARE_HARD.name / f"seed_{seed}"
    run_dir.mkdir(parents=True)
    (run_dir / "unit.json").write_text(json.dumps({"run_id": f"{method}/{RARE_HARD.name}/seed_{seed}", "config": {}}))
    record = {"method": method, "setting": RARE_HARD.to_json(), "seed": seed}
    record |= {"heldout": {"greedy": heldout, "adaptive": heldout}, "heldout_sonar": {"greedy": sonar}}
    (run_dir / "result.json").write_text(json.dumps(record))
    (run_dir / "done").write_text("")
    if lambda_rare is not None:
        with (run_dir / "progress.csv").open("w", newline="") as stream:
            writer = csv.writer(stream)
            writer.writerow(["time/total_timesteps", "train/lambda_0", "train/lambda_1", "train/qp_eta"])
            for step, weight in zip((100, 200, 300, 400), lambda_rare):
                writer.writerow([step, 1 - weight, weight, 1.0])


@pytest.fixture
def study(tmp_path):
    for method, values in POISSON.items():
        for seed, poisson in enumerate(values):
            lambdas = [0.2, 0.4, 0.6, 0.8] if method.startswith("DRIQN") else None
            _write_run(tmp_path / "runs", method, seed, poisson, lambdas)
    return tmp_path


def _t_interval(differences, confidence):
    differences = np.asarray(differences)
    half = stats.t.ppf(0.5 + confidence / 2, len(differences) - 1) * differences.std(ddof=1) / np.sqrt(len(differences))
    return differences.mean() - half, differences.mean() + half


def test_the_primary_comparisons_match_a_hand_computation(study):
    result = analysis_script.analyze(study, "dro-rare-hard")
    assert result["complete"] and result["seeds"]["IQN"] == [0, 1, 2, 3, 4]
    for arm in ("DRIQN-auto", "DRIQN-QP-only"):
        differences = np.subtract(POISSON[arm], POISSON["IQN"])
        comparison = result["primary"][arm]["comparison"]
        assert comparison["mean"] == pytest.approx(differences.mean())
        assert (comparison["low"], comparison["high"]) == pytest.approx(_t_interval(differences, 0.95))
        bonferroni = result["primary"][arm]["bonferroni"]
        assert (bonferroni["low"], bonferroni["high"]) == pytest.approx(_t_interval(differences, 1 - 0.05 / 3))
    auto = result["primary"]["DRIQN-auto"]["comparison"]
    assert auto["p_value"] == pytest.approx(2 / 32)  # every seed favours the arm: the smallest exact p of 5 pairs
    assert result["primary"]["DRIQN"]["comparison"]["mean"] == pytest.approx(0.0)
    balanced = result["amendment"]["IQN-balanced - IQN"]
    assert balanced["mean"] == pytest.approx(np.mean(np.subtract(POISSON["IQN-balanced"], POISSON["IQN"])))
    qp_given_balance = result["amendment"]["DRIQN-QP-only - IQN-balanced"]
    assert qp_given_balance["mean"] == pytest.approx(np.mean(np.subtract(POISSON["DRIQN-QP-only"], POISSON["IQN-balanced"])))


def test_the_secondary_metrics_and_the_manipulation_check(study):
    result = analysis_script.analyze(study, "dro-rare-hard")
    greedy = result["secondary"]["greedy"]
    weighted = greedy["IQN"]["SR_weighted"]["values"]
    assert weighted == pytest.approx([0.85 * (p + 0.3) + 0.15 * p for p in POISSON["IQN"]])
    assert greedy["DRIQN-auto - IQN"]["SR[gaussian]"]["mean"] == pytest.approx(
        np.mean(np.subtract(POISSON["DRIQN-auto"], POISSON["IQN"]))
    )
    check = result["sonar"]["iqn_uses_its_sonar"]
    assert check["mean"] == pytest.approx(0.22) and check["low"] < 0.22 < check["high"]
    assert "SR_drop" not in result["secondary"]["adaptive"]["IQN"], "no adaptive sonar entry was written"
    diagnostics = result["qp"]["DRIQN-auto/rare-hard/seed_0"]
    assert diagnostics["lambda_1"] == {"mean": pytest.approx(0.5), "mean_second_half": pytest.approx(0.7), "dumps": 4}
    assert "IQN/rare-hard/seed_0" not in result["qp"] and "IQN-balanced/rare-hard/seed_0" not in result["qp"]
    lines = analysis_script.sentences(result)
    assert any(line.startswith("DRIQN-auto greedy worst-condition SR") and "Bonferroni" in line for line in lines)


def test_an_incomplete_study_is_refused_unless_asked(study, capsys):
    for path in (study / "runs" / "DRIQN" / RARE_HARD.name / "seed_4").iterdir():
        path.unlink()
    with pytest.raises(ValueError, match=r"incomplete: .*\{'DRIQN': 1\}"):
        analysis_script.analyze(study, "dro-rare-hard")
    assert analysis_script.main([str(study), "--study", "dro-rare-hard"]) == 2
    assert "finish the runs, or pass --allow-incomplete" in capsys.readouterr().err
    assert not (study / "analysis.json").exists()
    assert analysis_script.main([str(study), "--study", "dro-rare-hard", "--allow-incomplete"]) == 0
    assert (study / "analysis_incomplete.json").is_file() and not (study / "analysis.json").exists()

"""The stability confirmation of issue 33: its pre-registered analysis (sb3_driqn.experiments.analysis.
stability_confirm) on made-up runs, and the registration's commands."""

import csv
import json
import re
from pathlib import Path

import pytest

from sb3_driqn.experiments.analysis import stability_confirm as confirm
from sb3_driqn.experiments.presets import STABILITY_CONFIRM_METHODS

ROOT = Path(__file__).resolve().parents[2]
SEEDS = range(1000, 1005)


def write_run(results: Path, method: str, level: float, seed: int, sr: float, bias: float, periodic: list[float]) -> None:
    setting = f"gaussian+poisson-{level}"
    run_dir = results / "runs" / method / setting / f"seed_{seed}"
    run_dir.mkdir(parents=True)
    with (run_dir / "evaluations.csv").open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["timesteps", "strategy", "SR", "value_bias"])
        for index, value in enumerate(periodic):
            # the value bias climbs by 1 per evaluation and ends at ``bias``
            writer.writerow([10_000 * (index + 1), "greedy", value, bias - (len(periodic) - 1 - index)])
    with (run_dir / "progress.csv").open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["time/total_timesteps", "train/quantile_mean", "train/loss", "train/grad_norm"])
        for steps in range(50_000, 500_001, 50_000):
            writer.writerow([steps, 1.0, 1.0, 1.0])
    record = {
        "method": method,
        "seed": seed,
        "setting": {"conditions": ["gaussian", "poisson"], "level": level},
        "heldout": {"greedy": {"SR": sr, "SR_worst": sr - 0.05}},
        "heldout_values": {"greedy": {"value_bias": bias - 3, "start_value": 30.0, "action_gap": 1.0}},
        "heldout_sonar": {"greedy": {"SR_drop": 0.2}},
        "heldout_sonar_noise": {"greedy": {"SR_drop_worst": 0.25}},
    }
    (run_dir / "unit.json").write_text(json.dumps({"run_id": f"{method}/{setting}/seed_{seed}", "config": {}}))
    (run_dir / "result.json").write_text(json.dumps(record))
    (run_dir / "done").write_text("")


def make_study(tmp_path: Path, *, driqn_srs=(0.9, 0.9, 0.9, 0.9, 0.9), iqn_bias=-10.0, dqn_sr=0.85) -> Path:
    results = tmp_path / "confirm"
    steady, swinging = [0.9] * 50, [0.9] * 40 + [0.7, 1.0] * 5
    for level in (0.6, 0.4):
        for index, seed in enumerate(SEEDS):
            write_run(results, "IQN-soft", level, seed, 0.9 + 0.01 * index, iqn_bias, steady)
            write_run(results, "DRIQN-soft", level, seed, driqn_srs[index], 5.0, swinging)
            write_run(results, "DQN", level, seed, dqn_sr + 0.01 * index, -30.0, [0.9] * 45 + [0.8, 1.0] * 2 + [0.9])
    return results


def test_an_arm_that_meets_every_target_is_confirmed_and_adopted(tmp_path):
    analysis = confirm.analyze(make_study(tmp_path))
    assert analysis["complete"] and analysis["levels"] == [0.6, 0.4]
    iqn = analysis["targets"]["IQN-soft"]
    assert iqn["T1_no_falls"] and iqn["T2_bias_within_20"] and iqn["confirmed"] and iqn["adopted"]
    assert iqn["n_runs"] == 10 and iqn["fall_rate_upper_95"] == pytest.approx(1 - 0.05 ** (1 / 10))
    assert iqn["T3_spread_at_most_1.5x_DQN"] == {"0.6": True, "0.4": True}  # 0 against DQN's 0.063
    # DRIQN-soft swings over its last 10 evaluations (std 0.15) more than 1.5x DQN's (1.5 * 0.063 = 0.095)
    driqn = analysis["targets"]["DRIQN-soft"]
    assert driqn["T3_spread_at_most_1.5x_DQN"] == {"0.6": False, "0.4": False}
    assert not driqn["confirmed"] and driqn["adopted"], "the spread is a target, not part of the adoption rule"
    run = analysis["methods"]["IQN-soft"]["0.6"]["runs"][0]
    assert run["eval_value_bias_last"] == -10.0 and run["eval_value_bias_last_steps"] == 500_000
    assert run["eval_value_bias_last10_mean"] == pytest.approx(-14.5) and run["value_bias"] == -13.0
    assert run["SR_drop_worst_under_noise"] == 0.25
    comparison = analysis["methods"]["IQN-soft"]["0.4"]["vs_reference"]
    assert comparison["welch"]["mean"] == pytest.approx(0.05) and comparison["paired"]["n"] == 5
    markdown = confirm.markdown_tables(analysis)
    assert "| IQN-soft | 0.6 | 5 | 0 | 5 | 0.92 |" in markdown and "| DRIQN-soft | met (0 of 10" in markdown
    assert confirm.sentences(analysis) == [
        "IQN-soft: confirmed (T1-T4), adopted as the stable default by the registered rule.",
        "DRIQN-soft: not confirmed (T1-T4), adopted as the stable default by the registered rule.",
    ]


def test_a_fall_blocks_adoption_a_negative_bias_only_the_target_and_a_clearly_lower_sr_blocks_adoption(tmp_path):
    analysis = confirm.analyze(make_study(tmp_path, driqn_srs=(0.9, 0.9, 0.2, 0.9, 0.9), iqn_bias=-25.0))
    iqn, driqn = analysis["targets"]["IQN-soft"], analysis["targets"]["DRIQN-soft"]
    assert not iqn["T2_bias_within_20"] and iqn["no_bias_above_20"] and iqn["adopted"] and not iqn["confirmed"]
    assert driqn["fallen"] == 2 and not driqn["T1_no_falls"] and not driqn["adopted"]  # one fall per level
    assert driqn["T4_SR_at_least_DQN"] == {"0.6": False, "0.4": False}
    # DQN far ahead: IQN-soft's Welch interval lies below 0 at both levels, so it is not adopted
    lower = confirm.analyze(make_study(tmp_path / "lower", dqn_sr=0.97))["targets"]["IQN-soft"]
    assert lower["SR_interval_below_DQN"] == {"0.6": True, "0.4": True} and not lower["adopted"]


def test_an_incomplete_confirmation_is_refused_unless_asked_and_then_decides_nothing(tmp_path, capsys):
    results = make_study(tmp_path)
    (results / "runs/DQN/gaussian+poisson-0.4/seed_1004/done").unlink()
    with pytest.raises(ValueError, match=r"incomplete \(runs missing: \{'DQN at 0.4': 1\}\)"):
        confirm.analyze(results)
    assert confirm.main([str(results)]) == 2 and "--allow-incomplete" in capsys.readouterr().err
    assert confirm.main([str(results), "--allow-incomplete"]) == 0
    written = json.loads((results / "analysis.json").read_text())
    assert written["complete"] is False and written["targets"] == {}
    assert "INCOMPLETE" in (results / "analysis.md").read_text() and "PARTIAL" in capsys.readouterr().out


def test_the_registration_names_the_commands_and_the_studys_seeds():
    registration = (ROOT / "results/stability-confirm/PREREGISTRATION.md").read_text()
    command = re.search(r"sb3-driqn reproduce --study stability-confirm[^`]*", registration).group(0)
    assert "--first-seed 1000" in command and "--seeds 5" in command and "--heldout-scenarios 100" in command
    assert "sb3_driqn/experiments/analysis/stability_confirm.py" in registration
    arms = re.findall(r"^\| `([A-Za-z-]+)` \|", registration, flags=re.MULTILINE)
    assert tuple(arms) == STABILITY_CONFIRM_METHODS and confirm.ARMS == ("IQN-soft", "DRIQN-soft")


def test_the_figures_draw_each_level_with_the_paper_settings_runs_beside(tmp_path):
    results = make_study(tmp_path)
    paper = tmp_path / "table1"
    for level in (0.6, 0.4):
        write_run(paper, "IQN", level, 0, 0.5, 40.0, [0.5] * 50)
    written = confirm.training_figures(results, tmp_path / "figures", paper_runs={0.6: paper / "runs", 0.4: paper / "runs"})
    assert [path.name for path in written] == ["training_diagnostics_0.6.png", "training_diagnostics_0.4.png"]
    assert all(path.is_file() and path.with_suffix(".pdf").is_file() for path in written)

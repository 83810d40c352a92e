"""The stability screen of issue 33: its pre-registered analysis (sb3_driqn.experiments.analysis.stability_screen) on
made-up runs, the control's evaluation on the screening grid, and the registration's commands."""

import csv
import json
import re
from pathlib import Path

import pytest

from sb3_driqn.experiments.analysis import stability_screen as screen
from sb3_driqn.experiments.presets import STABILITY_SCREEN_METHODS, STABILITY_SCREEN_SUITE

ROOT = Path(__file__).resolve().parents[2]
SETTING = "gaussian+poisson-0.4"


def write_periodic(run_dir: Path, srs: list[float]) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    with (run_dir / "evaluations.csv").open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["timesteps", "strategy", "SR"])
        for index, sr in enumerate(srs):
            writer.writerow([10_000 * (index + 1), "greedy", sr])
            writer.writerow([10_000 * (index + 1), "adaptive", 0.0])  # other strategies are not read
    with (run_dir / "progress.csv").open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["time/total_timesteps", "train/quantile_mean", "train/loss", "train/grad_norm"])
        for steps in range(50_000, 500_001, 50_000):
            writer.writerow([steps, steps / 10_000, 1.0, 2.0 if steps > 450_000 else 100.0])


def record(method: str, seed: int, sr: float, bias: float) -> dict:
    return {
        "method": method,
        "seed": seed,
        "heldout": {"greedy": {"SR": sr, "SR_worst": sr - 0.1}},
        "heldout_values": {"greedy": {"value_bias": bias, "start_value": 10.0, "action_gap": 0.5}},
        "heldout_sonar": {"greedy": {"SR_drop": 0.2}},
    }


def write_arm_run(results: Path, method: str, seed: int, sr: float, bias: float, periodic: list[float]) -> None:
    run_dir = results / "runs" / method / SETTING / f"seed_{seed}"
    write_periodic(run_dir, periodic)
    (run_dir / "unit.json").write_text(json.dumps({"run_id": f"{method}/{SETTING}/seed_{seed}", "config": {}}))
    (run_dir / "result.json").write_text(json.dumps(record(method, seed, sr, bias)))
    (run_dir / "done").write_text("")


def write_control(results: Path, sources: Path, seed: int, sr: float, bias: float) -> None:
    source = sources / "IQN" / SETTING / f"seed_{seed}"
    write_periodic(source, [0.9] * 50)
    target = results / "control/IQN" / SETTING / f"seed_{seed}"
    target.mkdir(parents=True)
    (target / screen.CONTROL_RESULT).write_text(json.dumps({**record("IQN", seed, sr, bias), "source": str(source)}))


def make_screen(tmp_path: Path, *, al_bias: float = 5.0, soft_sr: float = 0.82) -> Path:
    results = tmp_path / "screen"
    for seed, sr in enumerate([0.1, 0.8, 0.85, 0.9, 0.2]):
        write_control(results, tmp_path / "table1", seed, sr, 40.0 if sr < 0.3 else -30.0)
    steady, swinging = [0.8] * 50, [0.8] * 40 + [0.2, 1.0] * 5
    for seed in range(3):
        write_arm_run(results, "IQN-double", seed, 0.85, -20.0, steady)
        write_arm_run(results, "IQN-even", seed, [0.9, 0.1, 0.9][seed], -10.0, swinging)  # one fallen run
        write_arm_run(results, "IQN-AL", seed, 0.95, [al_bias, -3.0, 1.0][seed], steady)
        write_arm_run(results, "IQN-soft", seed, soft_sr, -25.0, steady)
    return results


def test_the_registered_rule_passes_arms_without_falls_or_overestimation_and_chooses_the_best_sr(tmp_path):
    analysis = screen.analyze(make_screen(tmp_path, al_bias=25.0))
    arms = {arm: entry["summary"] for arm, entry in analysis["arms"].items()}
    assert analysis["complete"] and set(arms) == set(STABILITY_SCREEN_METHODS)
    assert arms["IQN-even"]["fallen"] == 1 and not arms["IQN-even"]["passes"]
    assert not arms["IQN-AL"]["passes"], "a run's end value bias above +20 fails the arm, whatever its SR"
    assert arms["IQN-double"]["passes"] and arms["IQN-soft"]["passes"]
    assert analysis["choice"] == {
        "passing": ["IQN-double", "IQN-soft"],
        "chosen": "IQN-double",
        "within_0.05": ["IQN-soft"],
        "closest": None,
    }
    control = analysis["control"]["summary"]
    assert (control["n_runs"], control["fallen"], control["learned"]) == (5, 2, 5)
    assert arms["IQN-double"]["fall_rate_upper_95"] == pytest.approx(1 - 0.05 ** (1 / 3))  # 0 of 3
    # the spread: standard deviation (ddof 0) of the last 10 periodic greedy SRs
    assert arms["IQN-even"]["spread_last_10_mean"] == pytest.approx(0.4) and arms["IQN-double"]["spread_last_10_mean"] == 0.0
    run = analysis["arms"]["IQN-even"]["runs"][0]
    assert run["last_evaluation_steps"] == list(range(410_000, 500_001, 10_000))
    assert run["train_grad_norm"] == pytest.approx(2.0) and run["train_quantile_mean"] == pytest.approx(50.0)  # (450k, 500k]
    comparison = arms["IQN-double"]["SR_vs_control"]
    assert comparison["mean"] == pytest.approx(0.85 - 0.57) and (comparison["n_first"], comparison["n_second"]) == (3, 5)
    markdown = screen.markdown_tables(analysis)
    assert "| IQN (control) | 5 | 2 |" in markdown and "| IQN-AL | 3 | 0 |" in markdown


def test_a_screen_without_a_passing_arm_names_the_closest(tmp_path):
    results = make_screen(tmp_path, al_bias=25.0, soft_sr=0.2)
    assert screen.analyze(results)["choice"]["chosen"] == "IQN-double", "the only arm left passing"
    (results / "runs/IQN-double" / SETTING / "seed_0/result.json").write_text(json.dumps(record("IQN-double", 0, 0.85, 30.0)))
    analysis = screen.analyze(results)
    assert analysis["choice"]["passing"] == [] and analysis["choice"]["chosen"] is None
    # fewest fallen first (double and AL have none), then the lowest maximum bias (AL 25 < double 30)
    assert analysis["choice"]["closest"] == "IQN-AL"
    assert "No arm passed the screen; the closest by the registered rule: IQN-AL." in screen.sentences(analysis)


def test_an_incomplete_screen_is_refused_unless_asked_and_then_marked(tmp_path, capsys):
    results = make_screen(tmp_path)
    (results / "runs/IQN-soft" / SETTING / "seed_2/done").unlink()
    with pytest.raises(ValueError, match=r"incomplete \(runs missing: \{'IQN-soft': 1\}\)"):
        screen.analyze(results)
    assert screen.main([str(results), "--no-evaluate"]) == 2
    assert "--allow-incomplete" in capsys.readouterr().err
    assert screen.main([str(results), "--no-evaluate", "--allow-incomplete"]) == 0
    written = json.loads((results / "analysis.json").read_text())
    assert written["complete"] is False and written["missing"] == {"IQN-soft": 1}
    assert "INCOMPLETE" in (results / "analysis.md").read_text() and "PARTIAL" in capsys.readouterr().out
    with pytest.raises(ValueError, match="no control evaluation"):
        screen.analyze(results, control_dir=tmp_path / "nowhere", allow_incomplete=True)


def test_the_control_is_evaluated_on_the_screening_grid_with_the_sweeps_function(tmp_path, monkeypatch):
    import sb3_driqn.experiments.models as models
    import sb3_driqn.experiments.protocol as protocol

    calls = []

    def fake_final_and_heldout(
        policy, strategies, env_factory, output_dir, n_eval, eval_seed, n_heldout, heldout_seed, n_envs, **kwargs
    ):
        calls.append((policy, strategies, n_eval, eval_seed, n_heldout, heldout_seed, kwargs["sonar_env_factory"] is not None))
        return record("IQN", 0, 0.5, 1.0)

    monkeypatch.setattr(protocol, "final_and_heldout", fake_final_and_heldout)
    monkeypatch.setattr(models, "load_model", lambda path, algo=None: f"model:{Path(path).parent.name}:{algo}")
    runs = tmp_path / "table1"
    for seed in (0, 1):
        (runs / "IQN" / SETTING / f"seed_{seed}").mkdir(parents=True)
        (runs / "IQN" / SETTING / f"seed_{seed}/model.zip").write_bytes(b"")
    evaluated = screen.evaluate_control(runs, tmp_path / "screen", seeds=(0, 1))
    assert [path.name for path in evaluated] == ["seed_0", "seed_1"]
    assert calls[0] == ("model:seed_0:iqn", ["greedy"], 15, 20_240_601, *STABILITY_SCREEN_SUITE, True)
    saved = json.loads((evaluated[0] / screen.CONTROL_RESULT).read_text())
    assert saved["seed"] == 0 and saved["source"] == str(runs / "IQN" / SETTING / "seed_0")
    assert screen.evaluate_control(runs, tmp_path / "screen", seeds=(0, 1)) == [], "done ones are skipped"
    with pytest.raises(FileNotFoundError, match="has no model.zip"):
        screen.evaluate_control(runs, tmp_path / "screen", seeds=(2,))


def test_the_registration_names_the_study_arms_grid_and_commands_that_exist():
    text = (ROOT / "results/stability-screen/PREREGISTRATION.md").read_text()
    for arm in STABILITY_SCREEN_METHODS:
        assert f"`{arm}`" in text
    assert f"{STABILITY_SCREEN_SUITE[1]:,}" in text and "--study stability-screen" in text
    assert "python -m sb3_driqn.experiments.analysis.stability_screen results/stability-screen" in text
    assert re.search(r"fallen\*\*: final SR < 0\.3", text, re.IGNORECASE) and screen.FALLEN_SR == 0.3
    assert "exceeds +20" in text and screen.BIAS_LIMIT == 20.0 and "within 0.05" in text and screen.CLOSE_SR == 0.05
    assert all(
        (ROOT / screen.CONTROL_RUNS / "IQN" / SETTING / f"seed_{seed}/model.zip").is_file() for seed in screen.CONTROL_SEEDS
    )

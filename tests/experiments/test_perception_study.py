"""The perception study of issue 34: its pre-registered analysis (sb3_driqn.experiments.analysis.perception_study) on
made-up runs, and the registration's commands."""

import json
import re
from pathlib import Path

import pytest

from sb3_driqn.experiments.analysis import perception_study as perception

ROOT = Path(__file__).resolve().parents[2]
SEEDS = range(1000, 1005)
SETTINGS = {"gp0.6": "gaussian+poisson-0.6", "four0.5": "gaussian+poisson+salt_and_pepper+occlusion-0.5"}


def write_run(results: Path, folder: str, method: str, seed: int, worst: float, drop: float) -> None:
    run_dir = results / folder / "runs" / method / SETTINGS[folder] / f"seed_{seed}"
    run_dir.mkdir(parents=True)
    record = {
        "method": method,
        "seed": seed,
        "heldout": {"greedy": {"SR": worst + 0.02, "SR_worst": worst}},
        "heldout_sonar_noise": {"greedy": {"SR_drop_worst": drop, "SR_drop_by_condition": {"gaussian": drop}}},
        "heldout_sonar": {"greedy": {"SR_drop": drop / 2}},
    }
    (run_dir / "unit.json").write_text(json.dumps({"run_id": f"{method}/{SETTINGS[folder]}/seed_{seed}", "config": {}}))
    (run_dir / "result.json").write_text(json.dumps(record))
    (run_dir / "done").write_text("")


def make_study(tmp_path: Path, *, four_b=(0.70, 0.72, 0.74, 0.76, 0.78), goal_drop=0.25, arms=None) -> Path:
    results = tmp_path / "perception"
    one, four, dqn = arms or perception.VARIANTS["stable"]
    for index, seed in enumerate(SEEDS):
        write_run(results, "gp0.6", one, seed, 0.60 + 0.02 * index, 0.02)
        write_run(results, "gp0.6", four, seed, 0.86 + 0.02 * index, goal_drop)
        write_run(results, "gp0.6", dqn, seed, 0.80, 0.15)
        write_run(results, "four0.5", one, seed, 0.70 + 0.02 * index, 0.01)
        write_run(results, "four0.5", four, seed, four_b[index], 0.20)
        write_run(results, "four0.5", dqn, seed, 0.75, 0.10)
    return results


def test_history_wins_when_a_is_above_zero_and_b_is_not_below_and_the_goal_needs_every_seed(tmp_path):
    analysis = perception.analyze(make_study(tmp_path))
    assert analysis["complete"] and analysis["variant"] == "stable"
    primary = analysis["settings"]["A"]["primary"]["welch"]
    assert primary["mean"] == pytest.approx(0.26) and primary["low"] > 0
    assert analysis["settings"]["B"]["primary"]["welch"]["mean"] == pytest.approx(0.0)
    assert analysis["settings"]["A"]["primary"]["paired"]["n"] == 5
    decision = analysis["decision"]
    assert decision["history_wins"] and decision["goal_met"] and all(decision["goal_seeds"].values())
    summary = analysis["settings"]["A"]["arms"]["IQN-soft-k4"]["summary"]
    assert summary["SR_worst_min"] == pytest.approx(0.86) and summary["SR_drop_worst_mean"] == pytest.approx(0.25)
    markdown = perception.markdown_tables(analysis)
    assert "(stable settings)" in markdown and "History wins (A above 0, B not below 0): yes" in markdown
    # a sonar reliance under 0.2 misses the goal on every seed, whatever the SR
    missed = perception.analyze(make_study(tmp_path / "low", goal_drop=0.1))["decision"]
    assert missed["history_wins"] and not missed["goal_met"] and not any(missed["goal_seeds"].values())


def test_history_does_not_win_when_b_is_clearly_worse(tmp_path):
    analysis = perception.analyze(make_study(tmp_path, four_b=(0.40, 0.42, 0.44, 0.46, 0.48)))
    assert analysis["decision"]["B_interval_below_0"] and not analysis["decision"]["history_wins"]


def test_holm_adjusts_the_two_primaries_step_down():
    assert perception.holm({"A": 0.01, "B": 0.04}) == {"A": 0.02, "B": 0.04}
    assert perception.holm({"A": 0.03, "B": 0.02}) == {"A": 0.04, "B": 0.04}
    adjusted = perception.holm({"A": float("nan"), "B": 0.02})
    assert adjusted["B"] == 0.02 and adjusted["A"] != adjusted["A"]


def test_the_paper_variant_is_read_too_and_a_mix_or_a_gap_is_refused(tmp_path, capsys):
    paper = perception.analyze(make_study(tmp_path / "paper", arms=perception.VARIANTS["paper"]))
    assert paper["variant"] == "paper" and paper["arms"] == ["IQN", "IQN-k4", "DQN-k4"]
    mixed = make_study(tmp_path / "mixed")
    write_run(mixed, "gp0.6", "IQN-k4", 1000, 0.5, 0.1)
    with pytest.raises(ValueError, match="not one variant's arms"):
        perception.analyze(mixed)
    results = make_study(tmp_path / "gap")
    (results / "four0.5/runs/DQN-k4" / SETTINGS["four0.5"] / "seed_1004/done").unlink()
    with pytest.raises(ValueError, match=r"incomplete \(runs missing: \{'DQN-k4 in four0.5': 1\}\)"):
        perception.analyze(results)
    assert perception.main([str(results)]) == 2 and "--allow-incomplete" in capsys.readouterr().err
    assert perception.main([str(results), "--allow-incomplete"]) == 0
    written = json.loads((results / "analysis.json").read_text())
    assert written["complete"] is False and written["decision"] == {}
    assert "PARTIAL" in capsys.readouterr().out


def test_the_registration_names_the_analysis_the_seeds_and_both_variants_studies():
    registration = (ROOT / "results/perception-study/PREREGISTRATION.md").read_text()
    assert "sb3_driqn/experiments/analysis/perception_study.py" in registration
    commands = re.findall(r"sb3-driqn reproduce --study (perception-stable-\S+)[^`]*?--first-seed 1000", registration)
    assert commands == ["perception-stable-gp0.6", "perception-stable-four0.5"]
    for folder in perception.SETTINGS.values():
        assert f"--output results/perception-study/{folder}" in registration


def test_the_trajectory_figure_draws_both_iqn_arms_of_one_seed_on_the_periodic_suite(tmp_path, capsys):
    """The docs page's figure (fixed before any run: seed 1000, scenario 3 of the periodic suite): the one-frame and
    the 4-frame final models, each with its own history, one panel per condition; a missing arm is refused."""
    import usv_nav  # noqa: F401

    from sb3_driqn.experiments.models import build_model_from_arguments, make_env_factory
    from sb3_driqn.experiments.presets import NoiseSetting
    from sb3_driqn.hyperparams import load_hyperparams, model_arguments

    env_id, level = "usv_nav/MarineNavNoisy-v0", 0.6
    results = tmp_path / "perception"
    setting = NoiseSetting(("gaussian", "poisson"), level)
    one, four, _ = perception.VARIANTS["stable"]
    for method, frames in ((one, 1), (four, 4)):
        run_dir = results / "gp0.6" / "runs" / method / SETTINGS["gp0.6"] / f"seed_{perception.FIGURE_SEED}"
        run_dir.mkdir(parents=True)
        arguments = model_arguments({**load_hyperparams("iqn", env_id), "frame_stack": frames})
        env = make_env_factory(env_id, {"noise": ["gaussian", "poisson"], "level": level}, frames)()
        model, _ = build_model_from_arguments("iqn", env, arguments, env_id, seed=0)
        model.save(run_dir / "model.zip")
        record = {"method": method, "seed": perception.FIGURE_SEED, "setting": setting.to_json()}
        (run_dir / "unit.json").write_text(json.dumps({"run_id": f"{method}/{SETTINGS['gp0.6']}/seed_1000", "config": {}}))
        (run_dir / "result.json").write_text(json.dumps(record))
        (run_dir / "run_config.json").write_text(json.dumps({"n_eval_scenarios": 15, "eval_suite_seed": 20240601}))
        (run_dir / "done").write_text("")
    written = perception.trajectory_figure(results, tmp_path / "figures" / "trajectories")
    assert sorted(path.name for path in written) == ["trajectories.pdf", "trajectories.png"]
    with pytest.raises(ValueError, match="outside the 15-scenario periodic suite"):
        perception.trajectory_figure(results, tmp_path / "x", scenario_index=15)
    with pytest.raises(ValueError, match=r"no finished IQN-soft run of seed 1001 .* needs both IQN arms"):
        perception.trajectory_figure(results, tmp_path / "x", seed=1001)
    assert not (tmp_path / "x.png").exists()

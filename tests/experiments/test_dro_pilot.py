"""The DRO setting pilot of issue 35 item 1: its candidate settings and study, its analysis
(sb3_driqn.experiments.analysis.dro_pilot) on made-up runs, and the plan's commands."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from sb3_driqn.cli import main as cli_main
from sb3_driqn.experiments.analysis import dro_pilot as pilot
from sb3_driqn.experiments.presets import (
    DRO_PILOT_METHODS,
    DRO_PILOT_SETTINGS,
    DRO_PILOT_SUITE,
    METHODS,
    STABILITY_SCREEN_SUITE,
    STUDIES,
    build_units,
    get_preset,
)
from sb3_driqn.experiments.reproduce import render_tables, setting_columns
from sb3_driqn.experiments.sweep import RunFileWarning
from sb3_driqn.navigation.suites import DEFAULT_EVAL_SUITE_SEED, DEFAULT_HELDOUT_SUITE_SEED, DRO_PILOT_SUITE_SEED

ROOT = Path(__file__).resolve().parents[2]
LEARNER = "IQN-soft-k4"
TAGS = ("gauss0.6+dead0.4", "gauss0.6+burst0.5", "gauss0.6+pocc0.2", "gauss0.6+rare-dead0.6")


# -- the candidates, the study, the grid ---------------------------------------------------------------------------


def test_the_candidates_are_the_plans_four_two_group_settings():
    assert [setting.name for setting in DRO_PILOT_SETTINGS] == list(TAGS)
    assert list(pilot.CANDIDATES) == ["C1", "C2", "C3", "C4"]
    c1, c2, c3, c4 = DRO_PILOT_SETTINGS
    assert (c1.conditions, c1.levels, c1.weights) == (("gaussian", "dead_sector"), (0.6, 0.4), None)
    assert (c2.conditions, c2.levels, c2.weights) == (("gaussian", "salt_and_pepper_burst"), (0.6, 0.5), None)
    assert (c3.conditions, c3.levels, c3.weights) == (("gaussian", "persistent_occlusion"), (0.6, 0.2), None)
    assert (c4.conditions, c4.levels, c4.weights) == (("gaussian", "dead_sector"), (0.6, 0.6), (0.85, 0.15))
    assert c4.env_kwargs == {"noise": ["gaussian", "dead_sector"], "level": 0.6, "weights": [0.85, 0.15]}


@pytest.mark.parametrize("frame_stack", [1, 4])
@pytest.mark.parametrize("setting", DRO_PILOT_SETTINGS, ids=TAGS)
def test_each_candidate_builds_on_the_sweeps_path_and_labels_its_two_groups(setting, frame_stack):
    """The environment a sweep's run gets (NoiseSetting.env_id / env_kwargs through gymnasium.make, the learner's
    history around it): two groups, told apart by info["noise_group"] at every step, drawn with the setting's
    weights, and forced by the grid's reset option."""
    from sb3_driqn.experiments.models import make_env_factory

    env = make_env_factory(setting.env_id, setting.env_kwargs, frame_stack)()
    mixture = env
    while not hasattr(mixture, "condition_names"):
        mixture = mixture.env
    assert mixture.condition_names == setting.conditions and mixture.levels == setting.levels
    weights = np.asarray(setting.weights or (1, 1), dtype=float)
    assert mixture.weights == pytest.approx(weights / weights.sum())
    assert env.observation_space.shape == (26 * frame_stack,)
    drawn = []
    for seed in range(60):
        _, info = env.reset(seed=seed)
        group = info["noise_group"]
        assert info["noise_condition"] == setting.conditions[group]
        for _ in range(3):
            *_, step_info = env.step(env.action_space.sample())
            assert step_info["noise_group"] == group
        drawn.append(group)
    assert set(drawn) == {0, 1}
    for group, condition in enumerate(setting.conditions):
        _, info = env.reset(seed=7, options={"noise_group": group})
        assert (info["noise_group"], info["noise_condition"]) == (group, condition)
    env.close()


def test_the_second_groups_are_the_plans_persistent_conditions():
    """The level meanings the plan states: a dark sector of round(level * 11) beams, the same beams for the whole
    episode; bursts of mean length 8 in half of the steps; occlusions that last 10 steps."""
    from sb3_driqn.experiments.models import make_env_factory

    second = {}
    for setting in DRO_PILOT_SETTINGS:
        env = make_env_factory(setting.env_id, setting.env_kwargs)()
        mixture = env
        while not hasattr(mixture, "conditions"):
            mixture = mixture.env
        second[setting.name] = condition = mixture.conditions[1]
        if setting.name == TAGS[0]:
            observation, _ = env.reset(seed=3, options={"noise_group": 1})
            env.action_space.seed(3)
            dark = []
            for _ in range(6):
                dark.append({int(beam) for beam in np.flatnonzero((observation[condition.sonar_indices] == 0).all(axis=1))})
                observation, *_ = env.step(env.action_space.sample())
            assert len(set.intersection(*dark)) >= 4, "the same 4 beams read no reflection at every step"
        env.close()
    dead, burst, occlusion, rare = (second[tag] for tag in TAGS)
    assert (dead.num_beams, dead.sector_size, rare.sector_size) == (11, 4, 7)
    assert (burst.level, burst.burst_length) == (0.5, 8.0)
    assert (occlusion.level, occlusion.duration) == (0.2, 10) and occlusion.occluded_share == pytest.approx(2 / 2.8)


def test_the_pilot_grid_has_a_seed_of_its_own():
    assert DRO_PILOT_SUITE == (100, DRO_PILOT_SUITE_SEED) == (100, 61_803_398)
    others = {DEFAULT_EVAL_SUITE_SEED, DEFAULT_HELDOUT_SUITE_SEED, STABILITY_SCREEN_SUITE[1], 27_182_818}
    assert DRO_PILOT_SUITE_SEED not in others  # 27,182,818: benchmarks/bench_dro_setting_pilot.py's suite
    assert not [
        path for path in (ROOT / "sb3_driqn").rglob("*.py") if "61_803_398" in path.read_text() and path.name != "suites.py"
    ], "the value is written once, in sb3_driqn/navigation/suites.py"


def test_the_pilot_command_gives_8_units_on_the_pilot_grid():
    """`reproduce --study dro-pilot --preset paper --methods IQN-soft-k4 --seeds 2 --first-seed 2000 --timesteps
    300000`: one run per candidate and seed, the learner's settings, the pilot grid, never the held-out suite."""
    preset = get_preset("paper").with_overrides(n_seeds=2, first_seed=2000, total_timesteps=300_000)
    units = build_units(["dro-pilot"], preset, methods=[LEARNER])
    assert [unit.run_id for unit in units] == [f"{LEARNER}/{tag}/seed_{seed}" for tag in TAGS for seed in (2000, 2001)]
    for unit, (setting, seed) in zip(units, [(s, seed) for s in DRO_PILOT_SETTINGS for seed in (2000, 2001)]):
        config = unit.config
        assert config["setting"] == setting.to_json() and config["seed"] == seed
        assert (config["n_heldout_scenarios"], config["heldout_suite_seed"]) == DRO_PILOT_SUITE
        assert (config["total_timesteps"], config["eval_freq"], config["frame_stack"]) == (300_000, 10_000, 4)
        assert config["algo"] == "iqn" and config["algo_kwargs"] == {"tau": 0.005, "target_update_interval": 4}
        assert config["hyperparam_overrides"] == {} and config["eval_suite_seed"] == DEFAULT_EVAL_SUITE_SEED
    assert STUDIES["dro-pilot"].methods == DRO_PILOT_METHODS == ("IQN-soft-k4", "IQN-k4", "IQN-soft", "IQN")
    for learner in DRO_PILOT_METHODS:
        chosen = build_units(["dro-pilot"], preset, methods=[learner])
        assert len(chosen) == 8 and {unit.config["method"] for unit in chosen} == {learner}
        assert {unit.config.get("frame_stack", 1) for unit in chosen} == {METHODS[learner].frame_stack}
    # a preset's held-out suite never replaces the pilot's grid: another seed is refused, the default one left unused
    with pytest.raises(ValueError, match="its own grid .*drop the held-out suite arguments"):
        build_units(["dro-pilot"], preset.with_overrides(n_heldout_scenarios=100, heldout_suite_seed=5))
    default = build_units(["dro-pilot"], preset.with_overrides(n_heldout_scenarios=100), methods=[LEARNER])
    assert {(unit.config["n_heldout_scenarios"], unit.config["heldout_suite_seed"]) for unit in default} == {DRO_PILOT_SUITE}


def test_the_cli_lists_the_study_and_its_units_and_refuses_a_heldout_suite(tmp_path, capsys):
    with pytest.raises(SystemExit):
        cli_main(["reproduce", "--help"])
    assert "dro-pilot" in capsys.readouterr().out
    arguments = ["reproduce", "--study", "dro-pilot", "--preset", "paper", "--methods", LEARNER, "--seeds", "2"]
    arguments += ["--first-seed", "2000", "--timesteps", "300000", "--output", str(tmp_path / "pilot"), "--dry-run"]
    assert cli_main(arguments) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 9 and lines[-1].startswith("8 runs under") and "8 new" in lines[-1]
    assert {line.split()[1] for line in lines[:-1]} == {f"{LEARNER}/{tag}/seed_{s}" for tag in TAGS for s in (2000, 2001)}
    assert cli_main([*arguments, "--heldout-seed", "90210357"]) == 2
    assert "study dro-pilot evaluates its final models on its own grid (100 scenarios from seed 61803398)" in (
        capsys.readouterr().err
    )


def test_the_sweeps_tables_render_for_the_four_settings(tmp_path):
    """A study of settings with a level per condition: one sub-column per setting, named by its tag (Table 1's
    settings keep their levels)."""
    runs = tmp_path / "runs"
    for setting in DRO_PILOT_SETTINGS:
        write_run(tmp_path, setting, 2000, (0.8, 0.6))
    text = render_tables(["dro-pilot"], runs, source="heldout")["dro-pilot"]["text"]
    assert all(f"({tag})" in text for tag in TAGS)
    assert setting_columns(STUDIES["stability-confirm"].settings) == ["0.6", "0.4"]
    assert setting_columns(DRO_PILOT_SETTINGS) == list(TAGS) and setting_columns(DRO_PILOT_SETTINGS[:1]) == [None]


# -- the analysis on made-up runs ------------------------------------------------------------------------------------


def write_run(results, setting, seed, srs, *, learner=LEARNER, grid=DRO_PILOT_SUITE, record=None):
    """A finished run of ``learner`` on ``setting`` whose final model scored ``srs`` (one SR per group) on ``grid``."""
    run_id = f"{learner}/{setting.name}/seed_{seed}"
    run_dir = results / "runs" / run_id
    run_dir.mkdir(parents=True)
    by_condition = dict(zip(setting.conditions, srs))
    summary = {"SR": float(np.mean(srs)), "CR": 0.0, "TR": 0.0, "FCR": 1.0, "AT": 30.0, "AE": 40.0}
    heldout = {**summary, "SR_by_condition": by_condition, "SR_worst": min(srs)}
    if record is None:
        record = {"method": learner, "setting": setting.to_json(), "seed": seed, "final": {"greedy": summary}}
        record["heldout"] = {"greedy": heldout}
    config = {"method": learner, "seed": seed, "n_heldout_scenarios": grid[0], "heldout_suite_seed": grid[1]}
    (run_dir / "unit.json").write_text(json.dumps({"run_id": run_id, "config": config}))
    (run_dir / "result.json").write_text(json.dumps(record))
    (run_dir / "done").write_text("")
    return run_dir


#: Per candidate, (SR of the gaussian group, SR of the other group) for seeds 2000 and 2001.
PASSING = {
    "C1": [(0.85, 0.60), (0.80, 0.65)],  # gap 0.25, 0.15: passes, mean 0.20
    "C2": [(0.90, 0.50), (0.85, 0.55)],  # gap 0.40, 0.30: passes, mean 0.35, the largest
    "C3": [(0.80, 0.75), (0.82, 0.70)],  # mean gap 0.085: fails
    "C4": [(0.95, 0.10), (0.90, 0.15)],  # mean gap 0.80, but the harder group at 0.125: hopeless, fails
}


def make_pilot(tmp_path, srs=PASSING, learner=LEARNER):
    results = tmp_path / "pilot"
    for key, pairs in srs.items():
        for seed, pair in zip(pilot.SEEDS, pairs):
            write_run(results, pilot.CANDIDATES[key], seed, pair, learner=learner)
    return results


def test_the_rule_passes_a_lasting_gap_and_chooses_the_largest(tmp_path, capsys):
    results = make_pilot(tmp_path)
    analysis = pilot.analyze(results)
    assert analysis["complete"] and analysis["learner"] == LEARNER and analysis["skipped"] == {}
    summaries = {key: entry["summary"] for key, entry in analysis["candidates"].items()}
    assert {key: summary["passes"] for key, summary in summaries.items()} == {"C1": True, "C2": True, "C3": False, "C4": False}
    c2 = summaries["C2"]
    assert (c2["harder_group"], c2["easier_group"]) == ("salt_and_pepper_burst", "gaussian")
    assert c2["mean_gap"] == pytest.approx(0.35) and c2["run_gaps"] == pytest.approx([0.40, 0.30])
    assert c2["harder_SR_mean"] == pytest.approx(0.525) and c2["SR_mean_by_group"]["gaussian"] == pytest.approx(0.875)
    assert summaries["C1"]["run_gaps"] == pytest.approx([0.25, 0.15]), "0.80 - 0.65 is 0.15 up to the tolerance"
    assert not summaries["C3"]["checks"]["mean gap >= 0.15"] and summaries["C3"]["checks"]["harder group's mean SR >= 0.20"]
    assert summaries["C4"]["checks"]["mean gap >= 0.15"] and not summaries["C4"]["checks"]["harder group's mean SR >= 0.20"]
    assert analysis["choice"] == {"passing": ["C1", "C2"], "chosen": "C2", "finding": None}
    assert pilot.main([str(results)]) == 0
    printed = capsys.readouterr().out
    assert "chosen by the rule: C2 gauss0.6+burst0.5" in printed
    written = json.loads((results / "analysis.json").read_text())
    assert written["choice"]["chosen"] == "C2" and written["candidates"]["C2"]["runs"][1]["seed"] == 2001
    markdown = (results / "analysis.md").read_text()
    assert "| C2 | gauss0.6+burst0.5: gaussian 0.6 + salt_and_pepper_burst 0.5 | 2 |" in markdown
    assert "| C2 | 2001 | gaussian 0.85, salt_and_pepper_burst 0.55 | 0.70 | salt_and_pepper_burst | 0.30 |" in markdown


def test_no_passing_candidate_is_the_finding_in_one_line_with_the_numbers(tmp_path, capsys):
    flat = {
        "C1": [(0.80, 0.70), (0.78, 0.72)],
        "C2": [(0.90, 0.80), (0.85, 0.80)],
        "C3": [(0.70, 0.72), (0.75, 0.70)],
        "C4": [(0.40, 0.10), (0.35, 0.15)],  # a gap, but the harder group hopeless
    }
    results = make_pilot(tmp_path, flat)
    choice = pilot.analyze(results)["choice"]
    assert choice["passing"] == [] and choice["chosen"] is None
    finding = choice["finding"]
    assert finding.startswith("no candidate keeps a gap of 0.15: C1 gauss0.6+dead0.4 mean gap 0.08 (runs 0.10, 0.06)")
    assert "C4 gauss0.6+rare-dead0.6 mean gap 0.25 (runs 0.30, 0.20), harder dead_sector at 0.12" in finding
    assert "fails harder group's mean SR >= 0.20" in finding and "\n" not in finding
    assert pilot.main([str(results)]) == 0
    assert capsys.readouterr().out.splitlines()[0] == finding
    assert finding in (results / "analysis.md").read_text()


def test_a_tie_goes_to_the_earlier_candidate(tmp_path):
    tied = {
        "C1": [(0.70, 0.55), (0.80, 0.55)],  # gaps 0.15 and 0.25 in floats (0.1499...): mean 0.20
        "C2": [(0.80, 0.80), (0.80, 0.80)],
        "C3": [(0.90, 0.70), (0.85, 0.65)],  # gaps 0.20, 0.20: mean 0.20, the same
        "C4": [(0.90, 0.80), (0.90, 0.80)],
    }
    analysis = pilot.analyze(make_pilot(tmp_path, tied))
    assert analysis["candidates"]["C1"]["summary"]["passes"], "0.70 - 0.55 counts as 0.15"
    assert analysis["choice"]["passing"] == ["C1", "C3"] and analysis["choice"]["chosen"] == "C1"


def test_a_run_whose_harder_group_differs_fails_its_candidate(tmp_path):
    mixed = dict(PASSING)
    mixed["C2"] = [(0.95, 0.40), (0.50, 0.55)]  # the mean says burst is harder (gap 0.25), but not in seed 2001
    analysis = pilot.analyze(make_pilot(tmp_path, mixed))
    c2 = analysis["candidates"]["C2"]
    assert c2["summary"]["harder_group"] == "salt_and_pepper_burst" and c2["summary"]["mean_gap"] == pytest.approx(0.25)
    assert c2["runs"][1]["harder_group_of_run"] == "gaussian" and c2["runs"][1]["gap"] == pytest.approx(-0.05)
    checks = c2["summary"]["checks"]
    assert not checks["every run's gap >= 0.10"] and not checks["the same group harder in every run"]
    assert checks["mean gap >= 0.15"] and not c2["summary"]["passes"]
    assert analysis["choice"]["chosen"] == "C1"


def test_an_incomplete_pilot_is_refused_unless_asked_and_then_chooses_nothing(tmp_path, capsys):
    results = make_pilot(tmp_path)
    (results / "runs" / LEARNER / TAGS[2] / "seed_2001" / "done").unlink()
    with pytest.raises(ValueError, match=re.escape("missing for C3 gauss0.6+pocc0.2: seeds [2001]")):
        pilot.analyze(results)
    assert pilot.main([str(results)]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "the pilot is incomplete" in error and "--allow-incomplete" in error
    assert pilot.main([str(results), "--allow-incomplete"]) == 0
    assert capsys.readouterr().out.startswith("PARTIAL analysis")
    written = json.loads((results / "analysis.json").read_text())
    assert written["complete"] is False and written["missing"] == {"C3 gauss0.6+pocc0.2": [2001]}
    assert written["choice"]["chosen"] is None and written["candidates"]["C3"]["summary"]["n_runs"] == 1
    assert "INCOMPLETE" in (results / "analysis.md").read_text()
    with pytest.raises(ValueError, match="no finished runs of the pilot's learners"):
        pilot.analyze(tmp_path / "empty")


def test_damaged_runs_and_runs_off_the_grid_are_named_not_dropped(tmp_path):
    results = make_pilot(tmp_path)
    broken = results / "runs" / LEARNER / TAGS[0] / "seed_2000"
    (broken / "result.json").write_text("{not json")
    c2 = pilot.CANDIDATES["C2"]
    without_grid = results / "runs" / LEARNER / c2.name / "seed_2001"
    record = {"method": LEARNER, "setting": c2.to_json(), "seed": 2001, "heldout": {"greedy": {"SR": 0.5}}}
    (without_grid / "result.json").write_text(json.dumps(record))
    c4 = pilot.CANDIDATES["C4"]
    heldout = results / "runs" / LEARNER / c4.name / "seed_2000"
    unit = json.loads((heldout / "unit.json").read_text())
    unit["config"]["heldout_suite_seed"] = DEFAULT_HELDOUT_SUITE_SEED
    (heldout / "unit.json").write_text(json.dumps(unit))
    with pytest.warns(RunFileWarning), pytest.raises(ValueError) as refused:
        pilot.analyze(results)
    message = str(refused.value)
    assert "C1 gauss0.6+dead0.4: seeds [2000]" in message and "C4 gauss0.6+rare-dead0.6: seeds [2000]" in message
    assert f"{broken}/result.json: is not valid JSON" in message and "has no grid evaluation" in message
    with pytest.warns(RunFileWarning):
        analysis = pilot.analyze(results, allow_incomplete=True)
    assert set(analysis["skipped"]) == {str(broken), str(without_grid), str(heldout)}
    assert "not on the pilot's grid (100 scenarios from seed 61803398)" in analysis["skipped"][str(heldout)]
    assert "seed 90210357" in analysis["skipped"][str(heldout)]
    lines = pilot.sentences(analysis)
    assert sum(line.startswith("Skipped (damaged, or not on the pilot's grid): /") for line in lines) == 3
    assert f"{heldout}/unit.json: evaluated its final model on 100 scenarios from seed 90210357" in " ".join(lines)


def test_one_learner_is_analysed_and_the_others_runs_are_named(tmp_path):
    results = make_pilot(tmp_path)
    write_run(results, pilot.CANDIDATES["C1"], 2000, (0.9, 0.1), learner="IQN")
    write_run(results, pilot.CANDIDATES["C1"], 2002, (0.9, 0.1))
    with pytest.raises(ValueError, match=r"several learners \['IQN', 'IQN-soft-k4'\]; .*--learner"):
        pilot.analyze(results)
    analysis = pilot.analyze(results, learner=LEARNER)
    assert analysis["choice"]["chosen"] == "C2"
    assert analysis["ignored"] == {
        f"IQN/{TAGS[0]}/seed_2000": f"a run of IQN, not of the learner analysed ({LEARNER})",
        f"{LEARNER}/{TAGS[0]}/seed_2002": "seed 2002 is not one of the pilot's [2000, 2001]",
    }
    partial = pilot.analyze(results, learner="IQN", allow_incomplete=True)
    assert partial["candidates"]["C1"]["summary"]["n_runs"] == 1 and len(partial["missing"]) == 4


# -- the plan --------------------------------------------------------------------------------------------------------


def test_the_plan_names_the_candidates_rule_seeds_grid_and_commands():
    text = " ".join((ROOT / "results/dro-study-3/PILOT.md").read_text().split())  # lines joined
    assert "2026-12-22" in text and "before any pilot run" in text
    for tag in TAGS:
        assert f"`{tag}`" in text
    for learner in DRO_PILOT_METHODS:
        assert f"`{learner}`" in text
    assert f"{DRO_PILOT_SUITE_SEED:,}" in text and "90,210,357" in text
    command = (
        "sb3-driqn reproduce --study dro-pilot --preset paper --methods $LEARNER --seeds 2 --first-seed 2000 "
        "--timesteps 300000"
    )
    assert command in text and "--output results/dro-study-3/pilot" in text
    assert "python -m sb3_driqn.experiments.analysis.dro_pilot results/dro-study-3/pilot" in text
    assert (pilot.MIN_MEAN_GAP, pilot.MIN_RUN_GAP, pilot.MIN_HARDER_SR, pilot.SEEDS) == (0.15, 0.10, 0.2, (2000, 2001))
    assert "at least 0.15" in text and "at least 0.10" in text and "at least 0.2" in text
    assert "no candidate keeps a gap of 0.15" in text
    used = {path.name for path in (ROOT / "results").rglob("seed_*") if path.is_dir()}
    assert not used & {"seed_2000", "seed_2001"}, "no earlier run used the pilot's seeds"

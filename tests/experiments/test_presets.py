"""Presets: the grid of the paper's tables and the two protocols."""

import json

import pytest

from sb3_driqn.experiments.presets import (
    DRO_STUDY_METHODS,
    FOUR_CONDITIONS,
    METHODS,
    PERCEPTION_STABLE_STUDY_METHODS,
    RARE_HARD,
    RARE_HARD_ENV_ID,
    RARE_HARD_STUDY_METHODS,
    STABILITY_CONFIRM_METHODS,
    STABILITY_SCREEN_METHODS,
    STUDIES,
    NoiseSetting,
    build_units,
    frame_stack_variant,
    get_method,
    get_preset,
    get_table,
)
from sb3_driqn.navigation.suites import DEFAULT_EVAL_SUITE_SEED, DEFAULT_HELDOUT_SUITE_SEED, STABILITY_SCREEN_SUITE_SEED


def test_paper_preset_is_the_protocol_of_method_section_6(shared_reference):
    paper = get_preset("paper")
    setting = json.loads((shared_reference / "paper_results.json").read_text())["setting"]
    assert paper.total_timesteps == setting["train_timesteps"] == 1_500_000
    assert paper.n_seeds == setting["seeds"] == 9
    assert paper.eval_freq == setting["eval_every_steps"] == 10_000
    assert paper.n_eval_scenarios == setting["eval_scenarios"] == 15
    assert paper.hyperparam_overrides == {}
    assert [s.level for s in get_table(1).settings] == setting["noise_levels"]
    assert list(get_table(1).settings[0].conditions) == setting["noise_types_main"]
    assert list(get_table(2).settings[0].conditions) == setting["noise_types_multi"]


def test_quick_preset_keeps_the_grid_and_the_evaluation_suite():
    paper, quick = get_preset("paper"), get_preset("quick")
    assert quick.total_timesteps < paper.total_timesteps and quick.n_seeds < paper.n_seeds
    assert (quick.n_eval_scenarios, quick.eval_suite_seed) == (paper.n_eval_scenarios, paper.eval_suite_seed)
    assert quick.hyperparam_overrides["driqn"]["learning_starts"] < quick.total_timesteps
    paper_ids = {u.run_id.rsplit("/", 1)[0] for u in build_units([1, 2, 3], paper)}
    quick_ids = {u.run_id.rsplit("/", 1)[0] for u in build_units([1, 2, 3], quick)}
    assert paper_ids == quick_ids, "same (method, setting) grid"


@pytest.mark.parametrize("number", [1, 2, 3])
def test_tables_match_the_rows_and_columns_of_the_paper(shared_reference, number):
    paper_tables = json.loads((shared_reference / "paper_results.json").read_text())
    spec = get_table(number)
    reference = paper_tables[spec.paper_key]
    assert list(spec.columns) == reference["columns"]
    assert [spec.paper_label(method, strategy) for method, strategy in spec.paper_rows] == list(reference["rows"])
    if "levels" in reference:
        assert [f"{s.level:g}" for s in spec.settings] == reference["levels"]


def test_table_contents():
    assert get_table(2).settings == (NoiseSetting(FOUR_CONDITIONS, 0.5),)
    assert {strategy for _, strategy in get_table(2).paper_rows} == {None, "greedy"}, "the paper's rows are greedy"
    extra = get_table(2).rows[len(get_table(2).paper_rows) :]
    assert extra == (("IQN", "adaptive"), ("DRIQN", "adaptive")), "issue 18: greedy and adaptive"
    assert get_table(2).row_label("DQN", "greedy") == "DQN-greedy" and get_table(2).paper_label("DQN", "greedy") == "DQN"
    assert get_table(2).paper_label("IQN", "adaptive") is None
    assert get_table(1).paper_label("IQN", "adaptive") == "IQN-adaptive"
    assert get_table(3).methods == ("DRIQN", "DRIQN-W")
    assert get_method("DRIQN-W").algo_kwargs == {"substitution": "whole_network"}
    assert get_method("DRIQN-W").algo == "driqn"
    assert not get_method("APF").trained and get_method("DQN").strategies == ("greedy",)


def test_units_of_table_1_under_the_paper_preset():
    units = build_units([1], get_preset("paper"))
    # 3 levels x (3 trained methods x 9 seeds + 2 planners x 1 run)
    assert len(units) == 3 * (3 * 9 + 2)
    by_id = {u.run_id: u for u in units}
    unit = by_id["DRIQN/gaussian+poisson-0.4/seed_8"]
    assert unit.config["setting"] == {"conditions": ["gaussian", "poisson"], "level": 0.4}
    assert unit.config["total_timesteps"] == 1_500_000 and unit.config["strategies"] == ["greedy", "adaptive"]
    assert by_id["APF/gaussian+poisson-0.6/seed_0"].config["total_timesteps"] == 0
    assert "APF/gaussian+poisson-0.6/seed_1" not in by_id


def test_units_shared_between_tables_appear_once_and_can_be_filtered():
    quick = get_preset("quick")
    table1, table3 = build_units([1], quick), build_units([3], quick)
    both = build_units([1, 3], quick)
    assert len(both) == len({u.run_id for u in table1} | {u.run_id for u in table3})
    assert len(both) == len(table1) + quick.n_seeds  # only the DRIQN-W runs are new
    only = build_units([1], quick, methods=["DQN"], levels=[0.6])
    assert [u.run_id for u in only] == [f"DQN/gaussian+poisson-0.6/seed_{s}" for s in quick.seeds]
    assert build_units([1], quick.with_overrides(n_seeds=1, total_timesteps=500))[3].config["total_timesteps"] == 500


def test_noise_setting_names_round_trip():
    setting = NoiseSetting(("gaussian", "poisson"), 0.6)
    assert setting.name == "gaussian+poisson-0.6"
    assert NoiseSetting.parse(setting.name) == setting == NoiseSetting.parse("gaussian+poisson:0.6")
    assert NoiseSetting.from_json(setting.to_json()) == setting
    assert setting.env_kwargs == {"noise": ["gaussian", "poisson"], "level": 0.6}


def test_wrong_names_are_refused_with_the_allowed_values():
    with pytest.raises(ValueError, match=r"preset='full' is not a known preset; choose one of \['paper', 'quick'\]"):
        get_preset("full")
    with pytest.raises(ValueError, match="table=4 is not one of the paper's tables"):
        get_table(4)
    with pytest.raises(ValueError, match="method='PPO' is not a known method"):
        build_units([1], get_preset("quick"), methods=["PPO"])
    with pytest.raises(ValueError, match="at least one table"):
        build_units([], get_preset("quick"))
    with pytest.raises(ValueError, match="n_seeds=0 must be a positive integer"):
        get_preset("quick").with_overrides(n_seeds=0)
    with pytest.raises(ValueError, match="heldout_suite_seed=.* must differ from eval_suite_seed"):
        get_preset("quick").with_overrides(heldout_suite_seed=get_preset("quick").eval_suite_seed)
    with pytest.raises(ValueError, match="n_heldout_scenarios=-1 must be a non-negative integer"):
        get_preset("quick").with_overrides(n_heldout_scenarios=-1)
    with pytest.raises(ValueError, match="is not of the form"):
        NoiseSetting.parse("gaussian")
    assert set(METHODS) == {
        "APF",
        "BA",
        "DQN",
        "IQN",
        "DRIQN",
        "DRIQN-W",
        "DRIQN-auto",
        "DRIQN-QP-only",
        "DRIQN-QP-only-auto",
        "IQN-balanced",
        "IQN-GroupDRO",
        "DRIQN-inferred",
        *STABILITY_SCREEN_METHODS,
        "DRIQN-soft",
        "DQN-k4",
        "IQN-k4",
        "DRIQN-k4",
        "IQN-soft-k4",
    }


def test_settings_of_the_paper_form_keep_their_json_and_name():
    setting = NoiseSetting(("gaussian", "poisson"), (0.6, 0.6), corrupt_empty_beams=[True, True])
    assert setting == NoiseSetting(("gaussian", "poisson"), 0.6) and setting.is_uniform
    assert setting.to_json() == {"conditions": ["gaussian", "poisson"], "level": 0.6}  # unit configs unchanged
    assert setting.levels == (0.6, 0.6) and setting.name == "gaussian+poisson-0.6"


def test_the_rare_hard_setting_is_the_registered_id_and_round_trips():
    import gymnasium as gym

    assert RARE_HARD.levels == (0.6, 5.0) and RARE_HARD.weights == (0.85, 0.15)
    assert RARE_HARD.corrupt_empty_beams == (False, True) and not RARE_HARD.is_uniform
    assert RARE_HARD.name == "rare-hard"
    assert RARE_HARD.label == "gaussian 0.6 (real returns only, p 0.85) + poisson 5 (p 0.15)"
    assert NoiseSetting.from_json(json.loads(json.dumps(RARE_HARD.to_json()))) == RARE_HARD
    untagged = NoiseSetting(RARE_HARD.conditions, RARE_HARD.level, RARE_HARD.weights, RARE_HARD.corrupt_empty_beams)
    assert untagged.name == "gaussian+poisson-0.6+5-w0.85+0.15-empty0+1"
    # the sweep's environment (the generic id and the setting's keywords) is the registered one
    by_kwargs = gym.make(RARE_HARD.env_id, **json.loads(json.dumps(RARE_HARD.env_kwargs)))
    registered = gym.make(RARE_HARD_ENV_ID)
    for attribute in ("condition_names", "levels", "corrupt_empty_beams_by_condition", "channels"):
        assert by_kwargs.get_wrapper_attr(attribute) == registered.get_wrapper_attr(attribute)
    assert list(by_kwargs.get_wrapper_attr("weights")) == list(registered.get_wrapper_attr("weights"))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"level": (0.6,)}, r"level=\[0.6\] has 1 entries for 2 conditions"),
        ({"level": -1.0}, "finite number >= 0"),
        ({"level": (0.6, "x")}, "must be a number"),
        ({"level": 0.6, "weights": (1.0,)}, "weights=.* has 1 entries for 2 conditions"),
        ({"level": 0.6, "weights": 0.5}, "one weight per condition"),
        ({"level": 0.6, "weights": (0.0, 0.0)}, "positive number"),
        ({"level": 0.6, "corrupt_empty_beams": (True,)}, "has 1 entries for 2 conditions"),
        ({"level": 0.6, "corrupt_empty_beams": "no"}, "must be True/False"),
        ({"level": 0.6, "tag": "a/b"}, "directory name"),
    ],
)
def test_bad_noise_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        NoiseSetting(("gaussian", "poisson"), **kwargs)


def test_studies_run_their_arms_on_their_setting():
    preset = get_preset("paper").with_overrides(n_seeds=5, total_timesteps=500_000, n_heldout_scenarios=100)
    for name, setting, methods in (
        ("dro-gp0.6", NoiseSetting(("gaussian", "poisson"), 0.6), DRO_STUDY_METHODS),
        ("dro-rare-hard", RARE_HARD, RARE_HARD_STUDY_METHODS),
    ):
        spec = get_table(name)
        assert spec is STUDIES[name] and spec.settings == (setting,) and spec.methods == methods
        assert (spec.stem, spec.caption_name) == (name, f"Study {name}")
        units = build_units([name], preset)
        # seed-major: a sweep cut short leaves whole seeds of every arm
        assert [unit.run_id for unit in units] == [
            f"{method}/{setting.name}/seed_{seed}" for seed in range(5) for method in methods
        ]
        assert {unit.config["total_timesteps"] for unit in units} == {500_000}
        auto = next(unit for unit in units if unit.config["method"] == "DRIQN-auto")
        assert auto.config["algo_kwargs"] == {"qp_eta": "auto"} and auto.config["setting"] == setting.to_json()
    assert get_table(1).stem == "table1" and get_table(1).caption_name == "Table 1"
    with pytest.raises(ValueError, match="cannot change the setting of a study"):
        build_units(["dro-rare-hard"], preset, levels=[0.4])
    with pytest.raises(
        ValueError,
        match=r"or a study: \['dro-gp0.6', 'dro-pilot', 'dro-rare-hard', 'inferred-groups', 'n-envs-gp0.6', "
        r"'perception-four0.5', 'perception-gp0.6', "
        r"'perception-stable-four0.5', 'perception-stable-gp0.6', 'stability-confirm', 'stability-screen'\]",
    ):
        get_table("dro-study")


def test_the_stability_screen_evaluates_on_its_own_grid_never_the_heldout_suite():
    preset = get_preset("paper").with_overrides(n_seeds=3, total_timesteps=500_000)
    spec = get_table("stability-screen")
    assert spec.methods == STABILITY_SCREEN_METHODS and spec.settings == (NoiseSetting(("gaussian", "poisson"), 0.4),)
    assert set(spec.rows) == {(method, "greedy") for method in STABILITY_SCREEN_METHODS}
    units = build_units(["stability-screen"], preset)
    assert [unit.run_id for unit in units] == [
        f"{method}/gaussian+poisson-0.4/seed_{seed}" for seed in range(3) for method in STABILITY_SCREEN_METHODS
    ]
    # the grid of the final models is the screen's, whatever the preset's held-out suite (here none)
    assert {(unit.config["n_heldout_scenarios"], unit.config["heldout_suite_seed"]) for unit in units} == {
        (100, STABILITY_SCREEN_SUITE_SEED)
    }
    assert STABILITY_SCREEN_SUITE_SEED not in (DEFAULT_HELDOUT_SUITE_SEED, DEFAULT_EVAL_SUITE_SEED)
    kwargs = {unit.config["method"]: unit.config["algo_kwargs"] for unit in units}
    assert kwargs == {
        "IQN-double": {"next_action": "online"},
        "IQN-even": {"next_action": "evenly_spaced"},
        "IQN-AL": {"advantage_learning": 0.9},
        "IQN-soft": {"tau": 0.005, "target_update_interval": 4},
    }
    assert {unit.config["strategies"] == ["greedy"] for unit in units} == {True}
    with pytest.raises(ValueError, match="its own grid .*drop the held-out suite arguments"):
        build_units(["stability-screen"], preset.with_overrides(n_heldout_scenarios=100, heldout_suite_seed=5))
    # the DRO studies keep the preset's held-out suite
    assert {unit.config["heldout_suite_seed"] for unit in build_units(["dro-gp0.6"], preset)} == {DEFAULT_HELDOUT_SUITE_SEED}


def test_the_stability_confirmation_trains_the_screens_choice_on_fresh_seeds_at_both_levels():
    """The confirmation (results/stability-confirm/PREREGISTRATION.md): IQN-soft, DRIQN-soft and DQN at 0.6 and 0.4,
    seeds 1000-1004 (no earlier run used them), evaluated on the preset's held-out grid, not the screen's."""
    preset = get_preset("paper").with_overrides(n_seeds=5, first_seed=1000, total_timesteps=500_000, n_heldout_scenarios=100)
    spec = get_table("stability-confirm")
    assert spec.methods == STABILITY_CONFIRM_METHODS == ("IQN-soft", "DRIQN-soft", "DQN")
    assert spec.settings == tuple(NoiseSetting(("gaussian", "poisson"), level) for level in (0.6, 0.4))
    units = build_units(["stability-confirm"], preset)
    assert len(units) == 30 and {unit.config["seed"] for unit in units} == set(range(1000, 1005))
    kwargs = {unit.config["method"]: unit.config["algo_kwargs"] for unit in units}
    soft = {"tau": 0.005, "target_update_interval": 4}
    assert kwargs == {"IQN-soft": soft, "DRIQN-soft": soft, "DQN": {}}
    assert {unit.config["algo"] for unit in units} == {"iqn", "driqn", "dqn"}
    assert {(unit.config["n_heldout_scenarios"], unit.config["heldout_suite_seed"]) for unit in units} == {
        (100, DEFAULT_HELDOUT_SUITE_SEED)
    }
    # the IQN-soft unit at 0.4 is the screen's arm (same config) but on seeds the screen never used
    screen = {unit.config["method"]: unit.config for unit in build_units(["stability-screen"], preset)}
    confirm = {(unit.config["method"], unit.config["setting"]["level"]): unit.config for unit in units}
    assert confirm[("IQN-soft", 0.4)]["algo_kwargs"] == screen["IQN-soft"]["algo_kwargs"]


def test_the_stable_perception_study_reuses_the_confirmations_one_frame_runs_and_adds_the_history_arms():
    """results/perception-study/PREREGISTRATION.md: in the stable variant, IQN-soft at 0.6 is the confirmation's run
    (the same units, so a copy of its run directories is skipped); IQN-soft-k4 differs from it in the history alone."""
    preset = get_preset("paper").with_overrides(n_seeds=5, first_seed=1000, total_timesteps=500_000, n_heldout_scenarios=100)
    confirm = {unit.run_id: unit.config for unit in build_units(["stability-confirm"], preset)}
    perception = {unit.run_id: unit.config for unit in build_units(["perception-stable-gp0.6"], preset)}
    assert get_table("perception-stable-gp0.6").methods == PERCEPTION_STABLE_STUDY_METHODS
    one_frame = [run for run in perception if run.startswith("IQN-soft/")]
    assert len(one_frame) == 5 and all(perception[run] == confirm[run] for run in one_frame)
    history = perception["IQN-soft-k4/gaussian+poisson-0.6/seed_1000"]
    assert history["frame_stack"] == 4
    assert {key: value for key, value in history.items() if key not in ("frame_stack", "method")} == {
        key: value for key, value in perception["IQN-soft/gaussian+poisson-0.6/seed_1000"].items() if key != "method"
    }
    four = build_units(["perception-stable-four0.5"], preset)
    assert len(four) == 15 and {unit.config["setting"]["level"] for unit in four} == {0.5}
    assert frame_stack_variant("IQN-soft", 4) == "IQN-soft-k4"


def test_setting_1_of_the_study_reuses_the_committed_table_1_runs():
    """IQN and DRIQN of the study at gaussian + poisson 0.6 are the runs of results/table1-level0.6-5e5: same units,
    so a sweep into a copy of those run directories skips them instead of training them again."""
    from pathlib import Path

    runs = Path(__file__).resolve().parents[2] / "results" / "table1-level0.6-5e5" / "runs"
    if not runs.is_dir():
        pytest.skip(f"{runs} is not in this checkout")
    preset = get_preset("paper").with_overrides(n_seeds=5, total_timesteps=500_000, n_heldout_scenarios=100)
    reused = [unit for unit in build_units(["dro-gp0.6"], preset) if unit.config["method"] in ("IQN", "DRIQN")]
    assert len(reused) == 10
    for unit in reused:
        assert json.loads((runs / unit.run_id / "unit.json").read_text()) == json.loads(json.dumps(unit.to_json()))


def test_first_seed_gives_fresh_seeds_and_leaves_the_unit_configs_as_they_were():
    preset = get_preset("paper").with_overrides(n_seeds=2, total_timesteps=500_000, first_seed=10)
    assert preset.seeds == (10, 11)
    units = build_units([1], preset, methods=["APF", "IQN"], levels=[0.6])
    assert [unit.run_id for unit in units] == [
        "APF/gaussian+poisson-0.6/seed_0",  # a planner has one run, at seed 0, whatever the seeds
        "IQN/gaussian+poisson-0.6/seed_10",
        "IQN/gaussian+poisson-0.6/seed_11",
    ]
    earlier = build_units([1], preset.with_overrides(first_seed=0, n_seeds=12), methods=["IQN"], levels=[0.6])
    assert units[1].config == earlier[10].config, "a seed's unit is the same whichever first seed listed it"
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="first_seed=.* must be a non-negative integer"):
            preset.with_overrides(first_seed=bad)


def test_the_label_free_study_reuses_table_2s_runs_and_adds_driqn_inferred():
    from sb3_driqn.experiments.presets import INFERRED_GROUPS_STUDY_METHODS

    preset = get_preset("quick")
    spec = get_table("inferred-groups")
    assert spec.methods == INFERRED_GROUPS_STUDY_METHODS == ("IQN", "DRIQN", "DRIQN-inferred")
    units = {unit.run_id: unit for unit in build_units(["inferred-groups"], preset)}
    table2 = {unit.run_id: unit for unit in build_units([2], preset, methods=["IQN", "DRIQN"])}
    shared = {run for run in units if not run.startswith("DRIQN-inferred/")}
    assert shared <= set(table2) and all(units[run].config == table2[run].config for run in shared)
    inferred = [unit for unit in units.values() if unit.config["method"] == "DRIQN-inferred"]
    assert inferred and all(
        unit.config["algo_kwargs"] == {"grouping": "auto", "replay_buffer_class": None} for unit in inferred
    )
    assert METHODS["DRIQN"].algo_kwargs == {}, "the labelled method's unit config is unchanged"


def test_a_driqn_inferred_unit_trains_with_inferred_groups(tmp_path):
    from sb3_driqn.common.inferred_groups import InferredGroupReplayBuffer
    from sb3_driqn.experiments.models import load_model
    from sb3_driqn.experiments.training import execute_run

    preset = get_preset("quick").with_overrides(n_seeds=1, total_timesteps=150, eval_freq=10_000, n_eval_scenarios=1)
    (unit,) = build_units(["inferred-groups"], preset, methods=["DRIQN-inferred"])
    unit.config["hyperparam_overrides"] = {"learning_starts": 100, "buffer_size": 1000}
    record = execute_run(unit, tmp_path)
    assert record["method"] == "DRIQN-inferred" and set(record["final"]) == {"greedy", "adaptive"}
    model = load_model(tmp_path / "model.zip")
    assert (
        model.replay_buffer_class is InferredGroupReplayBuffer and model.replay_buffer_kwargs["reference_key"] == "noise_group"
    )


def test_n_envs_goes_into_the_units_of_the_learned_methods_only():
    preset = get_preset("quick").with_overrides(n_seeds=1)
    plain = {unit.run_id: unit.config for unit in build_units([1], preset, methods=["APF", "IQN", "DRIQN"])}
    wide = {unit.run_id: unit.config for unit in build_units([1], preset, methods=["APF", "IQN", "DRIQN"], n_envs=4)}
    assert plain.keys() == wide.keys()
    for run_id, config in wide.items():
        assert "n_envs" not in plain[run_id], "units of one env are those of the runs made so far"
        if config["trained"]:
            assert config["n_envs"] == 4 and {k: v for k, v in config.items() if k != "n_envs"} == plain[run_id]
        else:
            assert config == plain[run_id], "a planner steps no training env"
    assert {unit.run_id: unit.config for unit in build_units([1], preset, methods=["IQN"], n_envs=1)} == {
        run_id: config for run_id, config in plain.items() if run_id.startswith("IQN/")
    }
    with pytest.raises(ValueError, match=r"^n_envs=0 must be a positive integer"):
        build_units([1], preset, n_envs=0)

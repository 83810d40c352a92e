"""usv_nav.scenario: the Scenario type, random generation rules, JSON formats, atomic files, suites."""

import json
import math

import numpy as np
import pytest
from usv_nav import (
    MarineNavEnv,
    Obstacle,
    Scenario,
    ScenarioError,
    VortexCore,
    load_scenarios,
    make_eval_suite,
    save_scenarios,
)
from usv_nav.core import TWO_PI, distance
from usv_nav.scenario import as_scenario, atomic_write_json, generate_scenario, scenarios_from_json

EXAMPLE = Scenario(
    start=(5.0, 6.0),
    goal=(40.0, 42.0),
    initial_heading=1.25,
    initial_speed=0.5,
    cores=(VortexCore(20.0, 20.0, True, 25.0), VortexCore(30.0, 10.0, False, 18.5)),
    obstacles=(Obstacle(25.0, 35.0, 2.0),),
    name="example",
    seed=7,
)


def assert_generation_rules(scenario: Scenario, min_start_goal: float, width: float = 50.0, height: float = 50.0) -> None:
    r, clear = 0.5, 10.0
    for point in (scenario.start, scenario.goal):
        assert 2.0 <= point[0] <= width - 2.0 and 2.0 <= point[1] <= height - 2.0
    assert distance(*scenario.start, *scenario.goal) > min_start_goal
    assert 0.0 <= scenario.initial_heading < TWO_PI and 0.0 <= scenario.initial_speed <= 2.0
    for i, core in enumerate(scenario.cores):
        assert r <= core.x <= width - r and r <= core.y <= height - r
        assert distance(core.x, core.y, *scenario.start) >= r + clear
        assert distance(core.x, core.y, *scenario.goal) >= r + clear
        assert 2 * math.pi * r * 5.0 <= core.gamma <= 2 * math.pi * r * 10.0
        for other in scenario.cores[:i]:
            separation = distance(core.x, core.y, other.x, other.y)
            if core.clockwise == other.clockwise:
                assert separation >= (core.gamma + other.gamma) / (2 * math.pi * 1.0)
            else:
                large, small = max(core.gamma, other.gamma), min(core.gamma, other.gamma)
                # overlapping cores (separation < 2r) pass, as in the original: the left side is negative
                assert large / (2 * math.pi * (separation - 2 * r)) <= 0.8 * small / (2 * math.pi * r)
    for i, obstacle in enumerate(scenario.obstacles):
        assert 5.0 <= obstacle.x <= width - 5.0 and 5.0 <= obstacle.y <= height - 5.0
        assert 1.0 <= obstacle.radius <= 3.0
        assert distance(obstacle.x, obstacle.y, *scenario.start) >= obstacle.radius + clear
        assert distance(obstacle.x, obstacle.y, *scenario.goal) >= obstacle.radius + clear
        for core in scenario.cores:
            assert distance(obstacle.x, obstacle.y, core.x, core.y) > r + obstacle.radius
        for other in scenario.obstacles[:i]:
            assert distance(obstacle.x, obstacle.y, other.x, other.y) > obstacle.radius + other.radius


def test_generated_scenarios_obey_placement_rules():
    rng = np.random.default_rng(0)
    counts = []
    for _ in range(60):
        scenario = generate_scenario(rng, num_cores=8, num_obstacles=8, min_start_goal_distance=30.0)
        assert_generation_rules(scenario, 30.0)
        counts.append((len(scenario.cores), len(scenario.obstacles)))
    assert max(c for c, _ in counts) == 8 and max(o for _, o in counts) == 8


def test_generation_is_deterministic_in_the_generator():
    first = generate_scenario(np.random.default_rng(11))
    second = generate_scenario(np.random.default_rng(11))
    assert first == second
    assert generate_scenario(np.random.default_rng(12)) != first


def test_draw_limits_leave_fewer_cores_and_obstacles():
    # far more than fits: the generator stops after 500 draws each and keeps what it placed
    scenario = generate_scenario(np.random.default_rng(3), num_cores=60, num_obstacles=200)
    assert 0 < len(scenario.cores) < 60 and 0 < len(scenario.obstacles) < 200
    assert_generation_rules(scenario, 30.0)
    # an unreachable start-goal distance: the farthest of 500 pairs is kept
    far = generate_scenario(np.random.default_rng(3), min_start_goal_distance=1000.0, num_cores=0, num_obstacles=0)
    assert 55.0 < distance(*far.start, *far.goal) < math.hypot(46.0, 46.0)


def test_zero_counts():
    scenario = generate_scenario(np.random.default_rng(0), num_cores=0, num_obstacles=0, min_start_goal_distance=0.0)
    assert scenario.cores == () and scenario.obstacles == ()


def test_dict_round_trip_and_json_types():
    data = EXAMPLE.to_dict()
    assert json.loads(json.dumps(data)) == data
    assert data["cores"][0] == {"x": 20.0, "y": 20.0, "clockwise": True, "gamma": 25.0}
    assert data["obstacles"][0] == {"x": 25.0, "y": 35.0, "radius": 2.0}
    assert Scenario.from_dict(data) == EXAMPLE
    assert as_scenario(data) == EXAMPLE and as_scenario(EXAMPLE) is EXAMPLE


def test_original_format_round_trip(lin2023):
    raw = json.loads((lin2023 / "eval_config.json").read_text())
    for name, entry in raw.items():
        scenario = Scenario.from_original(entry, name=name)
        assert scenario.parameters["dt"] == 0.1 and scenario.parameters["num_beams"] == 11
        again = scenario.to_original()
        for section in ("env", "robot"):
            for key, value in entry[section].items():
                if key != "action_history":
                    assert again[section][key] == value, (name, section, key)
        assert Scenario.from_original(again, name=name) == scenario


def test_save_and_load_our_format(tmp_path):
    path = save_scenarios([EXAMPLE, EXAMPLE.to_dict()], tmp_path / "nested" / "suite.json")
    data = json.loads(path.read_text())
    assert data["format"] == "usv_nav.scenarios" and data["version"] == 1 and len(data["scenarios"]) == 2
    assert load_scenarios(path) == [EXAMPLE, EXAMPLE]
    assert [p.name for p in path.parent.iterdir()] == ["suite.json"]  # no temporary file left


def test_save_original_format_loads_in_both_readers(tmp_path, lin2023):
    scenarios = load_scenarios(lin2023 / "eval_config.json")[:3]
    path = save_scenarios(scenarios, tmp_path / "eval.json", format="original")
    raw = json.loads(path.read_text())
    assert list(raw) == ["env_0", "env_1", "env_2"] and set(raw["env_0"]) == {"env", "robot"}
    assert load_scenarios(path) == scenarios
    unnamed = save_scenarios(
        [EXAMPLE, Scenario(start=(1, 2), goal=(3, 4), initial_heading=0, initial_speed=0)], tmp_path / "o.json", "original"
    )
    assert list(json.loads(unnamed.read_text())) == ["example", "env_1"]
    with pytest.raises(ValueError, match="format='yaml'"):
        save_scenarios([EXAMPLE], tmp_path / "x.json", format="yaml")
    with pytest.raises(ValueError, match="named 'example'"):
        save_scenarios([EXAMPLE, EXAMPLE], tmp_path / "x.json", format="original")


def test_accepted_json_layouts():
    entry = EXAMPLE.to_dict()
    assert scenarios_from_json([entry]) == [EXAMPLE]
    assert scenarios_from_json(entry) == [EXAMPLE]
    assert scenarios_from_json(EXAMPLE.to_original()) == [Scenario.from_original(EXAMPLE.to_original())]
    assert len(scenarios_from_json({"a": EXAMPLE.to_original(), "b": EXAMPLE.to_original()})) == 2


def test_atomic_write_replaces_and_cleans_up(tmp_path):
    target = tmp_path / "data.json"
    target.write_text("old")
    atomic_write_json(target, {"a": 1})
    assert json.loads(target.read_text()) == {"a": 1}
    with pytest.raises(ValueError):
        atomic_write_json(target, {"a": float("nan")})  # not JSON: the old file stays
    assert json.loads(target.read_text()) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data.json"]


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda d: d.pop("goal"), "missing field 'goal'"),
        (lambda d: d.update(start=[1.0]), r"field 'start' must be a pair"),
        (lambda d: d.update(initial_speed="fast"), r"field 'initial_speed' must be a number"),
        (lambda d: d.update(initial_speed=-1.0), r"field 'initial_speed' must be >= 0"),
        (lambda d: d.update(initial_heading=float("inf")), r"field 'initial_heading' must be finite"),
        (lambda d: d["cores"][1].pop("gamma"), r"field 'cores\[1\]' is missing 'gamma'"),
        (lambda d: d["cores"][0].update(gamma=-3.0), r"cores\[0\]'.gamma must be > 0"),
        (lambda d: d["cores"][0].update(clockwise="yes"), r"cores\[0\]'.clockwise must be true/false"),
        (lambda d: d["obstacles"][0].update(radius=0), r"obstacles\[0\]'.radius must be > 0"),
        (lambda d: d.update(obstacles="none"), r"field 'obstacles' must be a list"),
        (lambda d: d.update(seed=1.5), r"field 'seed' must be an integer"),
    ],
)
def test_malformed_scenarios_name_the_field(mutate, match):
    data = EXAMPLE.to_dict()
    mutate(data)
    with pytest.raises(ScenarioError, match=match):
        Scenario.from_dict(data)


def test_malformed_original_entries_name_the_field(lin2023):
    entry = json.loads((lin2023 / "eval_config.json").read_text())["env_0"]
    broken = json.loads(json.dumps(entry))
    broken["env"]["cores"]["Gamma"] = broken["env"]["cores"]["Gamma"][:-1]
    with pytest.raises(ScenarioError, match=r"'env.cores' lists differ in length"):
        Scenario.from_original(broken, name="env_0")
    broken = json.loads(json.dumps(entry))
    broken["env"]["obstacles"]["r"][2] = "big"
    with pytest.raises(ScenarioError, match=r"scenario 'env_0': field 'env.obstacles.r\[2\]' must be a number"):
        Scenario.from_original(broken, name="env_0")
    broken = json.loads(json.dumps(entry))
    del broken["robot"]["init_speed"]
    with pytest.raises(ScenarioError, match=r"missing field 'robot.init_speed'"):
        Scenario.from_original(broken)


def test_broken_files_raise_clear_errors(tmp_path):
    bad_json = tmp_path / "bad.json"
    bad_json.write_text('{"scenarios": [ }')
    with pytest.raises(ScenarioError, match=r"bad.json: not valid JSON .* line 1"):
        load_scenarios(bad_json)
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps({"scenarios": [EXAMPLE.to_dict(), {"start": [0, 0]}]}))
    with pytest.raises(ScenarioError, match=r"wrong.json: scenarios\[1\]: missing field 'goal'"):
        load_scenarios(wrong)
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"weights": [1, 2]}))
    with pytest.raises(ScenarioError, match="not a scenario file"):
        load_scenarios(other)
    version = tmp_path / "version.json"
    version.write_text(json.dumps({"version": 9, "scenarios": []}))
    with pytest.raises(ScenarioError, match="version 9"):
        load_scenarios(version)
    with pytest.raises(FileNotFoundError):
        load_scenarios(tmp_path / "missing.json")


def test_make_eval_suite_is_fixed_and_matches_env_resets():
    suite = make_eval_suite(n_scenarios=15, seed=2024)
    assert len(suite) == 15 and [s.name for s in suite] == [f"eval_{i}" for i in range(15)]
    assert make_eval_suite(n_scenarios=15, seed=2024) == suite
    assert make_eval_suite(n_scenarios=15, seed=2025) != suite
    assert len({(s.start, s.goal) for s in suite}) == 15
    env = MarineNavEnv()
    for i, scenario in enumerate(suite):
        _, info = env.reset(seed=2024 if i == 0 else None)
        assert (info["scenario"].start, info["scenario"].cores, info["scenario"].obstacles) == (
            scenario.start,
            scenario.cores,
            scenario.obstacles,
        )
    for scenario in suite:
        assert_generation_rules(scenario, 30.0)
    original = make_eval_suite(n_scenarios=3, seed=0, num_cores=8, num_obstacles=5, min_start_goal_distance=25.0)
    assert all(len(s.obstacles) <= 5 and len(s.cores) <= 8 for s in original)


@pytest.mark.parametrize(
    "kwargs, match", [({"n_scenarios": 0}, "n_scenarios=0"), ({"seed": -1}, "seed=-1"), ({"seed": 1.5}, "seed=1.5")]
)
def test_make_eval_suite_validates(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_eval_suite(**kwargs)


def test_reset_with_each_scenario_representation(lin2023):
    env = MarineNavEnv()
    for given in (EXAMPLE, EXAMPLE.to_dict()):
        _, info = env.reset(options={"scenario": given})
        assert info["scenario"] == EXAMPLE
        assert (env.robot_state.x, env.robot_state.y) == EXAMPLE.start
        assert (env.robot_state.theta, env.robot_state.speed) == (1.25, 0.5)
    entry = json.loads((lin2023 / "eval_config.json").read_text())["env_5"]
    _, info = env.reset(options={"scenario": entry})
    assert info["scenario"].start == tuple(entry["env"]["start"])
    # a wrapper's own option keys are ignored by the env
    env.reset(options={"scenario": EXAMPLE, "noise_group": 1})
    with pytest.raises(ScenarioError, match="expected a usv_nav.Scenario"):
        env.reset(options={"scenario": [1, 2, 3]})
    with pytest.raises(ScenarioError, match="initial_speed=2.5 exceeds max_speed=2.0"):
        env.reset(options={"scenario": Scenario(start=(0, 0), goal=(9, 9), initial_heading=0, initial_speed=2.5)})


def test_reset_wraps_initial_heading():
    env = MarineNavEnv()
    env.reset(options={"scenario": Scenario(start=(0, 0), goal=(9, 9), initial_heading=-0.5, initial_speed=0)})
    assert env.robot_state.theta == pytest.approx(TWO_PI - 0.5)

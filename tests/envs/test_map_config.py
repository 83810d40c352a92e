"""usv_nav.MapConfig: validation naming the argument, and the same scenarios as the old map keywords."""

import hashlib
import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
import usv_nav
from usv_nav import MapConfig, MarineNavEnv
from usv_nav.core import core_placement_ok, obstacle_placement_ok
from usv_nav.map_config import MAP_FIELDS, resolve_map_config
from usv_nav.scenario import generate_scenario

#: a map where every field differs from the default
CUSTOM = dict(
    num_cores=6,
    num_obstacles=9,
    min_start_goal_distance=20.0,
    width=60.0,
    height=45.0,
    core_radius=0.7,
    core_edge_speed_range=(4.0, 9.0),
    same_spin_max_relative_speed=1.5,
    opposite_spin_speed_ratio=0.6,
    obstacle_radius_range=(0.5, 2.5),
    clearance_radius=8.0,
)


def digest(scenarios) -> str:
    return hashlib.sha256(json.dumps([s.to_dict() for s in scenarios], sort_keys=True).encode()).hexdigest()[:16]


def test_defaults_are_the_paper_preset_and_fields_are_the_map_keywords():
    assert MapConfig() == MapConfig(num_cores=4, num_obstacles=6, min_start_goal_distance=30.0)
    assert MAP_FIELDS == tuple(CUSTOM)
    assert MarineNavEnv().map_config == MapConfig()
    assert MapConfig(**MapConfig(**CUSTOM).to_dict()) == MapConfig(**CUSTOM)
    json.dumps(MapConfig(**CUSTOM).to_dict())  # JSON-ready


def test_values_are_normalised():
    config = MapConfig(num_cores=np.int64(3), width=60, core_edge_speed_range=[4, 9])
    assert config == MapConfig(num_cores=3, width=60.0, core_edge_speed_range=(4.0, 9.0))
    assert type(config.num_cores) is int and type(config.width) is float
    assert config.core_edge_speed_range == (4.0, 9.0) and isinstance(config.core_edge_speed_range, tuple)
    with pytest.raises(AttributeError):
        config.width = 70.0  # frozen


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"num_cores": -1}, "num_cores=-1"),
        ({"num_obstacles": True}, "num_obstacles=True"),
        ({"min_start_goal_distance": -0.5}, "min_start_goal_distance=-0.5"),
        ({"width": 10.0}, "width=10.0"),
        ({"height": float("inf")}, "height=inf"),
        ({"height": 30.0, "clearance_radius": 40.0}, "height=30.0 must be larger than clearance_radius=40.0"),
        ({"core_radius": 0}, "core_radius=0"),
        ({"core_edge_speed_range": (9.0, 4.0)}, r"core_edge_speed_range=\(9.0, 4.0\)"),
        ({"obstacle_radius_range": "13"}, "obstacle_radius_range='13'"),
        ({"same_spin_max_relative_speed": 0.0}, "same_spin_max_relative_speed=0.0"),
        ({"opposite_spin_speed_ratio": "0.8"}, "opposite_spin_speed_ratio='0.8'"),
        ({"clearance_radius": -1.0}, "clearance_radius=-1.0"),
    ],
)
def test_bad_values_raise_naming_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MapConfig(**kwargs)
    # the environment and the generator report the same, whichever way the map is given
    with pytest.raises(ValueError, match=match):
        MarineNavEnv(**kwargs)
    with pytest.raises(ValueError, match=match):
        generate_scenario(np.random.default_rng(0), **kwargs)


def test_resolve_rejects_disagreement_unknown_fields_and_other_types():
    config = MapConfig(num_cores=8)
    assert resolve_map_config(config, num_cores=8, width=50) is config  # agreeing keywords are fine
    with pytest.raises(ValueError, match=r"num_cores=4 disagrees with map_config.num_cores=8"):
        resolve_map_config(config, num_cores=4)
    with pytest.raises(ValueError, match="unknown field"):
        resolve_map_config({"num_corse": 3})
    with pytest.raises(ValueError, match="map_config=42"):
        resolve_map_config(42)
    with pytest.raises(TypeError, match="unknown map keyword"):
        resolve_map_config(None, goal_radius=2.0)
    assert resolve_map_config({"num_cores": 2}) == MapConfig(num_cores=2)
    with pytest.raises(ValueError, match="num_cores=4 disagrees"):
        MarineNavEnv(map_config=config, num_cores=4)


def test_map_config_gives_the_scenarios_of_the_old_keywords():
    """Digests recorded with the code before MapConfig (the keywords only): the map reaches every place unchanged."""
    assert digest(usv_nav.make_eval_suite(15, seed=2024)) == "57f575323339997c"
    original = dict(num_cores=8, num_obstacles=5, min_start_goal_distance=25.0)
    assert digest(usv_nav.make_eval_suite(15, seed=0, **original)) == "65135ded70d97c94"
    assert digest(usv_nav.make_eval_suite(15, seed=0, map_config=MapConfig(**original))) == "65135ded70d97c94"
    assert digest(usv_nav.make_eval_suite(10, seed=3, **CUSTOM)) == "e50044eb4fed8b40"
    assert digest(usv_nav.make_eval_suite(10, seed=3, map_config=MapConfig(**CUSTOM))) == "e50044eb4fed8b40"
    assert digest(usv_nav.make_eval_suite(10, seed=3, map_config=CUSTOM)) == "e50044eb4fed8b40"  # a mapping
    by_keywords = [generate_scenario(rng, **CUSTOM) for rng in [np.random.default_rng(5)] for _ in range(20)]
    assert digest(by_keywords) == "f6ce2c306ef74222"
    rng = np.random.default_rng(5)
    assert digest([generate_scenario(rng, MapConfig(**CUSTOM)) for _ in range(20)]) == "f6ce2c306ef74222"


def test_environment_attributes_read_the_map_and_cannot_be_set():
    env = MarineNavEnv(map_config=MapConfig(**CUSTOM))
    for name, value in CUSTOM.items():
        assert getattr(env, name) == value, name
    with pytest.raises(AttributeError, match="map_config"):
        env.num_cores = 2
    # the preset ids keep their keywords, and a map that agrees with them can be passed
    original = MapConfig(num_cores=8, num_obstacles=5, min_start_goal_distance=25.0, width=60.0)
    made = gym.make("usv_nav/MarineNavOriginal-v0", map_config=original)
    assert made.unwrapped.width == 60.0 and made.unwrapped.num_cores == 8
    assert gym.spec("usv_nav/MarineNav-v0").kwargs == dict(num_cores=4, num_obstacles=6, min_start_goal_distance=30.0)
    with pytest.raises(ValueError, match="num_cores=4 disagrees with map_config.num_cores=8"):
        gym.make("usv_nav/MarineNav-v0", map_config=MapConfig(num_cores=8))


def test_placement_rules_take_the_map_or_the_old_keywords():
    config = MapConfig(width=50.0, height=50.0, core_radius=0.5, clearance_radius=10.0)
    start, goal = (5.0, 5.0), (45.0, 45.0)
    core = (25.0, 25.0, True, 31.4)
    for candidate in (core, (0.3, 25.0, True, 31.4), (5.0, 15.0, True, 31.4)):
        assert core_placement_ok(candidate, [], start, goal, config) == core_placement_ok(
            candidate, [], start, goal, width=50.0, height=50.0, core_radius=0.5, clearance_radius=10.0
        )
    for candidate in ((25.0, 25.0, 2.0), (1.0, 25.0, 2.0), (24.0, 25.0, 1.0)):
        assert obstacle_placement_ok(candidate, [], [core], start, goal, config) == obstacle_placement_ok(
            candidate, [], [core], start, goal, width=50.0, height=50.0, core_radius=0.5, clearance_radius=10.0
        )
    assert not obstacle_placement_ok((24.0, 25.0, 1.0), [], [core], start, goal, config)  # overlaps the core


def test_render_takes_the_map():
    scenario = usv_nav.make_eval_suite(1, seed=0, map_config=MapConfig(width=70.0, height=40.0))[0]
    ax = usv_nav.plot_scenario(scenario, map_config=MapConfig(width=70.0, height=40.0), flow=False, legend=False)
    assert ax.get_xlim() == (0.0, 70.0) and ax.get_ylim() == (0.0, 40.0)
    assert usv_nav.plot_scenario(scenario, width=70.0, flow=False).get_xlim() == (0.0, 70.0)  # the old keyword


def test_old_scenario_module_paths_still_work_with_a_warning(tmp_path):
    import usv_nav.scenario as scenario_module

    scenario_module._warned.discard("make_eval_suite")
    with pytest.warns(DeprecationWarning, match="usv_nav.suite.make_eval_suite"):
        moved = scenario_module.make_eval_suite
    assert moved is usv_nav.make_eval_suite
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once only
        assert scenario_module.make_eval_suite is usv_nav.make_eval_suite
    with pytest.raises(AttributeError, match="no attribute 'nothing_here'"):
        scenario_module.nothing_here  # noqa: B018

    target = tmp_path / "data.json"
    with pytest.warns(DeprecationWarning, match="atomic_write_json"):
        assert scenario_module.atomic_write_json({"a": 1}, target) == target  # the old (data, path) order
    assert json.loads(target.read_text()) == {"a": 1}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the new order: no warning
        scenario_module.atomic_write_json(str(target), [2])
    assert json.loads(target.read_text()) == [2]


def test_an_environment_pickled_before_map_config_resumes_step_for_step():
    """Checkpoints pickle the training environments whole. ``data/marinenav_env_before_map_config.pkl`` was written by
    the code before MapConfig (commit 6f4c0f2): a ``MarineNavEnv(num_cores=5, num_obstacles=7, width=55.0,
    core_radius=0.6, clearance_radius=9.0)`` and a ``gym.make("usv_nav/MarineNavOriginal-v0")``, each reset with seed 3
    and stepped 5 times, pickled, then stepped on through 200 random actions (resets included) by that code."""
    import pickle
    from pathlib import Path

    with open(Path(__file__).parent / "data" / "marinenav_env_before_map_config.pkl", "rb") as handle:
        fixtures = pickle.load(handle)
    maps = {
        "raw": MapConfig(num_cores=5, num_obstacles=7, width=55.0, core_radius=0.6, clearance_radius=9.0),
        "made": MapConfig(num_cores=8, num_obstacles=5, min_start_goal_distance=25.0),
    }
    for label, fixture in fixtures.items():
        env = pickle.loads(fixture["env_pickle"])
        assert env.unwrapped.map_config == maps[label] and env.unwrapped.num_cores == maps[label].num_cores
        assert "num_cores" not in vars(env.unwrapped)  # the old attributes became the map
        replayed = []
        for action in fixture["actions"]:
            obs, reward, terminated, truncated, info = env.step(action)
            replayed.append((np.asarray(obs).tolist(), float(reward), bool(terminated), bool(truncated), info["outcome"]))
            if terminated or truncated:
                obs, info = env.reset()
                replayed.append(("reset", np.asarray(obs).tolist(), info["scenario"].to_dict()))
        assert replayed == fixture["expected"], label
        assert any(entry[0] == "reset" for entry in replayed), "the fixture's actions reach a reset"
        # and the state pickles again in the new form
        again = pickle.loads(pickle.dumps(env))
        assert again.unwrapped.map_config == maps[label]

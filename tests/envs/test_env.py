"""MarineNavEnv: spaces, reset/step contract, reward, episode end, arguments, registration, env checkers."""

import math
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
import usv_nav
from usv_nav import MarineNavEnv, Obstacle, Scenario, VortexCore


def still_scenario(**overrides) -> Scenario:
    """No cores, no obstacles, robot at rest at the origin looking along x, goal far away."""
    fields = dict(start=(0.0, 0.0), goal=(100.0, 0.0), initial_heading=0.0, initial_speed=0.0)
    fields.update(overrides)
    return Scenario(**fields)


def test_spaces_and_channels():
    env = MarineNavEnv()
    assert env.action_space == gym.spaces.Discrete(9)
    assert env.observation_space.shape == (26,)
    assert env.observation_space.dtype == np.float32
    channels = env.observation_channels
    assert channels == {"velocity": slice(0, 2), "goal": slice(2, 4), "sonar": slice(4, 26)}
    low, high = env.observation_space.low, env.observation_space.high
    assert np.all(high[channels["sonar"]] == 10.0) and np.all(low[channels["sonar"]] == -10.0)
    assert np.all(np.isinf(high[channels["goal"]])) and np.all(np.isinf(low[channels["goal"]]))
    assert np.all(high[channels["velocity"]] == env.velocity_bound) and env.velocity_bound == 32.0
    assert env.sonar_range == 10.0
    # action index = 3 * i_a + i_w
    table = env.action_table
    assert table[0] == (-0.4, -math.pi / 6) and table[4] == (0.0, 0.0) and table[8] == (0.4, math.pi / 6)
    assert table[5] == (0.0, math.pi / 6) and table[7] == (0.4, 0.0)
    assert [env.energy_of(a) for a in range(9)] == [2.0, 1.0, 2.0, 1.0, 0.0, 1.0, 2.0, 1.0, 2.0]


def test_channels_follow_num_beams():
    env = MarineNavEnv(num_beams=5, sonar_range=7.0)
    assert env.observation_space.shape == (14,)
    assert env.observation_channels["sonar"] == slice(4, 14)
    assert np.all(env.observation_space.high[4:] == 7.0)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (14,)


def test_reset_returns_observation_and_info():
    env = MarineNavEnv()
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float32 and obs.shape == (26,)
    assert env.observation_space.contains(obs)
    assert info["outcome"] == "running" and info["energy"] == 0.0 and info["episode_step"] == 0
    assert set(info["state"]) == {"x", "y", "theta", "speed"}
    assert isinstance(info["scenario"], Scenario)
    scenario = info["scenario"]
    assert info["distance_to_goal"] == pytest.approx(math.dist(scenario.start, scenario.goal))
    assert info["distance_to_goal"] > 30.0  # paper preset: start and goal more than 30 m apart
    assert len(scenario.cores) <= 4 and len(scenario.obstacles) <= 6
    # the returned observation is the float64 internal one rounded to float32
    np.testing.assert_array_equal(obs, env.observe(np.float64).astype(np.float32))


def test_step_info_keys_and_types():
    env = MarineNavEnv()
    env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(4)
    assert isinstance(reward, float) and isinstance(terminated, bool) and isinstance(truncated, bool)
    assert set(info) >= {"outcome", "energy", "distance_to_goal", "nearest_obstacle_distance", "state", "episode_step"}
    assert info["energy"] == 0.0 and info["episode_step"] == 1
    assert len(env.last_substep_positions) == 10
    assert env.last_substep_positions[-1] == (info["state"]["x"], info["state"]["y"])


def test_same_seed_same_scenarios_and_episode():
    first, second = MarineNavEnv(), MarineNavEnv()
    o1, i1 = first.reset(seed=42)
    o2, i2 = second.reset(seed=42)
    np.testing.assert_array_equal(o1, o2)
    assert i1["scenario"] == i2["scenario"]
    for action in [8, 7, 6, 4, 2, 0, 3, 5]:
        step1, step2 = first.step(action), second.step(action)
        np.testing.assert_array_equal(step1[0], step2[0])
        assert step1[1:4] == step2[1:4]
    # later unseeded resets continue the same random sequence
    assert first.reset()[1]["scenario"] == second.reset()[1]["scenario"]
    assert MarineNavEnv().reset(seed=43)[1]["scenario"] != i1["scenario"]


def test_reward_is_progress_minus_one_without_events():
    env = MarineNavEnv()
    env.reset(options={"scenario": still_scenario(initial_speed=1.0)})
    _, reward, terminated, truncated, info = env.step(4)  # a = 0, w = 0: speed decays, 10 sub-steps straight on
    travelled = env.robot_state.x
    assert not terminated and not truncated and info["outcome"] == "running"
    assert reward == pytest.approx(-1.0 + travelled)
    # speed after 10 sub-steps of dv = -0.2 v dt
    assert env.robot_state.speed == pytest.approx(0.98**10)


def test_goal_and_collision_terminate_with_their_rewards():
    env = MarineNavEnv()
    env.reset(options={"scenario": still_scenario(initial_speed=2.0, goal=(3.0, 0.0))})
    _, reward, terminated, truncated, info = env.step(7)  # full speed ahead: 2 m in one action
    assert terminated and not truncated and info["outcome"] == "success"
    assert reward == pytest.approx(-1.0 + 2.0 + 100.0)

    env.reset(options={"scenario": still_scenario(initial_speed=2.0, obstacles=(Obstacle(3.5, 0.0, 1.0),))})
    _, reward, terminated, truncated, info = env.step(7)
    assert terminated and not truncated and info["outcome"] == "collision"
    assert reward == pytest.approx(-1.0 + 2.0 - 50.0)


def test_collision_is_checked_before_goal():
    # after one action the robot is 1 m from the goal (reached) and 1.5 m from an obstacle of radius 1 (hit)
    env = MarineNavEnv()
    scenario = still_scenario(initial_speed=2.0, goal=(3.0, 0.0), obstacles=(Obstacle(2.0, 1.5, 1.0),))
    env.reset(options={"scenario": scenario})
    _, reward, terminated, _, info = env.step(7)
    assert terminated and info["outcome"] == "collision"
    assert reward == pytest.approx(-1.0 + 2.0 - 50.0)


def test_collision_with_any_obstacle_not_only_nearest_centre():
    # the original tests only the obstacle with the nearest centre (here the small one) and misses the overlap
    env = MarineNavEnv()
    scenario = still_scenario(start=(1.9, 0.0), obstacles=(Obstacle(0.0, 0.0, 1.0), Obstacle(4.5, 0.0, 3.0)))
    env.reset(options={"scenario": scenario})
    _, _, terminated, _, info = env.step(1)  # stays at rest
    assert terminated and info["outcome"] == "collision"


def test_truncation_at_max_episode_steps():
    env = MarineNavEnv(max_episode_steps=5)
    env.reset(options={"scenario": still_scenario()})
    for step in range(1, 5):
        _, reward, terminated, truncated, info = env.step(1)
        assert (terminated, truncated, info["outcome"], reward) == (False, False, "running", -1.0), step
    _, reward, terminated, truncated, info = env.step(1)
    assert (terminated, truncated, info["outcome"], reward) == (False, True, "timeout", -1.0)


def test_substep_collision_option_catches_tunnelling():
    # at 2 m/s the robot passes within 0.8 m of a small obstacle mid-action and is clear again at the end
    scenario = still_scenario(initial_speed=2.0, obstacles=(Obstacle(1.0, 0.8, 0.05),))
    default = MarineNavEnv()
    default.reset(options={"scenario": scenario})
    _, _, terminated, _, info = default.step(7)
    assert not terminated and info["outcome"] == "running"
    assert any(math.dist(p, (1.0, 0.8)) <= 0.85 for p in default.last_substep_positions)

    strict = MarineNavEnv(check_collision_every_substep=True)
    strict.reset(options={"scenario": scenario})
    _, reward, terminated, _, info = strict.step(7)
    assert terminated and info["outcome"] == "collision" and reward < -45.0
    assert len(strict.last_substep_positions) < 10  # stopped where it hit


def test_observation_frame():
    # goal straight ahead, 10 m; robot heading pi/2
    env = MarineNavEnv()
    env.reset(options={"scenario": still_scenario(goal=(0.0, 10.0), initial_heading=math.pi / 2, initial_speed=1.5)})
    obs = env.observe(np.float64)
    np.testing.assert_allclose(obs[0:2], [1.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(obs[2:4], [10.0, 0.0], atol=1e-12)
    assert np.all(obs[4:] == 0.0)


def test_sonar_sees_obstacle_ahead_and_reports_nearest_distance():
    env = MarineNavEnv()
    env.reset(options={"scenario": still_scenario(obstacles=(Obstacle(6.0, 0.0, 1.0),))})
    obs = env.observe(np.float64)
    np.testing.assert_allclose(obs[4 + 2 * 5 : 4 + 2 * 5 + 2], [5.0, 0.0], atol=1e-12)  # middle beam
    _, info = env.reset(options={"scenario": still_scenario(obstacles=(Obstacle(6.0, 0.0, 1.0),))})
    assert info["nearest_obstacle_distance"] == pytest.approx(5.0)
    _, info = env.reset(options={"scenario": still_scenario()})
    assert info["nearest_obstacle_distance"] == math.inf


def test_flow_pushes_robot():
    core = VortexCore(0.0, 5.0, clockwise=True, gamma=2 * math.pi * 0.5 * 8.0)
    env = MarineNavEnv()
    env.reset(options={"scenario": still_scenario(cores=(core,))})
    state = env.robot_state
    # below the centre of a clockwise vortex the current runs towards -x
    assert state.velocity_x < 0.0 and abs(state.velocity_y) < 1e-12
    assert state.velocity_x == pytest.approx(-(2 * math.pi * 0.5 * 8.0) / (2 * math.pi * 5.0))


def test_actions_accepted_as_numpy_and_rejected_out_of_range():
    env = MarineNavEnv()
    env.reset(seed=0)
    env.step(np.int64(3))
    env.step(np.array(2))
    env.step(np.array([5]))
    for bad in (9, -1, 2.5, "a"):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        MarineNavEnv().step(0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"num_cores": -1}, "num_cores=-1"),
        ({"num_obstacles": -2}, "num_obstacles=-2"),
        ({"num_cores": 2.5}, "num_cores=2.5"),
        ({"num_beams": 0}, "num_beams=0"),
        ({"width": 8.0}, "width=8.0"),
        ({"height": 30.0, "clearance_radius": 40.0}, "height=30.0"),
        ({"min_start_goal_distance": -1.0}, "min_start_goal_distance"),
        ({"core_radius": 0.0}, "core_radius=0.0"),
        ({"core_edge_speed_range": (10.0, 5.0)}, "core_edge_speed_range"),
        ({"obstacle_radius_range": (1.0,)}, "obstacle_radius_range"),
        ({"dt": 0.0}, "dt=0.0"),
        ({"n_substeps": 0}, "n_substeps=0"),
        ({"max_speed": -2.0}, "max_speed=-2.0"),
        ({"accelerations": (-0.4, 0.0)}, "accelerations"),
        ({"angular_velocities": ()}, "angular_velocities"),
        ({"sonar_range": 0.0}, "sonar_range=0.0"),
        ({"sonar_angle": 7.0}, "sonar_angle=7.0"),
        ({"max_episode_steps": 0}, "max_episode_steps=0"),
        ({"goal_radius": float("nan")}, "goal_radius=nan"),
        ({"render_mode": "human"}, "render_mode='human'"),
        ({"check_collision_every_substep": "yes"}, "check_collision_every_substep"),
        ({"velocity_bound": 1.0}, "velocity_bound=1.0"),
    ],
)
def test_invalid_arguments_raise_value_error_naming_them(kwargs, match):
    with pytest.raises(ValueError, match=match.replace("(", r"\(").replace(")", r"\)")):
        MarineNavEnv(**kwargs)


def test_zero_cores_and_obstacles_allowed():
    env = MarineNavEnv(num_cores=0, num_obstacles=0)
    _, info = env.reset(seed=5)
    assert info["scenario"].cores == () and info["scenario"].obstacles == ()
    assert env.flow_at(10.0, 10.0) == (0.0, 0.0)


def test_registered_presets():
    paper = gym.make("usv_nav/MarineNav-v0")
    original = gym.make("usv_nav/MarineNavOriginal-v0")
    assert (paper.unwrapped.num_cores, paper.unwrapped.num_obstacles, paper.unwrapped.min_start_goal_distance) == (4, 6, 30.0)
    assert (original.unwrapped.num_cores, original.unwrapped.num_obstacles) == (8, 5)
    assert original.unwrapped.min_start_goal_distance == 25.0
    _, info = original.reset(seed=0)
    assert len(info["scenario"].cores) <= 8
    custom = gym.make("usv_nav/MarineNav-v0", num_obstacles=2, check_collision_every_substep=True)
    assert custom.unwrapped.num_obstacles == 2 and custom.unwrapped.check_collision_every_substep


def test_gymnasium_env_checker_passes():
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker reports problems as warnings: none allowed, except
        # that the goal entries are unbounded by design (the goal can be anywhere relative to the robot)
        warnings.filterwarnings("ignore", message=r".*Box observation space (minimum|maximum) value is .?infinity")
        check_env(MarineNavEnv(), skip_render_check=True)
        check_env(gym.make("usv_nav/MarineNav-v0", render_mode="rgb_array").unwrapped)


def test_stable_baselines3_env_checker_passes():
    sb3_env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=r".*Box observation space (minimum|maximum) value is .?infinity")
        sb3_env_checker.check_env(MarineNavEnv(), warn=True)


def test_importing_usv_nav_does_not_import_torch_or_sb3():
    code = (
        "import sys, usv_nav, usv_nav.env, usv_nav.scenario, usv_nav.core\n"
        "import gymnasium as gym\n"
        "env = gym.make('usv_nav/MarineNav-v0'); env.reset(seed=0); env.step(0)\n"
        "bad = [m for m in ('torch', 'stable_baselines3', 'sb3_contrib', 'sb3_driqn') if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "", f"usv_nav imported {result.stdout.strip()}"


def test_package_exports():
    for name in ("MarineNavEnv", "Scenario", "make_eval_suite", "load_scenarios", "save_scenarios", "plot_scenario"):
        assert hasattr(usv_nav, name), name


def test_benchmark_script_writes_its_json(tmp_path):
    """benchmarks/bench_env.py runs end to end (tiny sizes; the numbers themselves are not asserted)."""
    import importlib.util
    import json
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_env.py"
    spec = importlib.util.spec_from_file_location("bench_env", script)
    bench_env = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench_env)
    output = tmp_path / "bench.json"
    bench_env.main(["--output", str(output), "--repeats", "2", "--steps", "30", "--resets", "5", "--variant-states", "5"])
    results = json.loads(output.read_text())
    assert set(results["steps_per_second"]) == {"raw_env", "gym_make", "raw_env_numpy_variant"}
    assert results["steps_per_second"]["raw_env"]["median"] > 0 and results["reset_ms"]["median"] > 0
    assert "load_average_before" in results["conditions"]


def test_substep_collision_option_changes_nothing_without_collision():
    # no obstacles: the sub-step checks never fire, and the physics must be the same bit for bit
    default = MarineNavEnv(num_obstacles=0)
    strict = MarineNavEnv(num_obstacles=0, check_collision_every_substep=True)
    default.reset(seed=9)
    strict.reset(seed=9)
    for action in [7, 7, 8, 6, 4, 5, 3, 1, 0, 2] * 3:
        first, second = default.step(action), strict.step(action)
        assert default.robot_state == strict.robot_state
        assert default.last_substep_positions == strict.last_substep_positions
        np.testing.assert_array_equal(first[0], second[0])
        assert first[1:4] == second[1:4]

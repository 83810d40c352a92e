"""Property tests (hypothesis) of MarineNavEnv over random seeds and configurations.

Kept cheap: few examples and short episodes (the whole file runs in a few seconds).
"""

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from usv_nav import MarineNavEnv

OUTCOMES = {"running", "success", "collision", "timeout"}

configurations = st.fixed_dictionaries(
    {
        "num_cores": st.integers(0, 8),
        "num_obstacles": st.integers(0, 10),
        "min_start_goal_distance": st.floats(0.0, 40.0),
        "num_beams": st.integers(1, 15),
        "sonar_range": st.floats(1.0, 20.0),
        "check_collision_every_substep": st.booleans(),
        "max_episode_steps": st.integers(1, 40),
    }
)
PROPERTY_SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def run_episode(config: dict, seed: int, n_steps: int = 40) -> list:
    env = MarineNavEnv(**config)
    obs, info = env.reset(seed=seed)
    actions = np.random.default_rng(seed).integers(0, env.action_space.n, n_steps)
    record = [(obs.tobytes(), info["outcome"], info["state"])]
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(int(action))
        record.append((obs.tobytes(), reward, terminated, truncated, info["outcome"], info["energy"], info["state"]))
        if terminated or truncated:
            break
    return record


@PROPERTY_SETTINGS
@given(config=configurations, seed=st.integers(0, 2**31 - 1))
def test_observations_finite_inside_space_and_info_valid(config, seed):
    env = MarineNavEnv(**config)
    obs, info = env.reset(seed=seed)
    assert env.observation_space.contains(obs) and np.all(np.isfinite(obs))
    rng = np.random.default_rng(seed)
    for step in range(1, config["max_episode_steps"] + 1):
        obs, reward, terminated, truncated, info = env.step(int(rng.integers(0, 9)))
        assert obs.dtype == np.float32 and obs.shape == (4 + 2 * config["num_beams"],)
        assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
        assert math.isfinite(reward)
        assert info["energy"] in (0.0, 1.0, 2.0)
        assert info["outcome"] in OUTCOMES
        assert terminated == (info["outcome"] in ("success", "collision"))
        assert truncated == (info["outcome"] == "timeout")
        state = info["state"]
        assert 0.0 <= state["theta"] < 2 * math.pi and 0.0 <= state["speed"] <= 2.0
        assert info["distance_to_goal"] >= 0.0 and info["nearest_obstacle_distance"] >= 0.0
        sonar = obs[env.observation_channels["sonar"]].reshape(-1, 2)
        lengths = np.hypot(sonar[:, 0], sonar[:, 1])
        assert np.all(lengths <= config["sonar_range"] * (1 + 1e-6))
        seen = lengths[lengths > 0]
        if seen.size:
            assert abs(info["nearest_obstacle_distance"] - seen.min()) < 1e-4
        if terminated or truncated:
            assert step <= config["max_episode_steps"]
            break
    else:
        raise AssertionError("the time limit must end the episode")


@PROPERTY_SETTINGS
@given(config=configurations, seed=st.integers(0, 2**31 - 1))
def test_same_seed_same_episode(config, seed):
    assert run_episode(config, seed) == run_episode(config, seed)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_generated_scenarios_respect_counts_and_distance(seed):
    env = MarineNavEnv()
    _, info = env.reset(seed=seed)
    scenario = info["scenario"]
    assert len(scenario.cores) <= 4 and len(scenario.obstacles) <= 6
    assert math.dist(scenario.start, scenario.goal) > 30.0
    # start is clear of every obstacle: the episode never begins in collision
    assert all(math.dist(scenario.start, (o.x, o.y)) >= o.radius + 10.0 for o in scenario.obstacles)

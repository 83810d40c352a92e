"""APF and Bug planners: the actions recorded from the original code, SB3-style predict, reaching a free goal."""

import json
import math

import numpy as np
import pytest
from usv_nav.planners import APFPlanner, BugPlanner, make_planner, wrap_to_pi


@pytest.fixture(scope="module")
def policy_cases(lin2023):
    return json.loads((lin2023 / "golden_unit_cases.json").read_text())["policies"]


@pytest.fixture(scope="module")
def golden_apf_steps(lin2023):
    """(observation before the step, recorded APF action) over every step of the golden trajectories."""
    scenarios = json.loads((lin2023 / "golden_trajectories.json").read_text())["scenarios"]
    pairs = []
    for scenario in scenarios.values():
        observation = scenario["initial"]["obs"]
        for step in scenario["steps"]:
            pairs.append((observation, step["action"]))
            observation = step["obs"]
    return pairs


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_unit_cases_match_the_original_actions(policy_cases, dtype):
    apf, bug = APFPlanner(), BugPlanner()
    observations = np.array([case["obs"] for case in policy_cases], dtype=dtype)
    apf_actions, _ = apf.predict(observations)
    bug_actions, _ = bug.predict(observations)
    np.testing.assert_array_equal(apf_actions, [case["APF"] for case in policy_cases])
    np.testing.assert_array_equal(bug_actions, [case["BA"] for case in policy_cases])


def test_apf_reproduces_every_step_of_the_golden_trajectories(golden_apf_steps):
    observations = np.array([observation for observation, _ in golden_apf_steps])
    recorded = np.array([action for _, action in golden_apf_steps])
    assert len(recorded) > 700
    actions, _ = APFPlanner().predict(observations)
    np.testing.assert_array_equal(actions, recorded)


def test_predict_single_and_batched_shapes_and_state_passthrough(policy_cases):
    planner = BugPlanner()
    single, state = planner.predict(np.array(policy_cases[0]["obs"]), state="kept", episode_start=np.array([True]))
    assert single.shape == () and state == "kept"
    batch, _ = planner.predict(np.array([case["obs"] for case in policy_cases[:5]]))
    assert batch.shape == (5,) and batch.dtype == np.int64
    assert int(single) == int(batch[0])
    assert planner.action_space.n == 9 and planner.observation_space.shape == (26,)


def test_predict_rejects_wrong_shapes():
    planner = APFPlanner()
    with pytest.raises(ValueError, match="neither one observation"):
        planner.predict(np.zeros(25))
    with pytest.raises(ValueError, match="neither one observation"):
        planner.predict(np.zeros((2, 3, 26)))
    with pytest.raises(ValueError, match="does not match"):
        planner.act(np.zeros(10))


def test_constructor_validation_and_factory():
    with pytest.raises(ValueError, match="mass"):
        APFPlanner(mass=0.0)
    with pytest.raises(ValueError, match="follow_distance"):
        BugPlanner(follow_distance=-1.0)
    with pytest.raises(ValueError, match="positive value"):
        APFPlanner(accelerations=(-0.4, 0.0))
    with pytest.raises(ValueError, match="choose 'apf' or 'bug'"):
        make_planner("rrt")
    assert isinstance(make_planner("BA"), BugPlanner)


def test_forced_acceleration_when_slow_and_goal_straight_ahead():
    observation = np.zeros(26)
    observation[0:2] = (0.5, 0.0)  # slow, heading along x
    observation[2:4] = (20.0, 0.0)  # goal straight ahead
    for planner in (APFPlanner(), BugPlanner()):
        action = int(planner.predict(observation)[0])
        assert action == 3 * 2 + 1, f"{planner!r} should accelerate straight on, got {action}"


def test_apf_turns_away_from_an_obstacle_in_front():
    observation = np.zeros(26)
    observation[0:2] = (1.5, 0.0)
    observation[2:4] = (30.0, 0.0)
    # reflections slightly left of the heading, 3 m away: the repulsion pushes to the right (negative w)
    observation[4 + 2 * 5 : 4 + 2 * 7] = (3.0, 0.2, 3.0, 0.8)
    action = int(APFPlanner().predict(observation)[0])
    assert action % 3 == 0, f"expected a right turn (w = -pi/6), got action {action}"


def test_bug_wall_fit_geometric():
    fit_wall = BugPlanner(wall_fit="geometric").fit_wall
    tangent, distance = fit_wall(np.array([[3.0, 4.0]]))
    assert distance == pytest.approx(5.0) and np.dot(tangent, [3.0, 4.0]) == pytest.approx(0.0)
    tangent, distance = fit_wall(np.array([[2.0, -1.0], [2.0, 1.0]]))
    assert distance == pytest.approx(2.0) and tangent[0] == pytest.approx(0.0)


def test_bug_wall_fit_original_one_and_two_points():
    fit_wall = BugPlanner().fit_wall  # the original code uses the regression rows (x, 1) for 1 and 2 points
    tangent, distance = fit_wall(np.array([[3.0, 4.0]]))
    np.testing.assert_allclose(tangent, [-1.0, 3.0])
    assert distance == pytest.approx(math.hypot(3.0, 1.0))
    tangent, distance = fit_wall(np.array([[2.0, -1.0], [5.0, 1.0]]))
    np.testing.assert_allclose(tangent, [3.0, 0.0])
    assert distance == pytest.approx(1.0)
    tangent, distance = fit_wall(np.array([[2.0, -1.0], [2.0, 1.0]]))
    assert math.isnan(distance) and not np.any(tangent)


@pytest.mark.parametrize("wall_fit", ["original", "geometric"])
def test_bug_wall_fit_regression(wall_fit):
    fit_wall = BugPlanner(wall_fit=wall_fit).fit_wall
    points = np.array([[1.0, 3.0], [2.0, 3.5], [3.0, 4.0], [4.0, 4.5]])  # y = 0.5 x + 2.5
    tangent, distance = fit_wall(points)
    assert tangent[1] / tangent[0] == pytest.approx(0.5)
    assert distance == pytest.approx(2.5 / math.hypot(1.0, 0.5))
    tangent, distance = fit_wall(np.array([[4.0, -1.0], [4.0, 0.0], [4.0, 1.0]]))
    np.testing.assert_allclose(tangent, [0.0, 1.0])
    assert distance == pytest.approx(4.0)
    with pytest.raises(ValueError, match="wall_fit"):
        BugPlanner(wall_fit="spline")


def test_wrap_to_pi_range():
    assert wrap_to_pi(math.pi) == pytest.approx(-math.pi)
    assert wrap_to_pi(-math.pi) == -math.pi
    assert wrap_to_pi(7.0) == pytest.approx(7.0 - 2 * math.pi)


@pytest.mark.parametrize("planner_class", [APFPlanner, BugPlanner])
@pytest.mark.parametrize("initial_heading", [0.0, 2.0, 4.0])
def test_planners_reach_the_goal_without_obstacles_and_currents(planner_class, initial_heading):
    from usv_nav.env import MarineNavEnv
    from usv_nav.scenario import Scenario

    scenario = Scenario(start=(5.0, 5.0), goal=(42.0, 38.0), initial_heading=initial_heading, initial_speed=0.0)
    env = MarineNavEnv()
    planner = planner_class()
    observation, info = env.reset(seed=0, options={"scenario": scenario})
    for _ in range(200):
        action, _ = planner.predict(observation)
        observation, _, terminated, truncated, info = env.step(int(action))
        if terminated or truncated:
            break
    assert info["outcome"] == "success"


def original_outcomes(lin2023):
    scenarios = json.loads((lin2023 / "eval_config.json").read_text())
    outcomes = json.loads((lin2023 / "eval_config_outcomes.json").read_text())
    return scenarios, outcomes


@pytest.mark.parametrize("planner_name", ["APF", "BA"])
def test_planners_reproduce_the_recorded_outcomes_of_the_original_simulator(lin2023, planner_name):
    """Outcome, length and energy of every one of the 30 eval_config scenarios, run in our simulator."""
    from usv_nav.env import MarineNavEnv

    from sb3_driqn.navigation.metrics import normalize_outcome

    scenarios, outcomes = original_outcomes(lin2023)
    planner = APFPlanner() if planner_name == "APF" else BugPlanner()
    env = MarineNavEnv(velocity_bound=100.0)  # some recorded scenarios have up to 8 cores
    mismatches = []
    for name, entry in scenarios.items():
        observation, info = env.reset(options={"scenario": entry})
        length, energy = 0, 0.0
        while True:
            action, _ = planner.predict(observation)
            observation, _, terminated, truncated, info = env.step(int(action))
            length, energy = length + 1, energy + info["energy"]
            if terminated or truncated:
                break
        recorded = outcomes[planner_name][name]
        ours = (info["outcome"], length, energy)
        if ours != (normalize_outcome(recorded["outcome"]), recorded["length"], recorded["energy"]):
            mismatches.append((name, ours, recorded))
    assert mismatches == []


@pytest.mark.parametrize("planner_name", ["APF", "BA"])
def test_planners_reproduce_the_original_outcomes_on_200_random_scenarios(lin2023, planner_name):
    """Every outcome, the total steps, average time and energy of the original code on random200_scenarios.json."""
    from sb3_driqn.navigation.evaluation import evaluate_navigation

    scenarios = list(json.loads((lin2023 / "random200_scenarios.json").read_text()).values())
    recorded = json.loads((lin2023 / "summary_random200.json").read_text())[f"{planner_name}|0.0"]
    planner = APFPlanner() if planner_name == "APF" else BugPlanner()
    result = evaluate_navigation(planner, scenarios, env_kwargs={"velocity_bound": 100.0})
    codes = {"success": "r", "collision": "c", "timeout": "t"}
    assert [codes[episode.outcome] for episode in result.episodes] == recorded["outcomes"]
    assert sum(episode.length for episode in result.episodes) == recorded["total_steps"]
    assert result.summary["SR"] == pytest.approx(recorded["success"])
    assert result.summary["AT"] == pytest.approx(recorded["avg_time"])
    assert result.summary["AE"] == pytest.approx(recorded["avg_energy"])


def test_apf_influence_cutoff_only_changes_reflections_beyond_d0():
    goal = np.array([20.0, 5.0])
    far = np.array([[12.0, 3.0]])  # beyond the influence distance: only possible under noise
    near = np.array([[4.0, 1.0]])
    original, textbook = APFPlanner(), APFPlanner(cutoff_at_influence_distance=True)
    np.testing.assert_allclose(textbook.total_force(goal, far), textbook.total_force(goal, np.zeros((0, 2))))
    assert not np.allclose(original.total_force(goal, far), original.total_force(goal, np.zeros((0, 2))))
    np.testing.assert_array_equal(original.total_force(goal, near), textbook.total_force(goal, near))

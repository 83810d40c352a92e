"""Fuzzing (hypothesis) of what the other property tests leave out.

``tests/envs/test_env_properties.py`` draws valid simulator configurations, ``tests/envs/test_noise.py`` fuzzes the
noise mixture's configurations and actions, ``tests/common/test_qp.py`` checks the QP on finite problems. Here:
simulator arguments outside their ranges and of wrong types, actions of every form, scenarios given to ``reset``,
each noise condition used alone with odd levels and channels, and the simplex QP on gradients and losses with NaN,
infinities, huge and tiny entries. The promise checked everywhere: nothing raises except the documented
``ValueError`` s, and nothing returned is NaN.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from usv_nav import MarineNavEnv
from usv_nav.noise import NOISE_CONDITIONS
from usv_nav.scenario import ScenarioError

from sb3_driqn.common.qp import QP_BACKENDS, SimplexQPSolver

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

odd_numbers = st.sampled_from([0, -1, -0.5, 1e-9, 1e6, float("nan"), float("inf"), -float("inf"), True, "3", None, [1]])


def number(low: float, high: float) -> st.SearchStrategy:
    """Mostly a valid number in [low, high], sometimes an odd value."""
    return st.one_of(st.floats(low, high), st.floats(low, high), st.floats(low, high), odd_numbers)


def count(low: int, high: int) -> st.SearchStrategy:
    return st.one_of(st.integers(low, high), st.integers(low, high), st.integers(low, high), odd_numbers)


def pair(low: float, high: float) -> st.SearchStrategy:
    return st.one_of(st.tuples(st.floats(low, high), st.floats(low, high)), odd_numbers)


environment_arguments = st.fixed_dictionaries(
    {},
    optional={
        "num_cores": count(0, 8),
        "num_obstacles": count(0, 10),
        "min_start_goal_distance": number(0.0, 60.0),
        "width": number(20.0, 200.0),
        "height": number(20.0, 200.0),
        "core_radius": number(0.01, 3.0),
        "core_edge_speed_range": pair(0.1, 20.0),
        "obstacle_radius_range": pair(0.1, 5.0),
        "clearance_radius": number(0.0, 30.0),
        "goal_radius": number(0.01, 10.0),
        "robot_radius": number(0.0, 3.0),
        "max_speed": number(0.01, 10.0),
        "accelerations": st.one_of(st.lists(st.floats(-2.0, 2.0), min_size=0, max_size=4), odd_numbers),
        "angular_velocities": st.one_of(st.lists(st.floats(-2.0, 2.0), min_size=0, max_size=4), odd_numbers),
        "dt": number(1e-3, 1.0),
        "n_substeps": count(1, 20),
        "num_beams": count(1, 20),
        "sonar_angle": number(0.01, 2 * math.pi),
        "sonar_range": number(0.1, 30.0),
        "max_episode_steps": count(1, 30),
        "check_collision_every_substep": st.one_of(st.booleans(), odd_numbers),
        "velocity_bound": st.one_of(st.none(), number(0.0, 100.0)),
        "render_mode": st.sampled_from([None, None, "rgb_array", "human_with_sound"]),
    },
)


def assert_valid_step(env: MarineNavEnv, observation: np.ndarray, reward: float = 0.0) -> None:
    assert observation.dtype == np.float32 and not np.isnan(observation).any()
    assert env.observation_space.contains(observation)
    assert math.isfinite(reward)


@FUZZ
@given(arguments=environment_arguments, seed=st.integers(0, 2**32 - 1), actions=st.lists(st.integers(0, 80), max_size=15))
def test_simulator_arguments_are_accepted_or_refused_with_value_error(arguments, seed, actions):
    try:
        env = MarineNavEnv(**arguments)
    except ValueError as error:
        assert str(error).split("=")[0].split("[")[0] in arguments or "must be" in str(error)
        event("refused")
        return
    event("built")
    observation, info = env.reset(seed=seed)
    assert_valid_step(env, observation)
    for action in actions:
        observation, reward, terminated, truncated, info = env.step(action % env.action_space.n)
        assert_valid_step(env, observation, reward)
        assert math.isfinite(info["distance_to_goal"]) and math.isfinite(info["energy"])
        if terminated or truncated:
            observation, info = env.reset()


actions_of_every_form = st.one_of(
    st.integers(-3, 12),
    st.integers(0, 8).map(np.int64),
    st.integers(0, 8).map(lambda a: np.array([a])),
    st.integers(0, 8).map(lambda a: np.array([[a]], dtype=np.int32)),
    st.integers(0, 8).map(lambda a: np.array([a, a])),
    st.floats(-1.0, 9.0),
    st.sampled_from([True, None, "4", 4.0, np.float32(4.0), [4], np.array([], dtype=np.int64)]),
)


@FUZZ
@given(action=actions_of_every_form)
def test_actions_of_every_form_step_or_give_value_error(action):
    env = MarineNavEnv(max_episode_steps=5)
    env.reset(seed=0)
    try:
        observation, reward, *_ = env.step(action)
    except ValueError as error:
        assert "action=" in str(error)
        event("refused")
        return
    event("stepped")
    assert_valid_step(env, observation, reward)


odd_values = st.sampled_from([float("nan"), float("inf"), 1e300, -1.0, "a", None, [1.0], [1, 2, 3], True])
inside = st.floats(0.0, 50.0)


@st.composite
def scenarios(draw):
    """A valid scenario dict (our JSON format), then, half of the time, one field replaced by an odd value."""
    scenario = {
        "start": [draw(inside), draw(inside)],
        "goal": [draw(inside), draw(inside)],
        "cores": [
            {"x": draw(inside), "y": draw(inside), "clockwise": draw(st.booleans()), "gamma": draw(st.floats(0.1, 40.0))}
            for _ in range(draw(st.integers(0, 3)))
        ],
        "obstacles": [
            {"x": draw(inside), "y": draw(inside), "radius": draw(st.floats(0.1, 4.0))} for _ in range(draw(st.integers(0, 3)))
        ],
        "initial_heading": draw(st.floats(-10.0, 10.0)),
        "initial_speed": draw(st.floats(0.0, 2.0)),
    }
    if draw(st.booleans()):
        paths = [("start",), ("goal",), ("cores",), ("obstacles",), ("initial_heading",), ("initial_speed",), ("parameters",)]
        paths += [("cores", index, key) for index in range(len(scenario["cores"])) for key in ("x", "y", "clockwise", "gamma")]
        paths += [("obstacles", index, key) for index in range(len(scenario["obstacles"])) for key in ("x", "y", "radius")]
        path = draw(st.sampled_from(paths))
        target = scenario
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = draw(odd_values)
    return scenario


@FUZZ
@given(scenario=scenarios(), actions=st.lists(st.integers(0, 8), max_size=10))
def test_scenarios_given_to_reset_run_or_give_value_error(scenario, actions):
    env = MarineNavEnv(max_episode_steps=10)
    try:
        observation, info = env.reset(seed=1, options={"scenario": scenario})
    except ValueError as error:  # ScenarioError is a ValueError
        assert isinstance(error, ScenarioError) or "scenario" in str(error)
        event("refused")
        return
    event("ran")
    # no containment check: a scenario may stack cores whose flow exceeds the velocity bound of the space
    assert observation.dtype == np.float32 and not np.isnan(observation).any()
    for action in actions:
        observation, reward, terminated, truncated, info = env.step(action)
        assert not np.isnan(observation).any() and math.isfinite(reward) and math.isfinite(info["distance_to_goal"])
        if terminated or truncated:
            break


levels = st.one_of(st.floats(0.0, 2.0), st.floats(0.0, 1e4), odd_numbers)
channel_choices = st.one_of(
    st.none(), st.lists(st.sampled_from(["velocity", "goal", "sonar", "lidar"]), max_size=3), st.just("sonar")
)


@FUZZ
@given(
    condition=st.sampled_from(sorted(NOISE_CONDITIONS)),
    level=levels,
    channels=channel_choices,
    corrupt_empty_beams=st.one_of(st.booleans(), st.just("no")),
    num_beams=st.integers(1, 12),
    seed=st.integers(0, 2**32 - 1),
    actions=st.lists(st.integers(0, 8), min_size=1, max_size=10),
)
def test_each_noise_condition_alone(condition, level, channels, corrupt_empty_beams, num_beams, seed, actions):
    wrapper = NOISE_CONDITIONS[condition]
    try:
        env = wrapper(
            MarineNavEnv(num_beams=num_beams, max_episode_steps=8),
            level=level,
            channels=channels,
            corrupt_empty_beams=corrupt_empty_beams,
        )
    except ValueError as error:
        assert any(word in str(error) for word in ("level", "channel", "corrupt_empty_beams", "sonar", "bounded"))
        event("refused")
        return
    event("built")
    observation, _ = env.reset(seed=seed)
    for action in actions:
        assert observation.dtype == np.float32 and not np.isnan(observation).any()
        assert env.observation_space.contains(observation)
        observation, reward, terminated, truncated, _ = env.step(action)
        assert math.isfinite(reward)
        if terminated or truncated:
            observation, _ = env.reset()


entries = st.one_of(
    st.floats(-10.0, 10.0),
    st.floats(-10.0, 10.0),
    st.floats(-10.0, 10.0),
    st.sampled_from([0.0, 1e-300, -1e-300, 1e150, -1e150, 1e200, float("nan"), float("inf"), -float("inf")]),
)


@st.composite
def qp_problems(draw):
    n_groups = draw(st.integers(1, 12))
    dimension = draw(st.integers(1, 10))
    gradients = np.array(draw(st.lists(entries, min_size=n_groups * dimension, max_size=n_groups * dimension)))
    gradients = gradients.reshape(n_groups, dimension) * draw(st.sampled_from([1.0, 1e-8, 1e8]))
    losses = np.array(draw(st.lists(entries, min_size=n_groups, max_size=n_groups)))
    active = draw(st.one_of(st.none(), st.lists(st.booleans(), min_size=n_groups, max_size=n_groups)))
    return gradients, losses, active


@pytest.mark.parametrize("backend", QP_BACKENDS)
@FUZZ
@given(problem=qp_problems(), as_tensor=st.booleans())
def test_qp_never_raises_and_gives_simplex_weights(backend, problem, as_tensor):
    gradients, losses, active = problem
    solver = SimplexQPSolver(backend, warn=False)
    with np.errstate(all="ignore"):
        given_gradients = th.as_tensor(gradients) if as_tensor else gradients
        result = solver.solve(given_gradients, losses, active=active)
    weights = result.weights
    assert weights.shape == (len(losses),) and np.all(np.isfinite(weights)) and np.all(weights >= 0)
    usable = np.isfinite(losses) & np.all(np.isfinite(gradients), axis=1)
    usable &= np.isfinite(np.einsum("ij,ij->i", gradients, gradients))  # |g_j|^2 must not overflow
    if active is not None:
        usable &= np.asarray(active)
    if usable.any():
        assert weights.sum() == pytest.approx(1.0, abs=1e-9)
        assert np.all(weights[~usable] == 0)
        direction = result.direction.numpy() if as_tensor else result.direction
        assert not np.isnan(direction).any()
    else:
        assert result.status == "no_valid_groups" and np.all(weights == 0)

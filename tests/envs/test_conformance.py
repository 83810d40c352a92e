"""Conformance with the original simulator (Lin et al. 2023), on the data recorded from it.

``../shared/reference/lin2023/`` (see its README) holds golden APF trajectories on 10 evaluation
scenarios, hand-made unit cases, and the original evaluation scenarios. Replaying the recorded actions
reproduces every recorded number: positions, headings, speeds, velocities, sub-step positions, rewards
and energies bit for bit, the velocity/goal observations to 1e-12 (the original rotates with a BLAS
matrix product) and the sonar to 1e-9, except three near-vertical beams where the original's
``tan``-based intersection is off by up to 1.9e-8 (see
``test_golden_sonar_differences_are_the_originals_rounding``). Where METHOD section 1 says we differ on
purpose (sonar ``break`` quirk, nearest-centre collision test, NaN at a core centre, time limit), the
tests check our behaviour and say why.
"""

import json
import math
from decimal import Decimal, getcontext

import numpy as np
import pytest
from usv_nav import MarineNavEnv, Obstacle, Scenario, VortexCore, load_scenarios
from usv_nav.core import collides, flow_velocity

ORIGINAL_OUTCOME = {"normal": "running", "reach goal": "success", "collision": "collision", "too long episode": "timeout"}
SONAR_TOLERANCE = 1e-8
OBSERVATION_TOLERANCE = 1e-12  # velocity and goal entries


@pytest.fixture(scope="module")
def golden(lin2023):
    return json.loads((lin2023 / "golden_trajectories.json").read_text())


@pytest.fixture(scope="module")
def unit_cases(lin2023):
    return json.loads((lin2023 / "golden_unit_cases.json").read_text())


def unit_case_scenario(setup: dict) -> Scenario:
    """The unit cases' setting: robot at (x, y) = (0, 0) unless given, goal (100, 100), speed 0 unless given."""
    return Scenario(
        start=(setup.get("x", 0.0), setup.get("y", 0.0)),
        goal=(100.0, 100.0),
        initial_heading=setup.get("theta", 0.0),
        initial_speed=setup.get("speed", 0.0),
        cores=tuple(VortexCore(x, y, bool(cw), gamma) for x, y, cw, gamma in setup.get("cores", [])),
        obstacles=tuple(Obstacle(x, y, r) for x, y, r in setup.get("obstacles", [])),
    )


def assert_observation_matches(observed64: np.ndarray, observed32: np.ndarray, recorded: list, where: str) -> None:
    recorded = np.asarray(recorded, dtype=np.float64)
    np.testing.assert_allclose(observed64[:4], recorded[:4], rtol=0, atol=OBSERVATION_TOLERANCE, err_msg=where)
    np.testing.assert_allclose(observed64[4:], recorded[4:], rtol=0, atol=SONAR_TOLERANCE * 3, err_msg=where)
    # what the env returns: the same values at float32 precision
    np.testing.assert_allclose(observed32, recorded.astype(np.float32), rtol=2**-23, atol=1e-7, err_msg=where)


# ----------------------------------------------------------------------------------------------------
# golden trajectories
# ----------------------------------------------------------------------------------------------------


def test_golden_trajectories_replay_exactly(golden):
    env = MarineNavEnv()
    checked_steps = 0
    for name, record in golden["scenarios"].items():
        obs, info = env.reset(options={"scenario": record["config"]})
        initial = record["initial"]
        state = env.robot_state
        assert (state.x, state.y, state.theta, state.speed) == (initial["x"], initial["y"], initial["theta"], initial["speed"])
        assert [state.velocity_x, state.velocity_y] == initial["velocity"], name
        assert_observation_matches(env.observe(np.float64), obs, initial["obs"], f"{name} initial")
        outcome = "running"
        for i, step in enumerate(record["steps"]):
            where = f"{name} step {i}"
            obs, reward, terminated, truncated, info = env.step(step["action"])
            assert env.action_table[step["action"]] == (step["a"], step["w"]), where
            state = env.robot_state
            # bit for bit: the same float operations in the same order as the original
            assert (state.x, state.y, state.theta, state.speed) == (step["x"], step["y"], step["theta"], step["speed"]), where
            assert [state.velocity_x, state.velocity_y] == step["velocity"], where
            assert [list(p) for p in env.last_substep_positions] == step["substeps"], where
            assert reward == step["reward"], where
            assert info["energy"] == step["energy"], where
            assert info["outcome"] == ORIGINAL_OUTCOME[step["info"]], where
            assert (terminated or truncated) == step["done"], where
            assert not truncated, where
            assert_observation_matches(env.observe(np.float64), obs, step["obs"], where)
            assert env.observation_space.contains(obs), where
            outcome = info["outcome"]
            checked_steps += 1
        assert outcome == ORIGINAL_OUTCOME[record["outcome"]] and len(record["steps"]) == record["length"], name
    assert checked_steps == sum(len(r["steps"]) for r in golden["scenarios"].values()) == 769


def test_golden_flow_probes(golden):
    env = MarineNavEnv()
    for name, record in golden["scenarios"].items():
        env.reset(options={"scenario": record["config"]})
        for probe in record["flow_probes"]:
            assert list(env.flow_at(probe["x"], probe["y"])) == probe["v"], (name, probe)


def _exact_beam_distance(x, y, angle, obstacle, sonar_range=10.0):
    """Distance along the beam to the nearer intersection with a circle, in 40-digit decimal arithmetic."""
    getcontext().prec = 40
    ux, uy = Decimal(math.cos(angle)), Decimal(math.sin(angle))
    norm = (ux * ux + uy * uy).sqrt()
    ux, uy = ux / norm, uy / norm
    cx, cy, r = (Decimal(v) for v in obstacle)
    dx, dy = cx - Decimal(x), cy - Decimal(y)
    along = ux * dx + uy * dy
    discriminant = along * along - (dx * dx + dy * dy - r * r)
    if discriminant < 0:
        return None
    t = along - discriminant.sqrt() if along > 0 else along + discriminant.sqrt()
    return t if 0 <= t <= sonar_range else None


def test_golden_sonar_differences_are_the_originals_rounding(golden):
    """Where our sonar and the recorded one differ by more than 1e-9, ours is the exact intersection.

    The original intersects each beam with ``y = tan(angle) (x - x0) + y0``; for a beam just outside
    its 1e-3 rad vertical tolerance tan is about 600 and the quadratic loses digits (errors up to 2e-8
    here). Our ray-circle intersection is compared with a 40-digit computation.
    """
    env = MarineNavEnv()
    larger = 0
    for name, record in golden["scenarios"].items():
        env.reset(options={"scenario": record["config"]})
        for i, step in enumerate(record["steps"]):
            env.step(step["action"])
            ours = env.observe(np.float64)[4:].reshape(-1, 2)
            recorded = np.asarray(step["obs"][4:]).reshape(-1, 2)
            state = env.robot_state
            for beam in np.flatnonzero(np.abs(ours - recorded).max(axis=1) > 1e-9):
                larger += 1
                angle = state.theta + env.beam_angles[beam]
                hits = [_exact_beam_distance(state.x, state.y, angle, o) for o in env.obstacles]
                exact = float(min(h for h in hits if h is not None))
                assert abs(math.hypot(*ours[beam]) - exact) < 1e-12, (name, i, beam)
                assert abs(math.hypot(*recorded[beam]) - exact) > 1e-9, (name, i, beam)
                assert abs(math.cos(angle)) < 0.01, "only near-vertical beams lose digits in the original"
                assert np.abs(ours[beam] - recorded[beam]).max() < 3 * SONAR_TOLERANCE
    assert larger == 3  # steps 73, 75 and 77 of env_2, beam 2 (1.6e-3 rad off vertical)


def test_golden_observations_stay_in_declared_space(golden):
    env = MarineNavEnv()
    for record in golden["scenarios"].values():
        obs, _ = env.reset(options={"scenario": record["config"]})
        assert env.observation_space.contains(obs)


# ----------------------------------------------------------------------------------------------------
# recorded scenarios
# ----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("filename, count", [("eval_config.json", 30), ("random200_scenarios.json", 200)])
def test_recorded_scenarios_load_and_reset_to_recorded_state(lin2023, filename, count):
    raw = json.loads((lin2023 / filename).read_text())
    scenarios = load_scenarios(lin2023 / filename)
    assert len(scenarios) == count and [s.name for s in scenarios] == list(raw)
    env = MarineNavEnv()
    for scenario, (name, entry) in zip(scenarios, raw.items()):
        for source in (scenario, entry):  # a loaded Scenario and the raw original entry
            obs, info = env.reset(options={"scenario": source})
            state = env.robot_state
            assert (state.x, state.y) == tuple(entry["env"]["start"]), name
            assert env.goal == tuple(entry["env"]["goal"]), name
            assert (state.theta, state.speed) == (entry["robot"]["init_theta"], entry["robot"]["init_speed"]), name
            cores = entry["env"]["cores"]
            assert env.cores == [
                (p[0], p[1], bool(cw), g) for p, cw, g in zip(cores["positions"], cores["clockwise"], cores["Gamma"])
            ], name
            obstacles = entry["env"]["obstacles"]
            assert env.obstacles == [(p[0], p[1], r) for p, r in zip(obstacles["positions"], obstacles["r"])], name
            assert env.observation_space.contains(obs), name
            assert info["outcome"] == "running" and info["scenario"].name in (name, None)


def test_recorded_scenario_with_other_physics_is_refused(lin2023):
    entry = json.loads((lin2023 / "eval_config.json").read_text())["env_0"]
    entry["robot"]["dt"] = 0.2
    with pytest.raises(ValueError, match=r"dt=0\.2.*dt=0\.1"):
        MarineNavEnv().reset(options={"scenario": entry})
    MarineNavEnv(dt=0.2).reset(options={"scenario": entry})


# ----------------------------------------------------------------------------------------------------
# unit cases: sonar
# ----------------------------------------------------------------------------------------------------


def test_unit_cases_sonar(unit_cases):
    env = MarineNavEnv()
    cases = unit_cases["sonar"]
    assert len(cases) == 12
    for case in cases:
        name = case["name"]
        obs, info = env.reset(options={"scenario": unit_case_scenario(case["setup"])})
        observed = env.observe(np.float64)
        expected = np.asarray(case["obs"], dtype=np.float64)
        hit_flags = [bool(r[2]) for r in case["reflections_world"]]
        if name.startswith("break_quirk"):
            # The original's loop `break`s at the first farther hit (B at 7 m) and never tests C at 2 m,
            # so it reports A at 4 m. METHOD section 1: we report the NEAREST reflection, C at 2 m.
            assert expected[4 + 10] == 4.0
            expected[4 + 10] = 2.0
        np.testing.assert_allclose(observed[:4], expected[:4], rtol=0, atol=OBSERVATION_TOLERANCE, err_msg=name)
        np.testing.assert_allclose(observed[4:], expected[4:], rtol=0, atol=SONAR_TOLERANCE, err_msg=name)
        beams = observed[4:].reshape(-1, 2)
        assert [bool(np.any(b != 0.0)) for b in beams] == hit_flags, name
        assert env.observation_space.contains(obs), name
        hit_distances = np.hypot(beams[:, 0], beams[:, 1])[np.asarray(hit_flags)]
        expected_nearest = hit_distances.min() if hit_distances.size else math.inf
        assert info["nearest_obstacle_distance"] == pytest.approx(expected_nearest), name


# ----------------------------------------------------------------------------------------------------
# unit cases: flow
# ----------------------------------------------------------------------------------------------------


def test_unit_cases_flow(unit_cases):
    cases = unit_cases["flow"]
    assert len(cases) == 4
    for case in cases:
        cores = [(x, y, bool(cw), gamma) for x, y, cw, gamma in case["cores"]]
        for probe in case["probes"]:
            velocity = flow_velocity(probe["x"], probe["y"], cores, 0.5)
            if "centre" in case["name"]:
                # The original divides 0 by 0 exactly at a core centre and returns NaN (recorded as 0 here,
                # JSON has no NaN). METHOD section 1: a Rankine vortex is at rest at its centre, so ours is 0.
                assert velocity == (0.0, 0.0) and all(math.isfinite(v) for v in velocity)
            else:
                np.testing.assert_allclose(velocity, probe["v"], rtol=1e-15, atol=1e-15, err_msg=case["name"])


def test_flow_is_finite_and_continuous_near_a_core_centre():
    cores = [(10.0, 10.0, True, 7 * math.pi)]
    for offset in (0.0, 1e-300, 1e-12, 1e-6):
        x = 10.0 + offset
        vx, vy = flow_velocity(x, 10.0, cores, 0.5)
        assert math.isfinite(vx) and math.isfinite(vy)
        assert math.hypot(vx, vy) == pytest.approx(14.0 * (x - 10.0), rel=1e-9, abs=0.0)  # solid body: 14 * d


# ----------------------------------------------------------------------------------------------------
# unit cases: dynamics
# ----------------------------------------------------------------------------------------------------


def test_unit_cases_dynamics(unit_cases):
    env = MarineNavEnv()
    cases = unit_cases["dynamics"]
    assert len(cases) == 6
    for case in cases:
        scenario = unit_case_scenario(case["setup"])
        for record in case["per_action_from_same_initial_state"]:
            where = f"{case['name']}, action {record['action']}"
            env.reset(options={"scenario": scenario})
            obs, reward, terminated, truncated, info = env.step(record["action"])
            state = env.robot_state
            assert (state.x, state.y, state.theta, state.speed) == (record["x"], record["y"], record["theta"], record["speed"])
            assert [state.velocity_x, state.velocity_y] == record["velocity"], where
            assert [list(p) for p in env.last_substep_positions] == record["substeps"], where
            assert reward == pytest.approx(record["reward"], abs=1e-13), where
            assert info["energy"] == record["energy"], where
            assert info["outcome"] == ORIGINAL_OUTCOME[record["info"]], where
            assert_observation_matches(env.observe(np.float64), obs, record["obs"], where)
            assert 0.0 <= state.theta < 2 * math.pi and 0.0 <= state.speed <= 2.0


# ----------------------------------------------------------------------------------------------------
# unit cases: termination
# ----------------------------------------------------------------------------------------------------


def _termination_case(unit_cases, prefix):
    return next(case for case in unit_cases["termination"] if case["name"].startswith(prefix))


def test_unit_case_timeout_is_a_truncation_on_the_1000th_action(unit_cases):
    """The original checks ``episode_timesteps >= 1000`` before counting the current step, so it flags
    the time limit on the 1001st ``step()`` and as a terminal state. METHOD section 1 (decision): the limit
    is a Gymnasium truncation, and by Gymnasium's convention (``TimeLimit``) the ``max_episode_steps``-th
    action returns ``truncated=True``: our episodes last at most 1000 actions, the original's 1001. The
    rewards are the same; the original keeps stepping if called, and so do we (still truncated)."""
    case = _termination_case(unit_cases, "timeout")
    recorded = {step["step_call"]: step for step in case["steps"]}
    assert recorded[1000]["done"] is False and recorded[1001]["info"] == "too long episode"
    env = MarineNavEnv()
    env.reset(options={"scenario": unit_case_scenario({})})  # at rest, no flow: every action costs exactly -1
    results = {}
    for call in range(1, 1003):
        _, reward, terminated, truncated, info = env.step(1)  # a = -0.4 keeps the speed at 0
        results[call] = (reward, terminated, truncated, info["outcome"])
    for call in (998, 999):
        assert results[call] == (recorded[call]["reward"], False, False, "running")
    assert results[1000] == (-1.0, False, True, "timeout")
    for call in (1001, 1002):
        assert results[call] == (recorded[call]["reward"], False, True, "timeout")


def test_unit_case_collision_wins_over_goal(unit_cases):
    case = _termination_case(unit_cases, "collision and goal")
    # one action at full speed from the origin ends 2 m further on, inside the goal radius and touching an obstacle
    scenario = Scenario(
        start=(0.0, 0.0), goal=(2.0, 0.0), initial_heading=0.0, initial_speed=2.0, obstacles=(Obstacle(2.0, 1.5, 1.0),)
    )
    env = MarineNavEnv()
    env.reset(options={"scenario": scenario})
    _, reward, terminated, _, info = env.step(7)
    assert (env.robot_state.x, env.robot_state.y) == (case["x"], case["y"])
    assert info["distance_to_goal"] <= 2.0  # the goal is reached too
    assert info["outcome"] == ORIGINAL_OUTCOME[case["info"]] and terminated
    assert reward == case["reward"]


def test_unit_case_nearest_centre_collision_quirk_not_copied(unit_cases):
    """The original asks its KD-tree for the obstacle with the nearest CENTRE and tests only that one, so
    it misses the overlap with a bigger obstacle whose centre is farther (``check_collision`` false).
    METHOD section 1: ours tests every obstacle, so this is a collision."""
    case = _termination_case(unit_cases, "nearest-centre")
    assert case["check_collision"] is False and case["any_obstacle_overlap"] is True
    obstacles = [tuple(o) for o in case["obstacles"]]
    assert collides(*case["robot"], obstacles, robot_radius=0.8) is True
    env = MarineNavEnv()
    scenario = Scenario(
        start=tuple(case["robot"]),
        goal=(100.0, 100.0),
        initial_heading=0.0,
        initial_speed=0.0,
        obstacles=tuple(Obstacle(*o) for o in obstacles),
    )
    env.reset(options={"scenario": scenario})
    assert env.step(1)[4]["outcome"] == "collision"


def test_unit_case_tunnelling(unit_cases):
    """The case records the sub-steps of one action that passes through an obstacle between the checks
    (sub-steps 2-8 in collision, the end clear) and that the original reports "normal". The recording
    holds no setting; the sub-steps are reproduced bit for bit by a counter-clockwise core of Gamma =
    10 pi at (5, 2), the robot at the origin heading along x at 2 m/s and action 7 (derived from the first
    sub-step, 0.1 * (2 + 10/29, -25/29)). The obstacle is one consistent with the recorded flags."""
    case = _termination_case(unit_cases, "tunnelling")
    positions = np.asarray(case["substeps"])
    flags = np.asarray(case["substep_in_collision"])
    centre = (positions[1] + positions[7]) / 2
    obstacle = Obstacle(float(centre[0]), float(centre[1]), 0.15)
    scenario = Scenario(
        start=(0.0, 0.0),
        goal=(100.0, 100.0),
        initial_heading=0.0,
        initial_speed=2.0,
        cores=(VortexCore(5.0, 2.0, clockwise=False, gamma=10 * math.pi),),
        obstacles=(obstacle,),
    )
    env = MarineNavEnv()
    env.reset(options={"scenario": scenario})
    _, _, terminated, _, info = env.step(7)
    assert [list(p) for p in env.last_substep_positions] == case["substeps"]
    in_collision = [collides(x, y, [obstacle.as_tuple()], 0.8) for x, y in env.last_substep_positions]
    assert in_collision == flags.tolist()
    assert info["outcome"] == ORIGINAL_OUTCOME[case["info"]] and not terminated  # default: as the original

    strict = MarineNavEnv(check_collision_every_substep=True)
    strict.reset(options={"scenario": scenario})
    _, _, terminated, _, info = strict.step(7)
    assert terminated and info["outcome"] == "collision"
    assert len(strict.last_substep_positions) == 2  # stopped at the first sub-step in collision

"""usv_nav.core: flow field, dynamics, sonar, collision and placement rules as pure functions."""

import math
import random
from fractions import Fraction

import numpy as np
import pytest
from usv_nav import core
from usv_nav.core import (
    TWO_PI,
    advance_robot,
    beam_angles,
    collides,
    core_placement_ok,
    flow_field,
    flow_velocity,
    obstacle_placement_ok,
    rankine_speed,
    sonar_scan,
    sonar_scan_numpy,
    vector_norm,
    world_to_robot,
    wrap_angle,
)

GAMMA_EDGE_10 = 2 * math.pi * 0.5 * 10.0  # edge speed 10 m/s at r = 0.5


def test_rankine_speed_profile():
    gamma, r = GAMMA_EDGE_10, 0.5
    assert rankine_speed(gamma, 0.0, r) == 0.0
    assert rankine_speed(gamma, 0.25, r) == pytest.approx(5.0)  # solid body inside
    assert rankine_speed(gamma, 0.5, r) == pytest.approx(10.0)  # edge speed
    assert rankine_speed(gamma, 1.0, r) == pytest.approx(5.0)  # 1/d outside
    assert rankine_speed(gamma, 0.5 + 1e-12, r) == pytest.approx(rankine_speed(gamma, 0.5, r))  # continuous


def test_flow_direction_and_sum_over_cores():
    clockwise = (0.0, 0.0, True, GAMMA_EDGE_10)
    counter = (0.0, 0.0, False, GAMMA_EDGE_10)
    # east of a clockwise core the water runs south (-y); counter-clockwise: north
    vx, vy = flow_velocity(2.0, 0.0, [clockwise], 0.5)
    assert vx == pytest.approx(0.0, abs=1e-15) and vy == pytest.approx(-2.5)
    vx, vy = flow_velocity(2.0, 0.0, [counter], 0.5)
    assert vy == pytest.approx(2.5)
    # the flow is tangential: orthogonal to the radius
    vx, vy = flow_velocity(1.3, -0.7, [clockwise], 0.5)
    assert vx * 1.3 + vy * -0.7 == pytest.approx(0.0, abs=1e-12)
    # sum of all cores, none skipped (the original's attempt to skip shadowed cores has no effect)
    far = (10.0, 0.0, False, GAMMA_EDGE_10)
    total = flow_velocity(5.0, 1.0, [clockwise, far], 0.5)
    parts = [flow_velocity(5.0, 1.0, [c], 0.5) for c in (clockwise, far)]
    assert total == pytest.approx((parts[0][0] + parts[1][0], parts[0][1] + parts[1][1]), abs=1e-14)
    assert flow_velocity(3.0, 4.0, [], 0.5) == (0.0, 0.0)


def test_flow_zero_at_core_centre_not_nan():
    assert flow_velocity(3.0, 4.0, [(3.0, 4.0, True, GAMMA_EDGE_10)], 0.5) == (0.0, 0.0)
    vx, vy = flow_field(np.array([3.0]), np.array([4.0]), [(3.0, 4.0, True, GAMMA_EDGE_10)], 0.5)
    assert vx[0] == 0.0 and vy[0] == 0.0


def test_flow_field_matches_pointwise_flow():
    rng = np.random.default_rng(0)
    cores = [
        (float(x), float(y), bool(c), float(g))
        for x, y, c, g in zip(*rng.uniform(0, 50, (2, 5)), [1, 0, 1, 0, 0], [20, 25, 30, 18, 22])
    ]
    xs, ys = rng.uniform(0, 50, (2, 200))
    vx, vy = flow_field(xs, ys, cores, 0.5)
    for i in range(200):
        px, py = flow_velocity(float(xs[i]), float(ys[i]), cores, 0.5)
        assert vx[i] == pytest.approx(px, abs=1e-12) and vy[i] == pytest.approx(py, abs=1e-12)
    assert flow_field(np.zeros((3, 4)), np.zeros((3, 4)), cores, 0.5)[0].shape == (3, 4)


def test_vector_norm_is_sqrt_of_fused_multiply_add():
    """``np.linalg.norm`` of a 2-vector, as the original computes distances: sqrt(fma(dy, dy, dx*dx))."""
    generator = random.Random(1)
    differs_from_naive = 0
    for _ in range(3000):
        dx, dy = generator.uniform(-60, 60), generator.uniform(-60, 60)
        exact_fma = float(Fraction(dx * dx) + Fraction(dy) * Fraction(dy))  # one rounding
        assert vector_norm(dx, dy) == math.sqrt(exact_fma)
        differs_from_naive += vector_norm(dx, dy) != math.sqrt(dx * dx + dy * dy)
    assert differs_from_naive > 0  # the emulation matters (about one time in ten)
    assert vector_norm(0.0, 0.0) == 0.0 and vector_norm(3.0, 4.0) == 5.0 and vector_norm(-3.0, -4.0) == 5.0


def test_vector_norm_fallback_matches_math_fma(monkeypatch):
    if getattr(math, "fma", None) is None:
        pytest.skip("math.fma needs Python >= 3.13; the fallback is what runs here and is tested above")
    generator = random.Random(2)
    pairs = [(generator.uniform(-60, 60), generator.uniform(-60, 60)) for _ in range(1000)]
    with_fma = [vector_norm(dx, dy) for dx, dy in pairs]
    monkeypatch.setattr(core, "_fma", None)
    assert [vector_norm(dx, dy) for dx, dy in pairs] == with_fma


def test_advance_robot_without_flow():
    substeps = []
    x, y, theta, speed, vx, vy = advance_robot(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, [], 0.5, 0.1, 10, 0.2, 2.0, substeps)
    assert len(substeps) == 10 and substeps[-1] == (x, y)
    assert y == 0.0 and theta == 0.0
    assert speed == pytest.approx(0.98**10)
    assert x == pytest.approx(sum(0.1 * 0.98**i for i in range(10)))
    # the reported velocity is the one used in the last sub-step: before its speed update
    assert vx == pytest.approx(0.98**9) and vy == 0.0


def test_advance_robot_speed_clip_and_heading_wrap():
    state = advance_robot(0.0, 0.0, 0.01, 0.0, -0.4, -math.pi / 6, [], 0.5, 0.1, 10, 0.2, 2.0)
    assert state[3] == 0.0 and (state[0], state[1]) == (0.0, 0.0)
    assert state[2] == pytest.approx(0.01 - math.pi / 6 + TWO_PI) and 0.0 <= state[2] < TWO_PI
    state = advance_robot(0.0, 0.0, TWO_PI - 0.01, 2.0, 0.4, math.pi / 6, [], 0.5, 0.1, 10, 0.2, 2.0)
    assert state[3] == 2.0  # a = 0.4 balances the drag k * 2 = 0.4
    assert state[2] == pytest.approx(math.pi / 6 - 0.01) and 0.0 <= state[2] < TWO_PI
    # speed can never exceed the limit, even from an acceleration larger than the drag at max speed
    state = advance_robot(0.0, 0.0, 0.0, 1.99, 5.0, 0.0, [], 0.5, 0.1, 10, 0.2, 2.0)
    assert state[3] == 2.0


def test_advance_robot_flow_is_the_same_as_flow_velocity():
    cores = [(5.0, 3.0, True, 25.0), (1.0, -4.0, False, 18.0), (-3.0, 2.0, True, 30.0)]
    x, y, theta, speed = 0.3, 0.4, 1.0, 1.2
    state = advance_robot(x, y, theta, speed, 0.4, 0.0, cores, 0.5, 0.1, 1, 0.2, 2.0)
    flow = flow_velocity(x, y, cores, 0.5)
    assert state[4] == speed * math.cos(theta) + flow[0] and state[5] == speed * math.sin(theta) + flow[1]


def test_wrap_angle():
    assert wrap_angle(0.0) == 0.0
    assert wrap_angle(TWO_PI) == 0.0
    assert wrap_angle(-0.5) == pytest.approx(TWO_PI - 0.5)
    assert wrap_angle(3 * TWO_PI + 1.0) == pytest.approx(1.0)


def test_beam_angles():
    angles = beam_angles(11, 2 * math.pi / 3)
    assert len(angles) == 11
    assert angles[0] == pytest.approx(-math.pi / 3) and angles[5] == pytest.approx(0.0, abs=1e-15)
    assert angles[10] == pytest.approx(math.pi / 3)
    np.testing.assert_allclose(np.diff(angles), math.radians(12))
    assert beam_angles(1, 1.0) == [0.0]


def test_sonar_nearest_hit_and_frames():
    angles = beam_angles(11, 2 * math.pi / 3)
    # robot at (1, 2) heading pi/2; obstacle 5 m ahead (surface at 4 m); a farther one behind it in the list
    obstacles = [(1.0, 9.0, 1.0), (1.0, 7.0, 1.0)]
    points, nearest = sonar_scan(1.0, 2.0, math.pi / 2, obstacles, angles, 10.0, vertical_tolerance=0.0)
    assert points[10] == pytest.approx(4.0) and points[11] == pytest.approx(0.0, abs=1e-12)
    assert nearest == pytest.approx(4.0)
    # beams that see nothing report (0, 0)
    assert points[0:2] == [0.0, 0.0] and points[20:22] == [0.0, 0.0]
    # reflections lie on the obstacle surfaces, in the robot frame
    for i in range(11):
        px, py = points[2 * i], points[2 * i + 1]
        if (px, py) != (0.0, 0.0):
            wx = 1.0 + math.cos(math.pi / 2) * px - math.sin(math.pi / 2) * py
            wy = 2.0 + math.sin(math.pi / 2) * px + math.cos(math.pi / 2) * py
            assert min(abs(math.hypot(wx - ox, wy - oy) - r) for ox, oy, r in obstacles) < 1e-9


def test_sonar_range_limit_behind_and_inside():
    angles = [0.0]
    assert sonar_scan(0.0, 0.0, 0.0, [(10.9, 0.0, 1.0)], angles, 10.0)[0] == [pytest.approx(9.9), 0.0]
    assert sonar_scan(0.0, 0.0, 0.0, [(11.5, 0.0, 1.0)], angles, 10.0) == ([0.0, 0.0], math.inf)
    assert sonar_scan(0.0, 0.0, 0.0, [(-5.0, 0.0, 1.0)], angles, 10.0) == ([0.0, 0.0], math.inf)
    # inside a circle whose nearer line intersection is behind: no reflection (as the original)
    assert sonar_scan(0.0, 0.0, 0.0, [(0.3, 0.0, 1.0)], angles, 10.0) == ([0.0, 0.0], math.inf)
    # inside with the nearer intersection in front: reflection at that one
    points, nearest = sonar_scan(0.0, 0.0, 0.0, [(-0.3, 0.0, 1.0)], angles, 10.0)
    assert points[0] == pytest.approx(0.7) and nearest == pytest.approx(0.7)
    # grazing (tangent) beam
    points, _ = sonar_scan(0.0, 0.0, 0.0, [(5.0, 1.0, 1.0)], angles, 10.0)
    assert points[0] == pytest.approx(5.0)


def test_sonar_vertical_tolerance():
    # a beam 5e-4 rad off vertical is traced as exactly vertical with the original's tolerance, not without
    theta = math.pi / 2 + 5e-4
    obstacle = [(0.5, 6.0, 1.0)]
    snapped, _ = sonar_scan(0.0, 0.0, theta, obstacle, [0.0], 10.0, vertical_tolerance=1e-3)
    exact, _ = sonar_scan(0.0, 0.0, theta, obstacle, [0.0], 10.0, vertical_tolerance=0.0)
    assert snapped[0] == pytest.approx(5.13397395, abs=1e-8) and snapped[1] == pytest.approx(-0.00256699, abs=1e-8)
    along = 0.5 * math.cos(theta) + 6.0 * math.sin(theta)  # ray-circle intersection, by hand
    assert exact[0] == pytest.approx(along - math.sqrt(along * along - 35.25), abs=1e-12)
    assert exact[1] == pytest.approx(0.0, abs=1e-12)
    assert abs(exact[0] - snapped[0]) > 1e-3  # the snap moves the reflection by millimetres


def test_sonar_numpy_version_agrees():
    rng = np.random.default_rng(7)
    angles = beam_angles(11, 2 * math.pi / 3)
    hits = 0
    for _ in range(200):
        obstacles = [(float(x), float(y), float(r)) for x, y, r in zip(*rng.uniform(-12, 12, (2, 6)), rng.uniform(1, 3, 6))]
        x, y = rng.uniform(-2, 2, 2)
        theta = float(rng.uniform(0, TWO_PI))
        plain, nearest = sonar_scan(float(x), float(y), theta, obstacles, angles, 10.0)
        vector, nearest_numpy = sonar_scan_numpy(float(x), float(y), theta, obstacles, angles, 10.0)
        np.testing.assert_allclose(plain, vector, atol=1e-12)
        assert nearest == pytest.approx(nearest_numpy)
        hits += sum(1 for v in plain if v != 0.0)
    assert hits > 500
    assert sonar_scan_numpy(0.0, 0.0, 0.0, [], angles, 10.0)[1] == math.inf


def test_world_to_robot():
    assert world_to_robot(1.0, 1.0, 1.0, 0.0, math.pi / 2) == pytest.approx((1.0, 0.0))
    assert world_to_robot(0.0, 0.0, 1.0, 0.0, 0.0) == pytest.approx((-1.0, 0.0))


def test_collides_any_obstacle_and_boundary():
    obstacles = [(0.0, 0.0, 1.0), (4.5, 0.0, 3.0)]
    assert collides(1.9, 0.0, obstacles, 0.8)  # only the farther-centred big one overlaps
    assert collides(1.8, 0.0, [(0.0, 0.0, 1.0)], 0.8)  # distance == radius + robot radius
    assert not collides(1.8000001, 0.0, [(0.0, 0.0, 1.0)], 0.8)
    assert not collides(0.0, 0.0, [], 0.8)


PLACEMENT = dict(
    width=50.0,
    height=50.0,
    core_radius=0.5,
    clearance_radius=10.0,
    same_spin_max_relative_speed=1.0,
    opposite_spin_speed_ratio=0.8,
)


def test_core_placement_rules():
    start, goal = (5.0, 5.0), (45.0, 45.0)
    ok = (25.0, 25.0, True, GAMMA_EDGE_10)
    assert core_placement_ok(ok, [], start, goal, **PLACEMENT)
    assert not core_placement_ok((0.3, 25.0, True, GAMMA_EDGE_10), [], start, goal, **PLACEMENT)  # outside map
    assert not core_placement_ok((49.8, 25.0, True, GAMMA_EDGE_10), [], start, goal, **PLACEMENT)
    assert not core_placement_ok((5.0, 15.0, True, GAMMA_EDGE_10), [], start, goal, **PLACEMENT)  # 10 < 10.5 from start
    assert core_placement_ok((5.0, 15.6, True, GAMMA_EDGE_10), [], start, goal, **PLACEMENT)
    # same spin: distance >= Gamma_i/(2 pi v_rel) + Gamma_j/(2 pi v_rel) = 5 + 5 m for two edge-10 cores
    assert not core_placement_ok((34.9, 25.0, True, GAMMA_EDGE_10), [ok], start, goal, **PLACEMENT)
    assert core_placement_ok((35.1, 25.0, True, GAMMA_EDGE_10), [ok], start, goal, **PLACEMENT)
    # opposite spin: Gamma_l / (2 pi (d - 2r)) <= 0.8 Gamma_s / (2 pi r): d >= 1 + 0.625 for equal cores
    assert not core_placement_ok((26.6, 25.0, False, GAMMA_EDGE_10), [ok], start, goal, **PLACEMENT)
    assert core_placement_ok((26.65, 25.0, False, GAMMA_EDGE_10), [ok], start, goal, **PLACEMENT)
    # overlapping opposite-spin cores pass, as in the original: Gamma_l / (2 pi (d - 2r)) is then negative
    assert core_placement_ok((25.5, 25.0, False, GAMMA_EDGE_10), [ok], start, goal, **PLACEMENT)
    assert not core_placement_ok((26.0, 25.0, False, GAMMA_EDGE_10), [ok], start, goal, **PLACEMENT)  # d = 2r


def test_obstacle_placement_rules():
    start, goal = (5.0, 5.0), (45.0, 45.0)
    geometry = dict(width=50.0, height=50.0, core_radius=0.5, clearance_radius=10.0)
    assert obstacle_placement_ok((25.0, 25.0, 2.0), [], [], start, goal, **geometry)
    assert not obstacle_placement_ok((1.0, 25.0, 2.0), [], [], start, goal, **geometry)  # outside the map
    assert not obstacle_placement_ok((5.0, 16.9, 2.0), [], [], start, goal, **geometry)  # < r + 10 from start
    assert obstacle_placement_ok((5.0, 17.1, 2.0), [], [], start, goal, **geometry)
    core_nearby = [(27.4, 25.0, True, GAMMA_EDGE_10)]
    assert not obstacle_placement_ok((25.0, 25.0, 2.0), [], core_nearby, start, goal, **geometry)  # 2.4 <= 2.5
    assert obstacle_placement_ok((24.8, 25.0, 2.0), [], core_nearby, start, goal, **geometry)
    assert not obstacle_placement_ok((25.0, 25.0, 2.0), [(28.9, 25.0, 2.0)], [], start, goal, **geometry)  # overlap
    assert obstacle_placement_ok((25.0, 25.0, 2.0), [(29.1, 25.0, 2.0)], [], start, goal, **geometry)

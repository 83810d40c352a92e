"""Physics of the marine navigation simulator: vortex flow field, robot dynamics, sonar and collision tests.

Everything here is a pure function of plain Python floats and tuples, so that it can be tested alone
against the data recorded from the original simulator (Lin, McConnell & Englot, IROS 2023) and so that
the hot loop of :class:`usv_nav.env.MarineNavEnv` (10 sub-steps x cores, beams x obstacles) runs without
numpy overhead: for these tiny sizes plain float math is several times faster than array code (see
``benchmarks/bench_env.py``). Vectorised numpy versions are provided where they are used on many points
at once (flow field pictures, probes).

Conventions: angles in radians, world frame with x to the right and y up, the robot frame has its x axis
along the heading. A vortex core is a tuple ``(x, y, clockwise, gamma)``, an obstacle ``(x, y, radius)``.
The placement rules of the scenario generator read the map from a :class:`usv_nav.MapConfig`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from usv_nav.map_config import MapConfig, resolve_map_config

TWO_PI = 2.0 * math.pi
HALF_PI = 0.5 * math.pi
THREE_HALF_PI = 1.5 * math.pi

#: Veltkamp splitter 2^27 + 1: splits a float64 into two halves whose products are exact
_SPLITTER = 134217729.0
_fma = getattr(math, "fma", None)  # Python >= 3.13

CoreTuple = tuple[float, float, bool, float]
ObstacleTuple = tuple[float, float, float]


class RobotState(NamedTuple):
    """Full (float64) state of the robot.

    :param x: position x (m, world frame)
    :param y: position y (m, world frame)
    :param theta: heading (rad, in [0, 2*pi))
    :param speed: forward speed through the water (m/s, in [0, max_speed])
    :param velocity_x: velocity over ground x (m/s, world frame): the one used in the last sub-step
    :param velocity_y: velocity over ground y (m/s, world frame)
    """

    x: float
    y: float
    theta: float
    speed: float
    velocity_x: float
    velocity_y: float


# ----------------------------------------------------------------------------------------------------
# Flow field (Rankine vortices)
# ----------------------------------------------------------------------------------------------------


def rankine_speed(gamma: float, distance: float, core_radius: float) -> float:
    """Tangential speed of a Rankine vortex of circulation ``gamma`` at ``distance`` from its centre.

    Solid-body rotation inside the core (``gamma * d / (2 pi r^2)``), potential vortex outside
    (``gamma / (2 pi d)``); both give the edge speed ``gamma / (2 pi r)`` at ``d = r``.
    """
    if distance <= core_radius:
        return gamma / (TWO_PI * core_radius * core_radius) * distance
    return gamma / (TWO_PI * distance)


def vector_norm(dx: float, dy: float) -> float:
    """Length of ``(dx, dy)`` computed as the original simulator gets it from ``np.linalg.norm``.

    numpy computes the norm of a 2-vector through the BLAS dot product, which (OpenBLAS on x86-64, the
    recording machines) evaluates ``sqrt(fma(dy, dy, dx * dx))``: ``dy * dy`` is not rounded before the
    addition. The result differs from ``sqrt(dx * dx + dy * dy)`` in the last bit about one time in ten,
    and in the vortex field such differences grow until trajectories part (recorded scenario ``env_26``
    drifts by metres after 140 steps). The fused multiply-add is emulated exactly with an error-free
    product (Veltkamp/Dekker) and sum (Knuth), so results are the same on every platform.
    """
    product = dx * dx
    if _fma is not None:
        return math.sqrt(_fma(dy, dy, product))
    square = dy * dy
    split = _SPLITTER * dy
    high = split - (split - dy)
    low = dy - high
    square_error = ((high * high - square) + 2.0 * high * low) + low * low
    total = product + square
    virtual = total - product
    sum_error = (product - (total - virtual)) + (square - virtual)
    return math.sqrt(total + (sum_error + square_error))


def flow_velocity(x: float, y: float, cores: Sequence[CoreTuple], core_radius: float) -> tuple[float, float]:
    """Flow velocity (m/s, world frame) at ``(x, y)``: the sum of the tangential velocities of all cores.

    Exactly at a core centre that core contributes zero (the original code divides 0 by 0 there and
    returns NaN). Distances, operation order and the order of the sum (nearest core first, as the
    original's KD-tree query returns them) follow the original, so that results agree to the last bit.
    """
    terms = []
    for core_x, core_y, clockwise, gamma in cores:
        dx = core_x - x
        dy = core_y - y
        distance = vector_norm(dx, dy)
        if distance == 0.0:
            continue
        if distance <= core_radius:
            speed = gamma / (TWO_PI * core_radius * core_radius) * distance
        else:
            speed = gamma / (TWO_PI * distance)
        # unit vector from the query point to the centre, turned by +90 deg (clockwise spin) or -90 deg
        radial_x = dx / distance
        radial_y = dy / distance
        if clockwise:
            terms.append((distance, -radial_y * speed, radial_x * speed))
        else:
            terms.append((distance, radial_y * speed, -radial_x * speed))
    terms.sort()
    velocity_x = 0.0
    velocity_y = 0.0
    for _, term_x, term_y in terms:
        velocity_x += term_x
        velocity_y += term_y
    return velocity_x, velocity_y


def flow_field(
    x: np.ndarray | Sequence[float], y: np.ndarray | Sequence[float], cores: Sequence[CoreTuple], core_radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised :func:`flow_velocity` over arrays of points (any broadcastable shapes).

    :return: ``(velocity_x, velocity_y)`` arrays of the broadcast shape of ``x`` and ``y``
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    shape = np.broadcast_shapes(x.shape, y.shape)
    velocity_x = np.zeros(shape)
    velocity_y = np.zeros(shape)
    for core_x, core_y, clockwise, gamma in cores:
        dx = core_x - x
        dy = core_y - y
        distance = np.sqrt(dx * dx + dy * dy)
        safe = np.where(distance == 0.0, 1.0, distance)
        speed = np.where(
            distance <= core_radius,
            gamma / (TWO_PI * core_radius * core_radius) * distance,
            gamma / (TWO_PI * safe),
        )
        speed = np.where(distance == 0.0, 0.0, speed)
        radial_x = dx / safe
        radial_y = dy / safe
        sign = 1.0 if clockwise else -1.0
        velocity_x = velocity_x - sign * radial_y * speed
        velocity_y = velocity_y + sign * radial_x * speed
    return velocity_x, velocity_y


def max_flow_speed(cores: Sequence[CoreTuple], core_radius: float) -> float:
    """Upper bound of the flow speed anywhere: the sum of the cores' edge speeds ``gamma / (2 pi r)``."""
    return sum(gamma / (TWO_PI * core_radius) for _, _, _, gamma in cores)


# ----------------------------------------------------------------------------------------------------
# Robot dynamics
# ----------------------------------------------------------------------------------------------------


def wrap_angle(theta: float) -> float:
    """Wrap an angle to ``[0, 2*pi)`` by adding or subtracting 2*pi, as the original does."""
    while theta < 0.0:
        theta += TWO_PI
    while theta >= TWO_PI:
        theta -= TWO_PI
    return theta


def advance_robot(
    x: float,
    y: float,
    theta: float,
    speed: float,
    acceleration: float,
    angular_velocity: float,
    cores: Sequence[CoreTuple],
    core_radius: float,
    dt: float,
    n_substeps: int,
    drag: float,
    max_speed: float,
    substep_positions: list[tuple[float, float]] | None = None,
) -> tuple[float, float, float, float, float, float]:
    """Integrate one action: ``n_substeps`` sub-steps of length ``dt``, each in this order:

    1. velocity over ground = speed * (cos theta, sin theta) + flow(x, y);
    2. position += velocity * dt;
    3. speed += (acceleration - drag * speed) * dt, clipped to [0, max_speed];
    4. theta += angular_velocity * dt, wrapped to [0, 2*pi).

    :param drag: water resistance coefficient ``k`` (the original uses max(acceleration) / max_speed = 0.2)
    :param substep_positions: if a list is given, the position after each sub-step is appended to it
    :return: ``(x, y, theta, speed, velocity_x, velocity_y)``; the velocity is the one of the last sub-step
        (computed before that sub-step's speed and heading update)
    """
    velocity_x = velocity_y = 0.0
    cos = math.cos
    sin = math.sin
    sqrt = math.sqrt
    fma = _fma
    splitter = _SPLITTER
    inner_scale = TWO_PI * core_radius * core_radius
    terms: list[tuple[float, float, float]] = []
    for _ in range(n_substeps):
        # flow: the same arithmetic as flow_velocity(), inlined (this loop is the simulator's hot spot)
        terms.clear()
        for core_x, core_y, clockwise, gamma in cores:
            dx = core_x - x
            dy = core_y - y
            product = dx * dx
            if fma is None:
                square = dy * dy
                split = splitter * dy
                high = split - (split - dy)
                low = dy - high
                square_error = ((high * high - square) + 2.0 * high * low) + low * low
                total = product + square
                virtual = total - product
                distance = sqrt(total + (((product - (total - virtual)) + (square - virtual)) + square_error))
            else:
                distance = sqrt(fma(dy, dy, product))
            if distance == 0.0:
                continue
            if distance <= core_radius:
                core_speed = gamma / inner_scale * distance
            else:
                core_speed = gamma / (TWO_PI * distance)
            if clockwise:
                terms.append((distance, -(dy / distance) * core_speed, (dx / distance) * core_speed))
            else:
                terms.append((distance, (dy / distance) * core_speed, -(dx / distance) * core_speed))
        if len(terms) > 1:
            terms.sort()
        flow_x = 0.0
        flow_y = 0.0
        for _, term_x, term_y in terms:
            flow_x += term_x
            flow_y += term_y
        velocity_x = speed * cos(theta) + flow_x
        velocity_y = speed * sin(theta) + flow_y
        x += velocity_x * dt
        y += velocity_y * dt
        speed += (acceleration - drag * speed) * dt
        if speed < 0.0:
            speed = 0.0
        elif speed > max_speed:
            speed = max_speed
        theta += angular_velocity * dt
        while theta < 0.0:
            theta += TWO_PI
        while theta >= TWO_PI:
            theta -= TWO_PI
        if substep_positions is not None:
            substep_positions.append((x, y))
    return x, y, theta, speed, velocity_x, velocity_y


def action_energy(acceleration: float, angular_velocity: float, max_acceleration: float, max_angular_velocity: float) -> float:
    """Energy of one action: ``|a| / max(a) + |w| / max(w)`` (0, 1 or 2 for the standard action set)."""
    return abs(acceleration / max_acceleration) + abs(angular_velocity / max_angular_velocity)


# ----------------------------------------------------------------------------------------------------
# Sonar
# ----------------------------------------------------------------------------------------------------


def beam_angles(num_beams: int, sonar_angle: float) -> list[float]:
    """Beam directions relative to the heading, evenly spread over ``sonar_angle`` (one beam: straight ahead)."""
    if num_beams == 1:
        return [0.0]
    step = sonar_angle / (num_beams - 1)
    start = -sonar_angle / 2
    return [start + i * step for i in range(num_beams)]


def sonar_scan(
    x: float,
    y: float,
    theta: float,
    obstacles: Sequence[ObstacleTuple],
    relative_angles: Sequence[float],
    sonar_range: float,
    vertical_tolerance: float = 1e-3,
    beam_cos: Sequence[float] | None = None,
    beam_sin: Sequence[float] | None = None,
) -> tuple[list[float], float]:
    """Sonar reflections in the robot frame.

    Each beam is a ray from the robot; it reports the NEAREST obstacle whose circle it meets within
    ``sonar_range`` in front of the robot (the original stops at the first farther hit and can miss a
    nearer obstacle listed later; we do not copy that). For each circle the beam's line meets, the
    intersection nearer to the robot counts: if it lies behind the robot (the robot is inside the
    circle and looks outwards) the circle gives no reflection, as in the original. A beam within
    ``vertical_tolerance`` rad of vertical is treated as exactly vertical, as in the original (it
    special-cases vertical lines, where ``tan`` is unbounded); 0 gives exact geometry.

    :param relative_angles: beam directions relative to the heading (rad)
    :param beam_cos: optional precomputed ``cos`` of ``relative_angles`` (speed)
    :param beam_sin: optional precomputed ``sin`` of ``relative_angles``
    :return: ``(points, nearest)``: ``points`` is the flat list ``[x0, y0, x1, y1, ...]`` of reflection
        points in the robot frame, ``(0, 0)`` for a beam without reflection; ``nearest`` is the distance
        of the nearest reflection (``inf`` if no beam has one)
    """
    num_beams = len(relative_angles)
    points = [0.0] * (2 * num_beams)
    cos_theta = math.cos(theta)
    sin_theta = math.sin(theta)
    # obstacles in the robot frame that a beam can reach: (centre x, centre y, |centre|^2 - r^2)
    reachable = []
    for obstacle_x, obstacle_y, radius in obstacles:
        dx = obstacle_x - x
        dy = obstacle_y - y
        centre_x = cos_theta * dx + sin_theta * dy
        centre_y = cos_theta * dy - sin_theta * dx
        squared_distance = centre_x * centre_x + centre_y * centre_y
        reach = sonar_range + radius
        if squared_distance <= reach * reach:
            reachable.append((centre_x, centre_y, squared_distance - radius * radius))
    if not reachable:
        return points, math.inf
    if beam_cos is None or beam_sin is None:
        beam_cos = [math.cos(angle) for angle in relative_angles]
        beam_sin = [math.sin(angle) for angle in relative_angles]
    nearest = math.inf
    sqrt = math.sqrt
    for i in range(num_beams):
        direction_x = beam_cos[i]
        direction_y = beam_sin[i]
        if vertical_tolerance > 0.0:
            world_angle = (theta + relative_angles[i]) % TWO_PI
            if abs(world_angle - HALF_PI) < vertical_tolerance:
                # world direction (0, 1) seen from the robot frame
                direction_x, direction_y = sin_theta, cos_theta
            elif abs(world_angle - THREE_HALF_PI) < vertical_tolerance:
                direction_x, direction_y = -sin_theta, -cos_theta
        best = math.inf
        for centre_x, centre_y, offset in reachable:
            along = direction_x * centre_x + direction_y * centre_y
            if along <= 0.0 and offset > 0.0:
                continue  # circle behind the robot, robot outside it
            discriminant = along * along - offset
            if discriminant < 0.0:
                continue  # the line misses the circle
            root = sqrt(discriminant)
            # the line intersection nearer to the robot (|t| smallest)
            distance = along - root if along > 0.0 else along + root
            if distance < 0.0 or distance > sonar_range:
                continue
            if distance < best:
                best = distance
        if best < math.inf:
            points[2 * i] = best * direction_x
            points[2 * i + 1] = best * direction_y
            if best < nearest:
                nearest = best
    return points, nearest


def sonar_scan_numpy(
    x: float,
    y: float,
    theta: float,
    obstacles: Sequence[ObstacleTuple],
    relative_angles: Sequence[float],
    sonar_range: float,
    vertical_tolerance: float = 1e-3,
) -> tuple[np.ndarray, float]:
    """The same as :func:`sonar_scan`, vectorised over beams x obstacles with numpy.

    Kept as a cross-check of the plain-float version and for the speed comparison in
    ``benchmarks/bench_env.py`` (the plain version is faster at 11 beams x 6 obstacles).

    :return: ``(points, nearest)`` with ``points`` a float64 array of shape ``(2 * num_beams,)``
    """
    relative = np.asarray(relative_angles, dtype=np.float64)
    points = np.zeros((relative.size, 2))
    if len(obstacles) == 0:
        return points.reshape(-1), math.inf
    cos_theta, sin_theta = math.cos(theta), math.sin(theta)
    direction = np.stack([np.cos(relative), np.sin(relative)], axis=1)  # (beams, 2)
    if vertical_tolerance > 0.0:
        world = np.mod(theta + relative, TWO_PI)
        up = np.abs(world - HALF_PI) < vertical_tolerance
        down = np.abs(world - THREE_HALF_PI) < vertical_tolerance
        direction[up] = (sin_theta, cos_theta)
        direction[down] = (-sin_theta, -cos_theta)
    obstacle_array = np.asarray(obstacles, dtype=np.float64).reshape(-1, 3)
    dx = obstacle_array[:, 0] - x
    dy = obstacle_array[:, 1] - y
    centres = np.stack([cos_theta * dx + sin_theta * dy, cos_theta * dy - sin_theta * dx], axis=1)  # (obstacles, 2)
    offset = np.sum(centres * centres, axis=1) - obstacle_array[:, 2] ** 2  # (obstacles,)
    along = direction @ centres.T  # (beams, obstacles)
    discriminant = along * along - offset
    root = np.sqrt(np.where(discriminant >= 0.0, discriminant, 0.0))
    distance = np.where(along > 0.0, along - root, along + root)
    valid = (discriminant >= 0.0) & (distance >= 0.0) & (distance <= sonar_range) & ~((along <= 0.0) & (offset > 0.0))
    distance = np.where(valid, distance, np.inf)
    best = distance.min(axis=1)  # (beams,)
    hit = np.isfinite(best)
    points[hit] = best[hit, None] * direction[hit]
    nearest = float(best.min()) if hit.any() else math.inf
    return points.reshape(-1), nearest


# ----------------------------------------------------------------------------------------------------
# Frames, collisions, goal
# ----------------------------------------------------------------------------------------------------


def world_to_robot(px: float, py: float, x: float, y: float, theta: float) -> tuple[float, float]:
    """Coordinates of the world point ``(px, py)`` in the frame of a robot at ``(x, y)`` with heading ``theta``."""
    cos_theta = math.cos(theta)
    sin_theta = math.sin(theta)
    dx = px - x
    dy = py - y
    return cos_theta * dx + sin_theta * dy, cos_theta * dy - sin_theta * dx


def collides(x: float, y: float, obstacles: Sequence[ObstacleTuple], robot_radius: float) -> bool:
    """True if the robot disc overlaps ANY obstacle: centre distance <= obstacle radius + robot radius.

    (The original tests only the obstacle with the nearest centre and misses a bigger, farther-centred one.)
    """
    for obstacle_x, obstacle_y, radius in obstacles:
        dx = obstacle_x - x
        dy = obstacle_y - y
        if math.sqrt(dx * dx + dy * dy) <= radius + robot_radius:
            return True
    return False


def distance(x0: float, y0: float, x1: float, y1: float) -> float:
    """Euclidean distance between two points."""
    dx = x1 - x0
    dy = y1 - y0
    return math.sqrt(dx * dx + dy * dy)


# ----------------------------------------------------------------------------------------------------
# Placement rules of the scenario generator
# ----------------------------------------------------------------------------------------------------


def _circle_fits_map_and_clears_start_goal(
    x: float,
    y: float,
    radius: float,
    start: tuple[float, float],
    goal: tuple[float, float],
    map_config: MapConfig,
) -> bool:
    """The rule cores and obstacles share: the circle lies inside the map and its centre is at least
    ``radius + clearance_radius`` from the start and from the goal."""
    if x - radius < 0.0 or x + radius > map_config.width:
        return False
    if y - radius < 0.0 or y + radius > map_config.height:
        return False
    keep_out = radius + map_config.clearance_radius
    return not (distance(x, y, start[0], start[1]) < keep_out or distance(x, y, goal[0], goal[1]) < keep_out)


def core_placement_ok(
    candidate: CoreTuple,
    placed: Sequence[CoreTuple],
    start: tuple[float, float],
    goal: tuple[float, float],
    map_config: MapConfig | None = None,
    *,
    width: float | None = None,
    height: float | None = None,
    core_radius: float | None = None,
    clearance_radius: float | None = None,
    same_spin_max_relative_speed: float | None = None,
    opposite_spin_speed_ratio: float | None = None,
) -> bool:
    """Whether a new vortex core may be placed, by the rules of the original generator.

    Inside the map; at least ``core_radius + clearance_radius`` from start and goal; against every
    placed core: same spin: distance >= gamma_i / (2 pi v_rel_max) + gamma_j / (2 pi v_rel_max) (their
    currents run against each other between them); opposite spin: the stronger core's speed at the
    weaker core's edge, gamma_large / (2 pi (distance - 2 r)), at most ``opposite_spin_speed_ratio``
    times the weaker core's own edge speed gamma_small / (2 pi r). As in the original (and the rule as
    written), overlapping opposite-spin cores (distance < 2 r) pass: the left side is then negative. It
    happens in 0.5 % of 4-core and 2.5 % of 8-core scenarios; we keep it so that the scenario distribution
    is the original's. At distance exactly 2 r the speed is unbounded and the core is rejected.

    :param map_config: the map (:class:`usv_nav.MapConfig`); the keywords below are the old way to give its
        fields (see :func:`usv_nav.map_config.resolve_map_config`)
    """
    if (
        type(map_config) is not MapConfig
        or width is not None
        or height is not None
        or core_radius is not None
        or clearance_radius is not None
        or same_spin_max_relative_speed is not None
        or opposite_spin_speed_ratio is not None
    ):
        map_config = resolve_map_config(
            map_config,
            width=width,
            height=height,
            core_radius=core_radius,
            clearance_radius=clearance_radius,
            same_spin_max_relative_speed=same_spin_max_relative_speed,
            opposite_spin_speed_ratio=opposite_spin_speed_ratio,
        )
    core_x, core_y, clockwise, gamma = candidate
    core_radius = map_config.core_radius
    if not _circle_fits_map_and_clears_start_goal(core_x, core_y, core_radius, start, goal, map_config):
        return False
    same_spin_max_relative_speed = map_config.same_spin_max_relative_speed
    opposite_spin_speed_ratio = map_config.opposite_spin_speed_ratio
    for other_x, other_y, other_clockwise, other_gamma in placed:
        separation = distance(other_x, other_y, core_x, core_y)
        if bool(other_clockwise) == bool(clockwise):
            boundary_other = other_gamma / (TWO_PI * same_spin_max_relative_speed)
            boundary_new = gamma / (TWO_PI * same_spin_max_relative_speed)
            if separation < boundary_other + boundary_new:
                return False
        else:
            gap = separation - 2.0 * core_radius
            if gap == 0.0:
                return False
            gamma_large = max(other_gamma, gamma)
            gamma_small = min(other_gamma, gamma)
            speed_of_large = gamma_large / (TWO_PI * gap)
            edge_speed_of_small = gamma_small / (TWO_PI * core_radius)
            if speed_of_large > opposite_spin_speed_ratio * edge_speed_of_small:
                return False
    return True


def obstacle_placement_ok(
    candidate: ObstacleTuple,
    placed: Sequence[ObstacleTuple],
    cores: Sequence[CoreTuple],
    start: tuple[float, float],
    goal: tuple[float, float],
    map_config: MapConfig | None = None,
    *,
    width: float | None = None,
    height: float | None = None,
    core_radius: float | None = None,
    clearance_radius: float | None = None,
) -> bool:
    """Whether a new obstacle may be placed: inside the map, at least ``radius + clearance_radius`` from
    start and goal, not overlapping a core (distance > core radius + radius) nor another obstacle.

    :param map_config: the map (:class:`usv_nav.MapConfig`); the keywords are the old way to give its fields
    """
    if (
        type(map_config) is not MapConfig
        or width is not None
        or height is not None
        or core_radius is not None
        or clearance_radius is not None
    ):
        map_config = resolve_map_config(
            map_config, width=width, height=height, core_radius=core_radius, clearance_radius=clearance_radius
        )
    obstacle_x, obstacle_y, radius = candidate
    if not _circle_fits_map_and_clears_start_goal(obstacle_x, obstacle_y, radius, start, goal, map_config):
        return False
    core_radius = map_config.core_radius
    for core_x, core_y, _, _ in cores:
        if distance(core_x, core_y, obstacle_x, obstacle_y) <= core_radius + radius:
            return False
    for other_x, other_y, other_radius in placed:
        if distance(other_x, other_y, obstacle_x, obstacle_y) <= other_radius + radius:
            return False
    return True

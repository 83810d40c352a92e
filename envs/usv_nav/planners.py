"""Classical reactive planners on the navigation observation: Artificial Potential Field (APF) and Bug (BA).

Both act on the same 26-float observation an agent sees (velocity over ground, goal, 11 sonar points, all in
the robot frame, ``(0, 0)`` for a beam without reflection), with the constants of the original code of Lin et
al. (2023) (METHOD section 5). They have Stable-Baselines3's ``predict`` signature so that one evaluation loop
serves planners and learned agents alike. Both are stateless: the action depends on the current observation
only. Under observational noise an empty beam reads as a (phantom) reflection close by; the planners treat
every non-``(0, 0)`` sonar point as an obstacle, as the original code does.

Action index = ``3 * acceleration_index + angular_velocity_index`` over the action sets
``accelerations = (-0.4, 0, 0.4)`` m/s^2 and ``angular_velocities = (-pi/6, 0, pi/6)`` rad/s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

__all__ = ["WALL_FITS", "APFPlanner", "BugPlanner", "ReactivePlanner", "make_planner", "wrap_to_pi"]

DEFAULT_ACCELERATIONS = (-0.4, 0.0, 0.4)
DEFAULT_ANGULAR_VELOCITIES = (-math.pi / 6, 0.0, math.pi / 6)

#: Wall fits of :class:`BugPlanner`: the original code's, or the geometric one for one and two reflections.
WALL_FITS = ("original", "geometric")

# Below this speed the heading is taken as the robot's x axis (the velocity direction is meaningless).
_STANDSTILL_SPEED = 1e-3


def wrap_to_pi(angle: float) -> float:
    """Wrap an angle into ``[-pi, pi)`` by whole turns (exact for the usual case of a single turn)."""
    while angle < -math.pi:
        angle += 2.0 * math.pi
    while angle >= math.pi:
        angle -= 2.0 * math.pi
    return angle


def _nearest_index(options: np.ndarray, value: float) -> int:
    """Index of the option nearest to ``value`` (the first one on a tie)."""
    return int(np.argmin(np.abs(options - value)))


class ReactivePlanner:
    """Common part of the planners: action sets, spaces, and the SB3-style ``predict`` over one or many observations.

    :param accelerations: the linear accelerations of the action set (m/s^2), outer index of the action
    :param angular_velocities: the angular velocities of the action set (rad/s), inner index of the action
    :param num_beams: number of sonar beams in the observation (``4 + 2 * num_beams`` floats)
    :param min_speed: below this speed (m/s) the planner must accelerate
    """

    def __init__(
        self,
        accelerations: Sequence[float] = DEFAULT_ACCELERATIONS,
        angular_velocities: Sequence[float] = DEFAULT_ANGULAR_VELOCITIES,
        num_beams: int = 11,
        min_speed: float = 1.0,
    ) -> None:
        self.accelerations = np.asarray(accelerations, dtype=np.float64)
        self.angular_velocities = np.asarray(angular_velocities, dtype=np.float64)
        if self.accelerations.ndim != 1 or self.accelerations.size == 0:
            raise ValueError(f"accelerations={accelerations!r} must be a non-empty sequence of numbers")
        if self.angular_velocities.ndim != 1 or self.angular_velocities.size == 0:
            raise ValueError(f"angular_velocities={angular_velocities!r} must be a non-empty sequence of numbers")
        if not np.any(self.accelerations > 0.0):
            raise ValueError(f"accelerations={accelerations!r} must contain a positive value (forced acceleration)")
        if not isinstance(num_beams, int | np.integer) or num_beams < 1:
            raise ValueError(f"num_beams={num_beams!r} must be a positive integer")
        if min_speed < 0.0:
            raise ValueError(f"min_speed={min_speed!r} must be >= 0")
        self.num_beams = int(num_beams)
        self.min_speed = float(min_speed)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(4 + 2 * self.num_beams,), dtype=np.float32)
        self.action_space = spaces.Discrete(self.accelerations.size * self.angular_velocities.size)

    # -- one observation -------------------------------------------------------------------------------------------
    def act(self, observation: np.ndarray) -> int:
        """Return the action index for one observation of shape ``(4 + 2 * num_beams,)``."""
        observation = np.asarray(observation, dtype=np.float64)
        if observation.shape != self.observation_space.shape:
            raise ValueError(f"observation shape {observation.shape} does not match {self.observation_space.shape}")
        velocity = observation[0:2]
        goal = observation[2:4]
        sonar_points = observation[4:].reshape(self.num_beams, 2)
        reflections = sonar_points[np.any(sonar_points != 0.0, axis=1)]
        acceleration_index, angular_velocity_index = self._choose(velocity, goal, reflections)
        return acceleration_index * self.angular_velocities.size + angular_velocity_index

    def _choose(self, velocity: np.ndarray, goal: np.ndarray, reflections: np.ndarray) -> tuple[int, int]:
        raise NotImplementedError

    def _forced_acceleration_index(self) -> int:
        """The smallest positive acceleration, used when the robot is too slow."""
        positive = np.where(self.accelerations > 0.0, self.accelerations, np.inf)
        return int(np.argmin(positive))

    # -- SB3 interface -----------------------------------------------------------------------------------------------
    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions for one observation ``(obs_dim,)`` (a 0-d array) or a batch ``(n, obs_dim)`` (shape ``(n,)``).

        The planners are deterministic and stateless: ``deterministic`` and ``episode_start`` are accepted for
        compatibility with Stable-Baselines3 and ``state`` is returned unchanged.
        """
        observations = np.asarray(observation, dtype=np.float64)
        obs_dim = self.observation_space.shape[0]
        if observations.ndim == 1 and observations.shape[0] == obs_dim:
            return np.asarray(self.act(observations), dtype=np.int64), state
        if observations.ndim == 2 and observations.shape[1] == obs_dim:
            return np.array([self.act(row) for row in observations], dtype=np.int64), state
        raise ValueError(
            f"observation of shape {observations.shape} is neither one observation ({obs_dim},) nor a batch (n, {obs_dim})"
        )

    def __repr__(self) -> str:
        return f"{type(self).__name__}(num_beams={self.num_beams}, min_speed={self.min_speed})"


class APFPlanner(ReactivePlanner):
    """Artificial Potential Field planner (Fan et al. 2020 style, with the goal-distance-scaled repulsion).

    The goal attracts with force ``k_att * goal``. Every sonar reflection ``p`` at distance ``d`` repels with
    two terms: ``k_rep * (1/d - 1/d0) * d_goal**n / d**2`` along ``-p/d`` (away from the obstacle) and
    ``(n/2) * k_rep * (1/d - 1/d0)**2 * d_goal**(n-1)`` along ``-goal/d_goal``. The planner turns with the
    angular velocity closest to the angle between the total force and the velocity, and picks the acceleration
    closest to the total force divided by the mass projected on the velocity; below ``min_speed`` only positive
    accelerations are allowed.

    :param attractive_gain: ``k_att``
    :param repulsive_gain: ``k_rep``
    :param mass: robot mass (kg) turning the force into an acceleration
    :param influence_distance: ``d0`` (m)
    :param power: ``n``, the power of the goal distance in the repulsion
    :param cutoff_at_influence_distance: drop reflections farther than ``d0`` (textbook APF). The original code
        applies the formula to every reflection; noise-free sonar points are always within ``d0`` = range, so this
        only matters under noise, and the default (False) keeps the original behaviour.
    :param accelerations: see :class:`ReactivePlanner`
    :param angular_velocities: see :class:`ReactivePlanner`
    :param num_beams: see :class:`ReactivePlanner`
    :param min_speed: see :class:`ReactivePlanner`
    """

    def __init__(
        self,
        attractive_gain: float = 50.0,
        repulsive_gain: float = 500.0,
        mass: float = 500.0,
        influence_distance: float = 10.0,
        power: float = 2.0,
        cutoff_at_influence_distance: bool = False,
        accelerations: Sequence[float] = DEFAULT_ACCELERATIONS,
        angular_velocities: Sequence[float] = DEFAULT_ANGULAR_VELOCITIES,
        num_beams: int = 11,
        min_speed: float = 1.0,
    ) -> None:
        super().__init__(accelerations, angular_velocities, num_beams, min_speed)
        for name, value in (("mass", mass), ("influence_distance", influence_distance)):
            if not value > 0.0:
                raise ValueError(f"{name}={value!r} must be > 0")
        self.attractive_gain = float(attractive_gain)
        self.repulsive_gain = float(repulsive_gain)
        self.mass = float(mass)
        self.influence_distance = float(influence_distance)
        self.power = float(power)
        self.cutoff_at_influence_distance = bool(cutoff_at_influence_distance)

    def total_force(self, goal: np.ndarray, reflections: np.ndarray) -> np.ndarray:
        """Attractive plus repulsive force (robot frame) for a goal and the ``(k, 2)`` sonar reflections."""
        attraction = self.attractive_gain * goal
        repulsion = np.zeros(2)
        goal_distance = float(np.linalg.norm(goal))
        toward_goal = goal / goal_distance if goal_distance > 0.0 else np.zeros(2)
        for point in reflections:
            distance = float(np.linalg.norm(point))
            if self.cutoff_at_influence_distance and distance > self.influence_distance:
                continue
            proximity = 1.0 / distance - 1.0 / self.influence_distance
            away_magnitude = self.repulsive_gain * proximity * goal_distance**self.power / distance**2
            goalward_magnitude = (self.power / 2.0) * self.repulsive_gain * proximity**2 * goal_distance ** (self.power - 1)
            # Summed in beam order, then added to the attraction (the float result decides near-ties).
            repulsion = repulsion + (away_magnitude * (-point / distance) + goalward_magnitude * (-toward_goal))
        return attraction + repulsion

    def _choose(self, velocity: np.ndarray, goal: np.ndarray, reflections: np.ndarray) -> tuple[int, int]:
        force = self.total_force(goal, reflections)
        speed = float(np.linalg.norm(velocity))
        moving = speed > _STANDSTILL_SPEED
        heading = math.atan2(velocity[1], velocity[0]) if moving else 0.0
        turn = wrap_to_pi(math.atan2(force[1], force[0]) - heading)
        angular_velocity_index = _nearest_index(self.angular_velocities, turn)

        direction = velocity / speed if moving else np.array([1.0, 0.0])
        wanted_acceleration = float(np.dot(force / self.mass, direction))
        if speed < self.min_speed:
            allowed = np.where(self.accelerations > 0.0, self.accelerations, -np.inf)
            acceleration_index = _nearest_index(allowed, wanted_acceleration)
        else:
            acceleration_index = _nearest_index(self.accelerations, wanted_acceleration)
        return acceleration_index, angular_velocity_index

    def __repr__(self) -> str:
        return (
            f"APFPlanner(attractive_gain={self.attractive_gain}, repulsive_gain={self.repulsive_gain}, mass={self.mass}, "
            f"influence_distance={self.influence_distance}, power={self.power}, min_speed={self.min_speed})"
        )


class BugPlanner(ReactivePlanner):
    """Bug-algorithm planner: head for the goal when its direction is clear, otherwise follow the wall.

    The obstacle span is the angular range of the sonar reflections widened by ``angle_margin`` on both sides
    (a side that reaches the edge of the sonar fan, ``+-detect_angle/2``, is treated as open to +-pi). If the
    goal direction is outside the span (or nothing is seen), the planner turns toward the goal at full
    acceleration. Otherwise it fits a wall to the reflections (least-squares ``y = m x + c``, a vertical line when
    the fit is ill-conditioned; one and two reflections as in the original code by default, see
    :meth:`fit_wall`), orients the wall tangent along the velocity, and turns onto it; closer than
    ``follow_distance`` it turns at the full rate toward the tangent. Wall following holds the speed
    (zero acceleration) unless the robot is slower than ``min_speed``.

    :param follow_distance: wall-following distance (m)
    :param angle_margin: margin (rad) added on both sides of the obstacle span
    :param detect_angle: total angle of the sonar fan (rad)
    :param accelerations: see :class:`ReactivePlanner`
    :param angular_velocities: see :class:`ReactivePlanner`
    :param num_beams: see :class:`ReactivePlanner`
    :param min_speed: see :class:`ReactivePlanner`
    :param wall_fit: ``"original"`` (default: the original code's handling of one and two reflections, which
        the recorded outcomes need; see :meth:`fit_wall`) or ``"geometric"`` (the wall through the points)
    """

    def __init__(
        self,
        follow_distance: float = 5.0,
        angle_margin: float = math.radians(10.0),
        detect_angle: float = 2.0 * math.pi / 3.0,
        accelerations: Sequence[float] = DEFAULT_ACCELERATIONS,
        angular_velocities: Sequence[float] = DEFAULT_ANGULAR_VELOCITIES,
        num_beams: int = 11,
        min_speed: float = 1.0,
        wall_fit: str = "original",
    ) -> None:
        super().__init__(accelerations, angular_velocities, num_beams, min_speed)
        if wall_fit not in WALL_FITS:
            raise ValueError(f"wall_fit={wall_fit!r} is not a wall fit; allowed: {', '.join(map(repr, WALL_FITS))}")
        self.wall_fit = wall_fit
        if not follow_distance > 0.0:
            raise ValueError(f"follow_distance={follow_distance!r} must be > 0")
        if not 0.0 < detect_angle <= 2.0 * math.pi:
            raise ValueError(f"detect_angle={detect_angle!r} must be in (0, 2*pi]")
        self.follow_distance = float(follow_distance)
        self.angle_margin = float(angle_margin)
        self.detect_angle = float(detect_angle)

    def goal_is_clear(self, goal: np.ndarray, reflections: np.ndarray) -> bool:
        """Whether the goal direction lies outside the (widened) angular span of the reflections."""
        if len(reflections) == 0:
            return True
        angles = np.arctan2(reflections[:, 1], reflections[:, 0])
        upper = wrap_to_pi(float(angles.max()) + self.angle_margin)
        lower = wrap_to_pi(float(angles.min()) - self.angle_margin)
        if upper >= 0.5 * self.detect_angle:
            upper = math.pi
        if lower <= -0.5 * self.detect_angle:
            lower = -math.pi
        goal_angle = math.atan2(goal[1], goal[0])
        return goal_angle < lower or goal_angle > upper

    def fit_wall(self, reflections: np.ndarray) -> tuple[np.ndarray, float]:
        """Wall tangent (not normalised, sign arbitrary) and distance from the robot for ``(k, 2)`` reflections.

        With ``wall_fit="original"`` one and two reflections are handled as in the original code, which uses the
        rows ``(x, 1)`` of its regression matrix in place of the points ``(x, y)``: one point gives the tangent
        ``(-1, x)`` at distance ``hypot(x, 1)``; two points give the tangent ``(x1 - x0, 0)`` at distance 1 (NaN
        when ``x1 == x0``, which then never counts as too close). ``wall_fit="geometric"`` uses the points.
        Three or more reflections: least squares ``y = m x + c`` (distance ``|c| / hypot(1, m)``), or a wall
        along the robot's y axis at ``|mean x|`` when the normal matrix is ill-conditioned.
        """
        count = len(reflections)
        if count == 0:
            raise ValueError("fit_wall needs at least one reflection")
        if self.wall_fit == "original" and count <= 2:
            rows = np.column_stack([reflections[:, 0], np.ones(count)])
            if count == 1:
                return np.array([-rows[0, 1], rows[0, 0]]), float(np.linalg.norm(rows[0]))
            tangent = rows[1] - rows[0]
            length = float(np.linalg.norm(tangent))
            if length == 0.0:
                return np.zeros(2), math.nan
            return tangent, abs(rows[0, 0] * tangent[1] - rows[0, 1] * tangent[0]) / length
        if count == 1 or (count == 2 and np.array_equal(reflections[0], reflections[1])):
            point = reflections[0]
            return np.array([-point[1], point[0]]), float(np.linalg.norm(point))
        if count == 2:
            first, tangent = reflections[0], reflections[1] - reflections[0]
            return tangent, abs(first[0] * tangent[1] - first[1] * tangent[0]) / float(np.linalg.norm(tangent))
        design = np.column_stack([reflections[:, 0], np.ones(count)])  # y = slope * x + intercept
        normal_matrix = design.T @ design
        singular_values = np.linalg.svd(normal_matrix, compute_uv=False)
        if singular_values[1] < 1e-3 * singular_values[0]:
            # All x nearly equal: the wall is (nearly) parallel to the robot's y axis.
            return np.array([0.0, 1.0]), abs(float(np.mean(reflections[:, 0])))
        slope, intercept = np.linalg.solve(normal_matrix, design.T @ reflections[:, 1])
        # Distance from the origin to the line y = slope*x + intercept.
        return np.array([1.0, slope]), abs(float(intercept)) / math.hypot(1.0, slope)

    def _choose(self, velocity: np.ndarray, goal: np.ndarray, reflections: np.ndarray) -> tuple[int, int]:
        if self.goal_is_clear(goal, reflections):
            return self._move_to_goal(velocity, goal)
        return self._follow_wall(velocity, reflections)

    def _move_to_goal(self, velocity: np.ndarray, goal: np.ndarray) -> tuple[int, int]:
        moving = float(np.linalg.norm(velocity)) >= _STANDSTILL_SPEED
        heading = math.atan2(velocity[1], velocity[0]) if moving else 0.0
        turn = wrap_to_pi(math.atan2(goal[1], goal[0]) - heading)
        return int(np.argmax(self.accelerations)), _nearest_index(self.angular_velocities, turn)

    def _follow_wall(self, velocity: np.ndarray, reflections: np.ndarray) -> tuple[int, int]:
        tangent, wall_distance = self.fit_wall(reflections)
        if float(np.dot(tangent, velocity)) < 0.0:
            tangent = -tangent
        turn = wrap_to_pi(math.atan2(tangent[1], tangent[0]) - math.atan2(velocity[1], velocity[0]))
        if wall_distance < self.follow_distance:
            angular_velocity_index = int(
                np.argmax(self.angular_velocities) if turn > 0.0 else np.argmin(self.angular_velocities)
            )
        else:
            angular_velocity_index = _nearest_index(self.angular_velocities, turn)
        if float(np.linalg.norm(velocity)) < self.min_speed:
            acceleration_index = self._forced_acceleration_index()
        else:
            acceleration_index = int(np.argmin(np.abs(self.accelerations)))
        return acceleration_index, angular_velocity_index

    def __repr__(self) -> str:
        return (
            f"BugPlanner(follow_distance={self.follow_distance}, angle_margin={self.angle_margin}, "
            f"detect_angle={self.detect_angle}, min_speed={self.min_speed}, wall_fit={self.wall_fit!r})"
        )


def make_planner(name: str, **kwargs: Any) -> ReactivePlanner:
    """Build a planner by name: ``"apf"`` or ``"bug"`` (also ``"ba"``), case-insensitive."""
    key = str(name).lower()
    if key == "apf":
        return APFPlanner(**kwargs)
    if key in ("bug", "ba"):
        return BugPlanner(**kwargs)
    raise ValueError(f"name={name!r} is not a planner; choose 'apf' or 'bug'")

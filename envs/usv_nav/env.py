"""The marine navigation environment of Lin et al. (IROS 2023) as a Gymnasium ``Env``: ``MarineNavEnv``."""

from __future__ import annotations

import math
import operator
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from usv_nav._arguments import check_count, check_real
from usv_nav.core import (
    TWO_PI,
    RobotState,
    action_energy,
    advance_robot,
    beam_angles,
    collides,
    flow_velocity,
    sonar_scan,
    vector_norm,
    wrap_angle,
)
from usv_nav.map_config import MAP_FIELDS, MapConfig, resolve_map_config
from usv_nav.scenario import Scenario, ScenarioError, as_scenario, generate_scenario

OUTCOMES = ("running", "success", "collision", "timeout")


class _MapField:
    """A read-only attribute of the environment that is a field of its ``map_config`` (``env.num_cores``, ...)."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, instance: Any, owner: type | None = None) -> Any:
        if instance is None:
            return self
        return getattr(instance.map_config, self.name)

    def __set__(self, instance: Any, value: Any) -> None:
        raise AttributeError(
            f"{self.name} is a field of the environment's map_config, fixed at construction: "
            f"construct MarineNavEnv({self.name}=...) or MarineNavEnv(map_config=...) instead"
        )


class MarineNavEnv(gym.Env):
    r"""Navigation of an unmanned surface vehicle (USV) through vortex currents and obstacles to a goal.

    The simulator of Lin, McConnell & Englot, "Robust Unmanned Surface Vehicle Navigation with
    Distributional Reinforcement Learning" (IROS 2023), re-implemented to behave step for step like
    the original (checked against data recorded from it, see ``docs/simulator.md``). A 50 m x 50 m
    sea without walls holds Rankine vortex cores whose currents push the robot, and circular
    obstacles. The robot steers by choosing an acceleration and a turning rate; it observes its
    velocity over ground, the goal and 11 sonar reflections, all in its own frame.

    ## Action space

    ``Discrete(9)``: action ``3 * i_a + i_w`` applies acceleration ``a[i_a]`` and angular velocity
    ``w[i_w]`` for one second (10 sub-steps of 0.1 s):

    | action | a (m/s^2) | w (rad/s) | energy |
    |---|---|---|---|
    | 0 | -0.4 | -pi/6 | 2 |
    | 1 | -0.4 | 0 | 1 |
    | 2 | -0.4 | +pi/6 | 2 |
    | 3 | 0 | -pi/6 | 1 |
    | 4 | 0 | 0 | 0 |
    | 5 | 0 | +pi/6 | 1 |
    | 6 | +0.4 | -pi/6 | 2 |
    | 7 | +0.4 | 0 | 1 |
    | 8 | +0.4 | +pi/6 | 2 |

    (With other ``accelerations`` / ``angular_velocities`` there are ``len(a) * len(w)`` actions,
    index ``i_a * len(w) + i_w``.)

    ## Observation space

    ``Box(float32, shape=(4 + 2 * num_beams,))`` = 26 values by default, all in the robot frame
    (x along the heading, y to the left):

    | index | observation | min | max |
    |---|---|---|---|
    | 0, 1 | velocity over ground (m/s) | -velocity_bound | velocity_bound |
    | 2, 3 | goal position (m) | -inf | inf |
    | 4 + 2i, 5 + 2i | sonar reflection point of beam i (m), (0, 0) without reflection | -sonar_range | sonar_range |

    ``velocity_bound`` is ``max_speed + 3 * core_edge_speed_range[1]`` (32 m/s). It is a practical,
    not a proven bound: the placement rules keep cores apart except opposite-spin pairs that overlap
    (accepted, as in the original), which reach nearly twice the edge speed between them; the largest
    flow speed found on 6,000 random 4- and 8-core scenarios is 17.9 m/s, and every recorded original
    scenario stays below 12 m/s.
    Beam ``i`` points at ``heading - sonar_angle/2 + i * sonar_angle/(num_beams - 1)`` (-60 deg to
    +60 deg in 12 deg steps) and reports the nearest obstacle surface within ``sonar_range`` (10 m).
    ``env.unwrapped.observation_channels`` names the slices: ``{"velocity": slice(0, 2), "goal":
    slice(2, 4), "sonar": slice(4, 26)}``. The state is
    computed in float64; :meth:`observe` returns the observation in any dtype.

    ## Dynamics

    In each of the ``n_substeps`` sub-steps of length ``dt``, in this order: velocity over ground
    ``= speed * (cos theta, sin theta) + flow(x, y)``; position ``+= velocity * dt``; ``speed += (a - k
    * speed) * dt`` with ``k = max(a) / max_speed = 0.2``, clipped to ``[0, max_speed]``; ``theta += w *
    dt`` wrapped to ``[0, 2 pi)``. The flow is the sum over cores of the Rankine vortex speed
    ``Gamma d / (2 pi r^2)`` inside the core radius ``r`` and ``Gamma / (2 pi d)`` outside, tangential
    to the core (zero exactly at a centre). The observed velocity is the one of the last sub-step,
    rotated into the frame of the new heading.

    ## Rewards

    Per action: ``timestep_penalty (-1) + (d_before - d_after)`` with ``d`` the distance to the goal,
    plus ``collision_penalty (-50)`` on collision or ``goal_reward (+100)`` on reaching the goal.
    ``info["energy"]`` is ``|a| / max(a) + |w| / max(w)`` of the action (0, 1 or 2).

    ## Starting state

    Drawn from ``self.np_random`` at every reset (see :func:`usv_nav.scenario.generate_scenario`):
    start and goal ~ U[2, 48]^2, redrawn (up to 500 times) until they are more than
    ``min_start_goal_distance`` apart; ``num_cores`` vortex cores (edge speed ~ U[5, 10] m/s, random
    spin, centres kept 10.5 m from start and goal and apart by the original rules) and
    ``num_obstacles`` obstacles (radius ~ U[1, 3] m, centre ~ U[5, 45]^2, kept ``radius + 10`` m from
    start and goal, not overlapping cores or each other), 500 draws each; heading ~ U[0, 2 pi), speed
    ~ U[0, 2] m/s. ``reset(options={"scenario": s})`` starts from a given scenario instead: a
    :class:`usv_nav.Scenario`, a dict in our JSON format, or one entry of the original
    ``eval_config.json``.

    ## Episode end

    Checked after the sub-steps of each action (``check_collision_every_substep=True`` also checks
    collisions after every sub-step and stops the robot there), collision first:

    1. collision: the robot centre is within ``obstacle radius + robot_radius (0.8 m)`` of ANY obstacle
       centre -> ``terminated``, ``info["outcome"] = "collision"``;
    2. goal: distance to the goal ``<= goal_radius (2 m)`` -> ``terminated``, outcome ``"success"``;
    3. time limit: the ``max_episode_steps``-th action (1000) -> ``truncated`` (not terminated: value
       targets bootstrap through it), outcome ``"timeout"``.

    Leaving the map is allowed and not an event.

    ## Info

    At reset and at every step: ``outcome`` (``"running"``, ``"success"``, ``"collision"``,
    ``"timeout"``), ``energy`` of the action (0.0 at reset), ``distance_to_goal`` (m),
    ``nearest_obstacle_distance`` (m, nearest sonar reflection; ``inf`` if no beam reflects),
    ``state`` (dict ``x``, ``y``, ``theta``, ``speed``), ``episode_step`` (actions so far); at reset
    also ``scenario`` (the :class:`usv_nav.Scenario` of the episode).

    ## Arguments

    ``gymnasium.make("usv_nav/MarineNav-v0")`` is the paper preset (4 cores, 6 obstacles, start and
    goal more than 30 m apart); ``"usv_nav/MarineNavOriginal-v0"`` the original default (8 cores, 5
    obstacles, 25 m). Every argument below can be passed to either.

    The map arguments ``num_cores`` ... ``clearance_radius`` are the fields of one :class:`usv_nav.MapConfig`:
    give them one by one (``None`` takes the default, shown in brackets) or as ``map_config``; when both are
    given they must agree. ``env.map_config`` holds the result and ``env.num_cores`` etc. read its fields.

    :param num_cores: number of vortex cores to place (>= 0; fewer if they do not fit in 500 draws) [4]
    :param num_obstacles: number of obstacles to place (>= 0; fewer if they do not fit in 500 draws) [6]
    :param min_start_goal_distance: start and goal are redrawn until more than this apart (m, >= 0) [30]
    :param width: map size in x (m); start/goal and obstacle draws keep 2 m and 5 m from its edges [50]
    :param height: map size in y (m) [50]
    :param core_radius: radius of the vortex cores (m, > 0) [0.5]
    :param core_edge_speed_range: range (low, high) of the cores' edge speed (m/s, 0 < low <= high) [(5, 10)]
    :param same_spin_max_relative_speed: placement rule ``v_rel_max`` for cores spinning the same way (m/s, > 0) [1]
    :param opposite_spin_speed_ratio: placement rule ``p`` for cores spinning opposite ways (> 0) [0.8]
    :param obstacle_radius_range: range (low, high) of obstacle radii (m, 0 < low <= high) [(1, 3)]
    :param clearance_radius: cores and obstacles keep this far (plus their radius) from start and goal (m, >= 0) [10]
    :param goal_radius: the goal is reached within this distance (m, > 0)
    :param robot_radius: collision radius of the robot (m, >= 0)
    :param max_speed: largest forward speed (m/s, > 0)
    :param accelerations: the accelerations a robot can choose (m/s^2, max > 0)
    :param angular_velocities: the angular velocities a robot can choose (rad/s, max > 0)
    :param dt: sub-step length (s, > 0)
    :param n_substeps: sub-steps per action (>= 1)
    :param num_beams: sonar beams (>= 1)
    :param sonar_angle: angular width covered by the beams (rad, in (0, 2 pi])
    :param sonar_range: sonar range (m, > 0)
    :param vertical_beam_tolerance: a beam within this angle (rad) of vertical is traced as exactly
        vertical, as the original does (1e-3); 0 gives exact geometry
    :param timestep_penalty: reward added every action (-1)
    :param collision_penalty: reward added on collision (-50)
    :param goal_reward: reward added on reaching the goal (+100)
    :param max_episode_steps: actions until the episode is truncated (>= 1)
    :param check_collision_every_substep: also check collisions after every sub-step (default off, as in
        the original, where a fast pass can cut through an obstacle's edge between two checks)
    :param velocity_bound: bound of the velocity entries of ``observation_space`` (m/s); default
        ``max_speed + 3 * core_edge_speed_range[1]`` (hand-made scenarios with cores packed closer than
        the placement rules allow can exceed it: pass a larger bound for those)
    :param render_mode: ``None`` or ``"rgb_array"``
    :param map_config: the map as one :class:`usv_nav.MapConfig` (or a mapping of its fields), instead of the
        map arguments above

    ## Version history

    * v0: first version; reproduces the original simulator (Lin et al. 2023) step for step except for
      its known bugs: the sonar reports the nearest obstacle, collisions are tested against every
      obstacle, the flow at a core centre is zero, the time limit is a truncation.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    num_cores = _MapField()
    num_obstacles = _MapField()
    min_start_goal_distance = _MapField()
    width = _MapField()
    height = _MapField()
    core_radius = _MapField()
    core_edge_speed_range = _MapField()
    same_spin_max_relative_speed = _MapField()
    opposite_spin_speed_ratio = _MapField()
    obstacle_radius_range = _MapField()
    clearance_radius = _MapField()

    def __init__(
        self,
        num_cores: int | None = None,
        num_obstacles: int | None = None,
        min_start_goal_distance: float | None = None,
        width: float | None = None,
        height: float | None = None,
        core_radius: float | None = None,
        core_edge_speed_range: tuple[float, float] | None = None,
        same_spin_max_relative_speed: float | None = None,
        opposite_spin_speed_ratio: float | None = None,
        obstacle_radius_range: tuple[float, float] | None = None,
        clearance_radius: float | None = None,
        goal_radius: float = 2.0,
        robot_radius: float = 0.8,
        max_speed: float = 2.0,
        accelerations: Sequence[float] = (-0.4, 0.0, 0.4),
        angular_velocities: Sequence[float] = (-math.pi / 6, 0.0, math.pi / 6),
        dt: float = 0.1,
        n_substeps: int = 10,
        num_beams: int = 11,
        sonar_angle: float = 2 * math.pi / 3,
        sonar_range: float = 10.0,
        vertical_beam_tolerance: float = 1e-3,
        timestep_penalty: float = -1.0,
        collision_penalty: float = -50.0,
        goal_reward: float = 100.0,
        max_episode_steps: int = 1000,
        check_collision_every_substep: bool = False,
        velocity_bound: float | None = None,
        render_mode: str | None = None,
        map_config: MapConfig | Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__()
        self.map_config = resolve_map_config(
            map_config,
            num_cores=num_cores,
            num_obstacles=num_obstacles,
            min_start_goal_distance=min_start_goal_distance,
            width=width,
            height=height,
            core_radius=core_radius,
            core_edge_speed_range=core_edge_speed_range,
            same_spin_max_relative_speed=same_spin_max_relative_speed,
            opposite_spin_speed_ratio=opposite_spin_speed_ratio,
            obstacle_radius_range=obstacle_radius_range,
            clearance_radius=clearance_radius,
        )
        # read once per step: a plain attribute rather than the map_config field (the hot loop)
        self._core_radius = self.map_config.core_radius
        self.goal_radius = check_real("goal_radius", goal_radius, minimum=0.0, strict=True)
        self.robot_radius = check_real("robot_radius", robot_radius, minimum=0.0)
        self.max_speed = check_real("max_speed", max_speed, minimum=0.0, strict=True)
        self.accelerations = _action_set("accelerations", accelerations)
        self.angular_velocities = _action_set("angular_velocities", angular_velocities)
        self.dt = check_real("dt", dt, minimum=0.0, strict=True)
        self.n_substeps = check_count("n_substeps", n_substeps, minimum=1)
        self.num_beams = check_count("num_beams", num_beams, minimum=1)
        self.sonar_angle = check_real("sonar_angle", sonar_angle, minimum=0.0, strict=True)
        if self.sonar_angle > TWO_PI:
            raise ValueError(f"sonar_angle={sonar_angle!r} must be in (0, 2*pi]")
        self.sonar_range = check_real("sonar_range", sonar_range, minimum=0.0, strict=True)
        self.vertical_beam_tolerance = check_real("vertical_beam_tolerance", vertical_beam_tolerance, minimum=0.0)
        self.timestep_penalty = check_real("timestep_penalty", timestep_penalty)
        self.collision_penalty = check_real("collision_penalty", collision_penalty)
        self.goal_reward = check_real("goal_reward", goal_reward)
        self.max_episode_steps = check_count("max_episode_steps", max_episode_steps, minimum=1)
        if not isinstance(check_collision_every_substep, (bool, np.bool_)):
            raise ValueError(f"check_collision_every_substep={check_collision_every_substep!r} must be True or False")
        self.check_collision_every_substep = bool(check_collision_every_substep)
        # the flow stays below three edge speeds: two overlapping opposite-spin cores give nearly two
        # between them, the other cores are kept apart (largest flow found: 17.9 m/s in 6,000 scenarios)
        default_bound = self.max_speed + 3.0 * self.core_edge_speed_range[1]
        if velocity_bound is None:
            self.velocity_bound = default_bound
        else:
            self.velocity_bound = check_real("velocity_bound", velocity_bound, minimum=self.max_speed)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode={render_mode!r} is not supported; use None or one of {self.metadata['render_modes']}"
            )
        self.render_mode = render_mode

        # derived constants of the robot
        self.drag = max(self.accelerations) / self.max_speed
        n_w = len(self.angular_velocities)
        self._action_table = [(a, w) for a in self.accelerations for w in self.angular_velocities]
        max_a, max_w = max(self.accelerations), max(self.angular_velocities)
        self._action_energy = [action_energy(a, w, max_a, max_w) for a, w in self._action_table]
        self._n_actions = len(self._action_table)
        self._n_angular = n_w
        self._beam_angles = beam_angles(self.num_beams, self.sonar_angle)
        self._beam_cos = [math.cos(angle) for angle in self._beam_angles]
        self._beam_sin = [math.sin(angle) for angle in self._beam_angles]

        # spaces
        self.action_space = spaces.Discrete(self._n_actions)
        size = 4 + 2 * self.num_beams
        high = np.empty(size, dtype=np.float32)
        high[0:2] = self.velocity_bound
        high[2:4] = np.inf
        high[4:] = self.sonar_range
        self.observation_space = spaces.Box(low=-high, high=high, shape=(size,), dtype=np.float32)
        self.observation_channels = {"velocity": slice(0, 2), "goal": slice(2, 4), "sonar": slice(4, size)}

        # episode state (filled by reset)
        self.scenario: Scenario | None = None
        self._cores: list[tuple[float, float, bool, float]] = []
        self._obstacles: list[tuple[float, float, float]] = []
        self._goal = (0.0, 0.0)
        self._x = self._y = self._theta = self._speed = 0.0
        self._velocity = (0.0, 0.0)
        self._observation: list[float] = [0.0] * size
        self._distance_to_goal = 0.0
        self._nearest_obstacle = math.inf
        self.elapsed_steps = 0
        self.outcome = "running"
        #: positions (x, y) after each sub-step of the last action
        self.last_substep_positions: list[tuple[float, float]] = []
        #: positions (x, y) at reset and after each action of the episode
        self.trajectory: list[tuple[float, float]] = []
        self._figure = None

    # ------------------------------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: from a random scenario drawn from ``self.np_random``, or from
        ``options["scenario"]`` (a :class:`usv_nav.Scenario`, a dict in our JSON format or an original
        ``eval_config.json`` entry). Other keys of ``options`` are ignored (wrappers use their own)."""
        super().reset(seed=seed)
        given = None if options is None else options.get("scenario")
        if given is None:
            scenario = generate_scenario(self.np_random, self.map_config, max_speed=self.max_speed)
        else:
            scenario = as_scenario(given, where="reset(options={'scenario': ...})")
            self._check_scenario(scenario)
        self._start(scenario)
        info = self._info(0.0)
        info["scenario"] = scenario
        return np.array(self._observation, dtype=np.float32), info

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply one action (``n_substeps`` sub-steps), then check collision, goal and the time limit."""
        if self.scenario is None:
            raise RuntimeError("MarineNavEnv.step() called before reset()")
        try:
            index = operator.index(action)
        except TypeError:
            index = _action_from_array(action)
        if index < 0 or index >= self._n_actions:
            raise ValueError(f"action={action!r} is not in the action space: use an integer in [0, {self._n_actions - 1}]")
        acceleration, angular_velocity = self._action_table[index]
        goal_x, goal_y = self._goal
        distance_before = self._distance_to_goal
        substeps: list[tuple[float, float]] = []
        collided = False
        if self.check_collision_every_substep:
            state = (self._x, self._y, self._theta, self._speed, self._velocity[0], self._velocity[1])
            for _ in range(self.n_substeps):
                state = advance_robot(
                    *state[:4],
                    acceleration,
                    angular_velocity,
                    self._cores,
                    self._core_radius,
                    self.dt,
                    1,
                    self.drag,
                    self.max_speed,
                    substeps,
                )
                if collides(state[0], state[1], self._obstacles, self.robot_radius):
                    collided = True
                    break
            x, y, theta, speed, velocity_x, velocity_y = state
        else:
            x, y, theta, speed, velocity_x, velocity_y = advance_robot(
                self._x,
                self._y,
                self._theta,
                self._speed,
                acceleration,
                angular_velocity,
                self._cores,
                self._core_radius,
                self.dt,
                self.n_substeps,
                self.drag,
                self.max_speed,
                substeps,
            )
            collided = collides(x, y, self._obstacles, self.robot_radius)
        self._x, self._y, self._theta, self._speed = x, y, theta, speed
        self._velocity = (velocity_x, velocity_y)
        self.last_substep_positions = substeps
        self.trajectory.append((x, y))
        self.elapsed_steps += 1
        distance_after = vector_norm(goal_x - x, goal_y - y)
        self._distance_to_goal = distance_after
        self._update_observation()

        reward = self.timestep_penalty
        reward += distance_before - distance_after
        terminated = truncated = False
        if collided:
            reward += self.collision_penalty
            terminated = True
            outcome = "collision"
        elif distance_after <= self.goal_radius:
            reward += self.goal_reward
            terminated = True
            outcome = "success"
        elif self.elapsed_steps >= self.max_episode_steps:
            truncated = True
            outcome = "timeout"
        else:
            outcome = "running"
        self.outcome = outcome
        info = {
            "outcome": outcome,
            "energy": self._action_energy[index],
            "distance_to_goal": distance_after,
            "nearest_obstacle_distance": self._nearest_obstacle,
            "state": {"x": x, "y": y, "theta": theta, "speed": speed},
            "episode_step": self.elapsed_steps,
        }
        return np.array(self._observation, dtype=np.float32), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """``render_mode="rgb_array"``: the scenario, flow field, sonar and trajectory so far as an RGB array."""
        if self.render_mode is None:
            gym.logger.warn("MarineNavEnv.render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if self.scenario is None:
            raise RuntimeError("MarineNavEnv.render() called before reset()")
        from usv_nav.render import render_rgb_array

        return render_rgb_array(self)

    def close(self) -> None:
        self._figure = None
        super().close()

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Unpickle (checkpoints pickle the training environments whole). A state pickled before ``map_config``
        existed holds the map fields as attributes: they become its ``map_config``, so old checkpoints resume."""
        state = dict(state)
        if "map_config" not in state:
            state["map_config"] = MapConfig(**{name: state.pop(name) for name in MAP_FIELDS if name in state})
        state.setdefault("_core_radius", state["map_config"].core_radius)
        self.__dict__.update(state)

    # ------------------------------------------------------------------------------------------ state
    @property
    def robot_state(self) -> RobotState:
        """The robot's float64 state: position, heading, speed and world-frame velocity over ground."""
        return RobotState(self._x, self._y, self._theta, self._speed, self._velocity[0], self._velocity[1])

    @property
    def goal(self) -> tuple[float, float]:
        """Goal position (world frame)."""
        return self._goal

    @property
    def cores(self) -> list[tuple[float, float, bool, float]]:
        """Vortex cores of the episode as tuples ``(x, y, clockwise, gamma)``."""
        return list(self._cores)

    @property
    def obstacles(self) -> list[tuple[float, float, float]]:
        """Obstacles of the episode as tuples ``(x, y, radius)``."""
        return list(self._obstacles)

    @property
    def beam_angles(self) -> list[float]:
        """Beam directions relative to the heading (rad)."""
        return list(self._beam_angles)

    @property
    def action_table(self) -> list[tuple[float, float]]:
        """``(acceleration, angular_velocity)`` of every action index."""
        return list(self._action_table)

    def observe(self, dtype: Any = np.float32) -> np.ndarray:
        """The current observation (the one the last ``reset``/``step`` returned) in ``dtype``; with
        ``np.float64`` it is the internal value before rounding to float32."""
        return np.array(self._observation, dtype=dtype)

    def flow_at(self, x: float, y: float) -> tuple[float, float]:
        """Flow velocity of the current scenario at a world point (m/s)."""
        return flow_velocity(float(x), float(y), self._cores, self._core_radius)

    def energy_of(self, action: int) -> float:
        """Energy of an action index: ``|a| / max(a) + |w| / max(w)``."""
        return self._action_energy[operator.index(action)]

    # ------------------------------------------------------------------------------------------ internals
    def _check_scenario(self, scenario: Scenario) -> None:
        where = f"scenario {scenario.name!r}" if scenario.name is not None else "scenario"
        scenario.check_values(where)
        for argument, recorded in scenario.parameters.items():
            if not hasattr(self, argument):
                continue
            ours = getattr(self, argument)
            if isinstance(ours, tuple):
                try:
                    same = len(ours) == len(recorded) and all(float(a) == float(b) for a, b in zip(ours, recorded))
                except TypeError:
                    same = False
            else:
                same = float(ours) == float(recorded)
            if not same:
                raise ValueError(
                    f"{where} was recorded with {argument}={recorded!r} but this environment has {argument}={ours!r}; "
                    f"construct MarineNavEnv({argument}={recorded!r}) to run it"
                )
        if scenario.initial_speed > self.max_speed:
            raise ScenarioError(
                f"{where}: initial_speed={scenario.initial_speed!r} exceeds max_speed={self.max_speed!r} of this environment"
            )

    def _start(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self._cores = [c.as_tuple() for c in scenario.cores]
        self._obstacles = [o.as_tuple() for o in scenario.obstacles]
        self._goal = (float(scenario.goal[0]), float(scenario.goal[1]))
        self._x, self._y = float(scenario.start[0]), float(scenario.start[1])
        self._theta = wrap_angle(float(scenario.initial_heading))
        self._speed = float(scenario.initial_speed)
        flow_x, flow_y = flow_velocity(self._x, self._y, self._cores, self._core_radius)
        self._velocity = (self._speed * math.cos(self._theta) + flow_x, self._speed * math.sin(self._theta) + flow_y)
        self._distance_to_goal = vector_norm(self._goal[0] - self._x, self._goal[1] - self._y)
        self.elapsed_steps = 0
        self.outcome = "running"
        self.last_substep_positions = []
        self.trajectory = [(self._x, self._y)]
        self._update_observation()

    def _update_observation(self) -> None:
        x, y, theta = self._x, self._y, self._theta
        cos_theta = math.cos(theta)
        sin_theta = math.sin(theta)
        velocity_x, velocity_y = self._velocity
        goal_dx = self._goal[0] - x
        goal_dy = self._goal[1] - y
        sonar, nearest = sonar_scan(
            x,
            y,
            theta,
            self._obstacles,
            self._beam_angles,
            self.sonar_range,
            self.vertical_beam_tolerance,
            self._beam_cos,
            self._beam_sin,
        )
        self._nearest_obstacle = nearest
        self._observation = [
            cos_theta * velocity_x + sin_theta * velocity_y,
            cos_theta * velocity_y - sin_theta * velocity_x,
            cos_theta * goal_dx + sin_theta * goal_dy,
            cos_theta * goal_dy - sin_theta * goal_dx,
            *sonar,
        ]

    def _info(self, energy: float) -> dict[str, Any]:
        return {
            "outcome": self.outcome,
            "energy": energy,
            "distance_to_goal": self._distance_to_goal,
            "nearest_obstacle_distance": self._nearest_obstacle,
            "state": {"x": self._x, "y": self._y, "theta": self._theta, "speed": self._speed},
            "episode_step": self.elapsed_steps,
        }


# ----------------------------------------------------------------------------------------------------
# Argument validation
# ----------------------------------------------------------------------------------------------------


def _action_set(name: str, value: Any) -> tuple[float, ...]:
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)) or len(value) == 0:
        raise ValueError(f"{name}={value!r} must be a non-empty sequence of numbers with a positive maximum")
    numbers = tuple(check_real(f"{name}[{i}]", v) for i, v in enumerate(value))
    if max(numbers) <= 0.0:
        raise ValueError(f"{name}={value!r} must have a positive maximum (it scales the energy and the drag)")
    if not math.isfinite(max(abs(number) for number in numbers) / max(numbers)):
        raise ValueError(
            f"{name}={value!r}: the largest magnitude divided by the maximum (an action's energy) overflows; "
            "use a maximum that is not negligibly small"
        )
    return numbers


def _action_from_array(action: Any) -> int:
    array = np.asarray(action)
    if array.size == 1 and np.issubdtype(array.dtype, np.integer):
        return int(array.reshape(-1)[0])
    raise ValueError(f"action={action!r} must be an integer action index")

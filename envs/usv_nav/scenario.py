"""Scenarios of the marine navigation task: the ``Scenario`` type, random generation, JSON files, suites.

A scenario fixes everything an episode starts from: vortex cores, obstacles, start, goal and the robot's
initial heading and speed. Three representations are understood everywhere a scenario is accepted
(``MarineNavEnv.reset(options={"scenario": s})``, :func:`load_scenarios`):

* a :class:`Scenario` object;
* a dict in our JSON format (see :meth:`Scenario.to_dict`);
* one entry of the original simulator's ``eval_config.json`` (``{"env": {...}, "robot": {...}}``).

Files written here are written atomically (temporary file in the same folder, then ``os.replace``). This module
depends on :mod:`usv_nav.core` and :mod:`usv_nav.map_config` only; the evaluation suites, which are defined by the
environment's resets, live in :mod:`usv_nav.suite`.
"""

from __future__ import annotations

import importlib
import json
import math
import os
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from usv_nav._atomic import atomic_write_json
from usv_nav.core import TWO_PI, core_placement_ok, obstacle_placement_ok
from usv_nav.map_config import OBSTACLE_MARGIN, START_GOAL_MARGIN, MapConfig, resolve_map_config

FORMAT_NAME = "usv_nav.scenarios"
FORMAT_VERSION = 1

# START_GOAL_MARGIN and OBSTACLE_MARGIN (the generator's margins) are defined in usv_nav.map_config.
#: Draws the original generator makes for start/goal, for the cores and for the obstacles (each).
MAX_DRAWS = 500
#: Largest magnitude of any number of a scenario (positions in m, circulations, radii, heading, speed): larger
#: values only overflow the dynamics (a circulation of 1e300 makes the flow, then the position, infinite).
MAX_SCENARIO_MAGNITUDE = 1.0e6

#: Parameters an original ``eval_config.json`` entry records, under our argument names, with the
#: original field that holds each (checked against the environment when such a scenario is loaded).
ORIGINAL_PARAMETER_FIELDS: dict[str, tuple[str, str]] = {
    "core_radius": ("env", "r"),
    "goal_radius": ("env", "goal_dis"),
    "timestep_penalty": ("env", "timestep_penalty"),
    "collision_penalty": ("env", "collision_penalty"),
    "goal_reward": ("env", "goal_reward"),
    "dt": ("robot", "dt"),
    "n_substeps": ("robot", "N"),
    "robot_radius": ("robot", "r"),
    "max_speed": ("robot", "max_speed"),
    "accelerations": ("robot", "a"),
    "angular_velocities": ("robot", "w"),
    "sonar_range": ("robot", "sonar.range"),
    "sonar_angle": ("robot", "sonar.angle"),
    "num_beams": ("robot", "sonar.num_beams"),
}

#: The original simulator's defaults, used by :meth:`Scenario.to_original` for the fields a scenario
#: does not hold.
ORIGINAL_DEFAULTS: dict[str, Any] = {
    "env": {
        "seed": 0,
        "width": 50,
        "height": 50,
        "r": 0.5,
        "v_rel_max": 1.0,
        "p": 0.8,
        "v_range": [5, 10],
        "obs_r_range": [1, 3],
        "clear_r": 10.0,
        "goal_dis": 2.0,
        "timestep_penalty": -1.0,
        "collision_penalty": -50.0,
        "goal_reward": 100.0,
        "discount": 0.99,
    },
    "robot": {
        "dt": 0.1,
        "N": 10,
        "length": 1.0,
        "width": 0.5,
        "r": 0.8,
        "max_speed": 2.0,
        "a": [-0.4, 0.0, 0.4],
        "w": [-math.pi / 6, 0.0, math.pi / 6],
        "sonar": {"range": 10.0, "angle": 2 * math.pi / 3, "num_beams": 11},
        "action_history": [],
    },
}


class ScenarioError(ValueError):
    """A scenario (or a scenario file) is malformed; the message names the field."""


@dataclass(frozen=True)
class VortexCore:
    """A Rankine vortex core.

    :param x: centre x (m)
    :param y: centre y (m)
    :param clockwise: spin direction
    :param gamma: circulation Gamma = 2 pi r v_edge (m^2/s, > 0)
    """

    x: float
    y: float
    clockwise: bool
    gamma: float

    def as_tuple(self) -> tuple[float, float, bool, float]:
        return (self.x, self.y, self.clockwise, self.gamma)


@dataclass(frozen=True)
class Obstacle:
    """A circular obstacle.

    :param x: centre x (m)
    :param y: centre y (m)
    :param radius: radius (m, > 0)
    """

    x: float
    y: float
    radius: float

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.radius)


@dataclass(frozen=True)
class Scenario:
    """Everything an episode starts from.

    :param start: start position (x, y) of the robot (m)
    :param goal: goal position (x, y) (m)
    :param initial_heading: initial heading (rad)
    :param initial_speed: initial forward speed (m/s)
    :param cores: vortex cores
    :param obstacles: circular obstacles
    :param name: optional label (``env_0`` for an entry of ``eval_config.json``)
    :param seed: optional seed the scenario was drawn with (informative only)
    :param parameters: simulator parameters the scenario was recorded with, under our argument names
        (filled from an original ``eval_config.json`` entry); an environment refuses a scenario whose
        parameters differ from its own
    """

    start: tuple[float, float]
    goal: tuple[float, float]
    initial_heading: float
    initial_speed: float
    cores: tuple[VortexCore, ...] = ()
    obstacles: tuple[Obstacle, ...] = ()
    name: str | None = None
    seed: int | None = None
    parameters: Mapping[str, Any] = field(default_factory=dict, compare=False)

    # -------------------------------------------------------------------------------- our format
    def check_values(self, where: str = "scenario") -> None:
        """Raise :class:`ScenarioError` unless every number is finite and within :data:`MAX_SCENARIO_MAGNITUDE`
        (radii, circulations > 0, speed >= 0): what :meth:`from_dict` checks, for a ``Scenario`` built directly."""
        _point(self.start, f"{where}: start")
        _point(self.goal, f"{where}: goal")
        _number(self.initial_heading, f"{where}: initial_heading")
        _number(self.initial_speed, f"{where}: initial_speed", non_negative=True)
        for index, core in enumerate(self.cores):
            _point((core.x, core.y), f"{where}: cores[{index}] position")
            _number(core.gamma, f"{where}: cores[{index}].gamma", positive=True)
        for index, obstacle in enumerate(self.obstacles):
            _point((obstacle.x, obstacle.y), f"{where}: obstacles[{index}] position")
            _number(obstacle.radius, f"{where}: obstacles[{index}].radius", positive=True)

    def to_dict(self) -> dict[str, Any]:
        """This scenario as a dict in our JSON format (plain floats, lists and bools)."""
        data: dict[str, Any] = {
            "name": self.name,
            "seed": self.seed,
            "start": [float(self.start[0]), float(self.start[1])],
            "goal": [float(self.goal[0]), float(self.goal[1])],
            "initial_heading": float(self.initial_heading),
            "initial_speed": float(self.initial_speed),
            "cores": [
                {"x": float(c.x), "y": float(c.y), "clockwise": bool(c.clockwise), "gamma": float(c.gamma)} for c in self.cores
            ],
            "obstacles": [{"x": float(o.x), "y": float(o.y), "radius": float(o.radius)} for o in self.obstacles],
        }
        if self.parameters:
            data["parameters"] = _plain(dict(self.parameters))
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "scenario") -> Scenario:
        """Read a scenario from our JSON format; a malformed entry raises :class:`ScenarioError` naming the field.

        :param where: how to name this scenario in error messages
        """
        if not isinstance(data, Mapping):
            raise ScenarioError(f"{where}: expected a JSON object (dict), got {type(data).__name__}")
        for key in ("start", "goal", "initial_heading", "initial_speed"):
            if key not in data:
                raise ScenarioError(f"{where}: missing field '{key}'")
        cores_data = data.get("cores", [])
        obstacles_data = data.get("obstacles", [])
        if not isinstance(cores_data, Sequence) or isinstance(cores_data, str):
            raise ScenarioError(f"{where}: field 'cores' must be a list, got {cores_data!r}")
        if not isinstance(obstacles_data, Sequence) or isinstance(obstacles_data, str):
            raise ScenarioError(f"{where}: field 'obstacles' must be a list, got {obstacles_data!r}")
        cores = []
        for i, core in enumerate(cores_data):
            label = f"{where}: field 'cores[{i}]'"
            if not isinstance(core, Mapping):
                raise ScenarioError(f"{label} must be an object with x, y, clockwise, gamma, got {core!r}")
            for key in ("x", "y", "clockwise", "gamma"):
                if key not in core:
                    raise ScenarioError(f"{label} is missing '{key}'")
            cores.append(
                VortexCore(
                    x=_number(core["x"], f"{label}.x"),
                    y=_number(core["y"], f"{label}.y"),
                    clockwise=_flag(core["clockwise"], f"{label}.clockwise"),
                    gamma=_number(core["gamma"], f"{label}.gamma", positive=True),
                )
            )
        obstacles = []
        for i, obstacle in enumerate(obstacles_data):
            label = f"{where}: field 'obstacles[{i}]'"
            if not isinstance(obstacle, Mapping):
                raise ScenarioError(f"{label} must be an object with x, y, radius, got {obstacle!r}")
            for key in ("x", "y", "radius"):
                if key not in obstacle:
                    raise ScenarioError(f"{label} is missing '{key}'")
            obstacles.append(
                Obstacle(
                    x=_number(obstacle["x"], f"{label}.x"),
                    y=_number(obstacle["y"], f"{label}.y"),
                    radius=_number(obstacle["radius"], f"{label}.radius", positive=True),
                )
            )
        name = data.get("name")
        seed = data.get("seed")
        if seed is not None and not (isinstance(seed, int) and not isinstance(seed, bool)):
            raise ScenarioError(f"{where}: field 'seed' must be an integer or null, got {seed!r}")
        parameters = data.get("parameters", {}) or {}
        if not isinstance(parameters, Mapping):
            raise ScenarioError(f"{where}: field 'parameters' must be an object, got {parameters!r}")
        return cls(
            start=_point(data["start"], f"{where}: field 'start'"),
            goal=_point(data["goal"], f"{where}: field 'goal'"),
            initial_heading=_number(data["initial_heading"], f"{where}: field 'initial_heading'"),
            initial_speed=_number(data["initial_speed"], f"{where}: field 'initial_speed'", non_negative=True),
            cores=tuple(cores),
            obstacles=tuple(obstacles),
            name=None if name is None else str(name),
            seed=seed,
            parameters=dict(parameters),
        )

    # -------------------------------------------------------------------------------- original format
    @classmethod
    def from_original(cls, entry: Mapping[str, Any], name: str | None = None) -> Scenario:
        """Read one entry of the original simulator's ``eval_config.json`` (``{"env": ..., "robot": ...}``).

        The simulator parameters the entry records (core radius, goal distance, rewards, dt, N, robot
        radius, speed limit, action sets, sonar) are kept in :attr:`parameters`, so that an environment
        with other settings refuses the scenario instead of silently running different physics.
        """
        where = f"scenario {name!r}" if name is not None else "original scenario"
        if not isinstance(entry, Mapping) or "env" not in entry or "robot" not in entry:
            raise ScenarioError(f"{where}: an original scenario is an object with 'env' and 'robot' fields")
        env, robot = entry["env"], entry["robot"]
        if not isinstance(env, Mapping) or not isinstance(robot, Mapping):
            raise ScenarioError(f"{where}: fields 'env' and 'robot' must be objects")
        for key in ("start", "goal", "cores", "obstacles"):
            if key not in env:
                raise ScenarioError(f"{where}: missing field 'env.{key}'")
        for key in ("init_theta", "init_speed"):
            if key not in robot:
                raise ScenarioError(f"{where}: missing field 'robot.{key}'")
        cores_data, obstacles_data = env["cores"], env["obstacles"]
        try:
            positions, clockwise, gammas = cores_data["positions"], cores_data["clockwise"], cores_data["Gamma"]
        except (KeyError, TypeError):
            raise ScenarioError(f"{where}: field 'env.cores' needs lists 'positions', 'clockwise' and 'Gamma'") from None
        if not (len(positions) == len(clockwise) == len(gammas)):
            raise ScenarioError(
                f"{where}: 'env.cores' lists differ in length (positions {len(positions)}, "
                f"clockwise {len(clockwise)}, Gamma {len(gammas)})"
            )
        try:
            obstacle_positions, radii = obstacles_data["positions"], obstacles_data["r"]
        except (KeyError, TypeError):
            raise ScenarioError(f"{where}: field 'env.obstacles' needs lists 'positions' and 'r'") from None
        if len(obstacle_positions) != len(radii):
            raise ScenarioError(
                f"{where}: 'env.obstacles' lists differ in length (positions {len(obstacle_positions)}, r {len(radii)})"
            )
        cores = tuple(
            VortexCore(
                *_point(positions[i], f"{where}: field 'env.cores.positions[{i}]'"),
                clockwise=_flag(clockwise[i], f"{where}: field 'env.cores.clockwise[{i}]'"),
                gamma=_number(gammas[i], f"{where}: field 'env.cores.Gamma[{i}]'", positive=True),
            )
            for i in range(len(positions))
        )
        obstacles = tuple(
            Obstacle(
                *_point(obstacle_positions[i], f"{where}: field 'env.obstacles.positions[{i}]'"),
                radius=_number(radii[i], f"{where}: field 'env.obstacles.r[{i}]'", positive=True),
            )
            for i in range(len(obstacle_positions))
        )
        parameters: dict[str, Any] = {}
        for argument, (section, path) in ORIGINAL_PARAMETER_FIELDS.items():
            value: Any = entry[section]
            for part in path.split("."):
                if not isinstance(value, Mapping) or part not in value:
                    value = None
                    break
                value = value[part]
            if value is not None:
                parameters[argument] = tuple(float(v) for v in value) if isinstance(value, list) else value
        seed = env.get("seed")
        return cls(
            start=_point(env["start"], f"{where}: field 'env.start'"),
            goal=_point(env["goal"], f"{where}: field 'env.goal'"),
            initial_heading=_number(robot["init_theta"], f"{where}: field 'robot.init_theta'"),
            initial_speed=_number(robot["init_speed"], f"{where}: field 'robot.init_speed'", non_negative=True),
            cores=cores,
            obstacles=obstacles,
            name=name,
            seed=seed if isinstance(seed, int) and not isinstance(seed, bool) else None,
            parameters=parameters,
        )

    def to_original(self, overrides: Mapping[str, Mapping[str, Any]] | None = None) -> dict[str, Any]:
        """This scenario as an entry of the original ``eval_config.json`` format (loadable by the original
        simulator's ``reset_with_eval_config``). Fields a scenario does not hold take the original defaults,
        then the parameters recorded in :attr:`parameters`, then ``overrides`` (``{"env": {...}, "robot": {...}}``).
        """
        entry = json.loads(json.dumps(ORIGINAL_DEFAULTS))
        for argument, value in self.parameters.items():
            if argument not in ORIGINAL_PARAMETER_FIELDS:
                continue
            section, path = ORIGINAL_PARAMETER_FIELDS[argument]
            target = entry[section]
            parts = path.split(".")
            for part in parts[:-1]:
                target = target.setdefault(part, {})
            target[parts[-1]] = list(value) if isinstance(value, tuple) else value
        if self.seed is not None:
            entry["env"]["seed"] = self.seed
        entry["env"]["start"] = [float(self.start[0]), float(self.start[1])]
        entry["env"]["goal"] = [float(self.goal[0]), float(self.goal[1])]
        entry["env"]["cores"] = {
            "positions": [[float(c.x), float(c.y)] for c in self.cores],
            "clockwise": [int(bool(c.clockwise)) for c in self.cores],
            "Gamma": [float(c.gamma) for c in self.cores],
        }
        entry["env"]["obstacles"] = {
            "positions": [[float(o.x), float(o.y)] for o in self.obstacles],
            "r": [float(o.radius) for o in self.obstacles],
        }
        entry["robot"]["init_theta"] = float(self.initial_heading)
        entry["robot"]["init_speed"] = float(self.initial_speed)
        for section, values in (overrides or {}).items():
            entry[section].update(values)
        return entry


def is_original_entry(data: Any) -> bool:
    """Whether ``data`` looks like one entry of the original ``eval_config.json``."""
    return isinstance(data, Mapping) and "env" in data and "robot" in data


def as_scenario(scenario: Scenario | Mapping[str, Any], where: str = "scenario") -> Scenario:
    """A :class:`Scenario` from a ``Scenario``, a dict in our JSON format or one original ``eval_config`` entry."""
    if isinstance(scenario, Scenario):
        return scenario
    if is_original_entry(scenario):
        return Scenario.from_original(scenario)
    if isinstance(scenario, Mapping):
        return Scenario.from_dict(scenario, where=where)
    raise ScenarioError(
        f"{where}: expected a usv_nav.Scenario, a dict in the usv_nav JSON format or an original eval_config "
        f"entry, got {type(scenario).__name__}"
    )


# ----------------------------------------------------------------------------------------------------
# Files
# ----------------------------------------------------------------------------------------------------


def scenarios_from_json(data: Any, where: str = "scenarios") -> list[Scenario]:
    """Scenarios from parsed JSON: our file format (``{"format": ..., "scenarios": [...]}``), a bare list of
    our scenario dicts, the original ``eval_config.json`` (``{"env_0": {"env": ..., "robot": ...}, ...}``)
    or one single scenario in either format."""
    if isinstance(data, Mapping) and "scenarios" in data:
        version = data.get("version", FORMAT_VERSION)
        if version != FORMAT_VERSION:
            raise ScenarioError(f"{where}: unsupported format version {version!r} (this reader knows {FORMAT_VERSION})")
        items = data["scenarios"]
        if not isinstance(items, list):
            raise ScenarioError(f"{where}: field 'scenarios' must be a list, got {type(items).__name__}")
        return [as_scenario(item, where=f"{where}: scenarios[{i}]") for i, item in enumerate(items)]
    if isinstance(data, list):
        return [as_scenario(item, where=f"{where}: [{i}]") for i, item in enumerate(data)]
    if is_original_entry(data):
        return [Scenario.from_original(data)]
    if isinstance(data, Mapping) and "start" in data:
        return [Scenario.from_dict(data, where=where)]
    if isinstance(data, Mapping) and data and all(is_original_entry(v) for v in data.values()):
        return [Scenario.from_original(entry, name=str(key)) for key, entry in data.items()]
    if isinstance(data, Mapping):
        bad = next((key for key, value in data.items() if not is_original_entry(value)), None)
        raise ScenarioError(
            f"{where}: not a scenario file: expected {{'format': {FORMAT_NAME!r}, 'scenarios': [...]}}, a list of "
            f"scenarios, or an original eval_config mapping of names to {{'env': ..., 'robot': ...}} "
            f"(entry {bad!r} is neither)"
        )
    raise ScenarioError(f"{where}: not a scenario file (top level is {type(data).__name__})")


def load_scenarios(path: str | os.PathLike[str]) -> list[Scenario]:
    """Load scenarios from a JSON file in our format or in the original ``eval_config.json`` format.

    :raises FileNotFoundError: if the file does not exist
    :raises ScenarioError: (a ``ValueError``) if the file is not valid JSON or a field is malformed; the
        message names the file and the field
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"scenario file {path} does not exist" + (" (it is a directory)" if path.is_dir() else ""))
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise ScenarioError(f"{path}: not a JSON text file (byte {error.start} is not UTF-8)") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise ScenarioError(f"{path}: not valid JSON ({error.msg} at line {error.lineno}, column {error.colno})") from None
    return scenarios_from_json(data, where=str(path))


def save_scenarios(
    scenarios: Iterable[Scenario | Mapping[str, Any]], path: str | os.PathLike[str], format: str = "usv_nav"
) -> Path:
    """Write scenarios to a JSON file, atomically.

    :param scenarios: scenarios (or anything :func:`as_scenario` accepts)
    :param path: file to write (its folder is created if missing)
    :param format: ``"usv_nav"`` (ours, loses nothing) or ``"original"`` (the ``eval_config.json`` format of
        the original simulator, keyed ``env_0``, ``env_1``, ... unless the scenarios have names)
    :return: the path written
    """
    items = [as_scenario(s, where=f"scenarios[{i}]") for i, s in enumerate(scenarios)]
    if format == "usv_nav":
        data: Any = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "scenarios": [s.to_dict() for s in items]}
    elif format == "original":
        data = {}
        for i, scenario in enumerate(items):
            key = scenario.name if scenario.name is not None else f"env_{i}"
            if key in data:
                raise ValueError(f"save_scenarios: two scenarios are named {key!r}; the original format needs unique names")
            data[key] = scenario.to_original()
    else:
        raise ValueError(f"save_scenarios: format={format!r} is not supported; use 'usv_nav' or 'original'")
    return atomic_write_json(path, data)


# ----------------------------------------------------------------------------------------------------
# Random generation
# ----------------------------------------------------------------------------------------------------


class _UniformStream:
    """Uniform [0, 1) numbers from a numpy ``Generator``, drawn in blocks (one numpy call per block instead
    of one per number: a scenario needs about a hundred numbers and a numpy call costs microseconds)."""

    __slots__ = ("_rng", "_block", "_buffer", "_index")

    def __init__(self, rng: np.random.Generator, block: int = 64) -> None:
        self._rng = rng
        self._block = block
        self._buffer: list[float] = []
        self._index = 0

    def next(self) -> float:
        if self._index >= len(self._buffer):
            self._buffer = self._rng.random(self._block).tolist()
            self._index = 0
        value = self._buffer[self._index]
        self._index += 1
        return value

    def uniform(self, low: float, high: float) -> float:
        return low + (high - low) * self.next()


def generate_scenario(
    rng: np.random.Generator,
    map_config: MapConfig | Mapping[str, Any] | None = None,
    *,
    width: float | None = None,
    height: float | None = None,
    num_cores: int | None = None,
    num_obstacles: int | None = None,
    min_start_goal_distance: float | None = None,
    core_radius: float | None = None,
    core_edge_speed_range: tuple[float, float] | None = None,
    same_spin_max_relative_speed: float | None = None,
    opposite_spin_speed_ratio: float | None = None,
    obstacle_radius_range: tuple[float, float] | None = None,
    clearance_radius: float | None = None,
    max_speed: float = 2.0,
    max_draws: int = MAX_DRAWS,
) -> Scenario:
    """Draw a random scenario by the rules of the original generator (all randomness from ``rng``).

    1. Start and goal ~ U[2, width-2] x U[2, height-2], redrawn up to ``max_draws`` times until their
       distance exceeds ``min_start_goal_distance``; the farthest pair seen is kept.
    2. Vortex cores: centre ~ U[0, width] x U[0, height], spin ~ Bernoulli(0.5), edge speed ~
       U[core_edge_speed_range], Gamma = 2 pi r v_edge; kept if :func:`usv_nav.core.core_placement_ok`;
       ``max_draws`` draws in all, so fewer cores if they do not fit.
    3. Obstacles: centre ~ U[5, width-5] x U[5, height-5], radius ~ U[obstacle_radius_range]; kept if
       :func:`usv_nav.core.obstacle_placement_ok`; ``max_draws`` draws in all.
    4. Initial heading ~ U[0, 2 pi), initial speed ~ U[0, max_speed].

    :param rng: the only source of randomness
    :param map_config: the map (:class:`usv_nav.MapConfig`, default: the paper preset); the map keywords
        (``width`` ... ``clearance_radius``) are the old way to give its fields and must agree with it when both
        are given (see :func:`usv_nav.map_config.resolve_map_config`)
    :param max_speed: the initial speed is drawn from ``[0, max_speed]``
    :param max_draws: draws for start/goal, for the cores and for the obstacles (each)
    """
    geometry = map_config
    # the environment's path (a MapConfig, no keywords) skips the resolution: it runs at every reset
    if (
        type(geometry) is not MapConfig
        or width is not None
        or height is not None
        or num_cores is not None
        or num_obstacles is not None
        or min_start_goal_distance is not None
        or core_radius is not None
        or core_edge_speed_range is not None
        or same_spin_max_relative_speed is not None
        or opposite_spin_speed_ratio is not None
        or obstacle_radius_range is not None
        or clearance_radius is not None
    ):
        geometry = resolve_map_config(
            map_config,
            width=width,
            height=height,
            num_cores=num_cores,
            num_obstacles=num_obstacles,
            min_start_goal_distance=min_start_goal_distance,
            core_radius=core_radius,
            core_edge_speed_range=core_edge_speed_range,
            same_spin_max_relative_speed=same_spin_max_relative_speed,
            opposite_spin_speed_ratio=opposite_spin_speed_ratio,
            obstacle_radius_range=obstacle_radius_range,
            clearance_radius=clearance_radius,
        )
    width, height = geometry.width, geometry.height
    num_cores, num_obstacles = geometry.num_cores, geometry.num_obstacles
    min_start_goal_distance = geometry.min_start_goal_distance
    core_radius = geometry.core_radius
    core_edge_speed_range = geometry.core_edge_speed_range
    obstacle_radius_range = geometry.obstacle_radius_range
    stream = _UniformStream(rng)
    uniform = stream.uniform
    start_x_high, start_y_high = width - START_GOAL_MARGIN, height - START_GOAL_MARGIN
    best = -1.0
    start = goal = (0.0, 0.0)
    for _ in range(max_draws):
        candidate_start = (uniform(START_GOAL_MARGIN, start_x_high), uniform(START_GOAL_MARGIN, start_y_high))
        candidate_goal = (uniform(START_GOAL_MARGIN, start_x_high), uniform(START_GOAL_MARGIN, start_y_high))
        separation = math.hypot(candidate_goal[0] - candidate_start[0], candidate_goal[1] - candidate_start[1])
        if separation > best:
            best, start, goal = separation, candidate_start, candidate_goal
        if best > min_start_goal_distance:
            break

    cores: list[tuple[float, float, bool, float]] = []
    if num_cores > 0:
        for _ in range(max_draws):
            candidate = (
                uniform(0.0, width),
                uniform(0.0, height),
                stream.next() < 0.5,
                TWO_PI * core_radius * uniform(core_edge_speed_range[0], core_edge_speed_range[1]),
            )
            if core_placement_ok(candidate, cores, start, goal, geometry):
                cores.append(candidate)
                if len(cores) == num_cores:
                    break

    obstacles: list[tuple[float, float, float]] = []
    if num_obstacles > 0:
        for _ in range(max_draws):
            candidate_obstacle = (
                uniform(OBSTACLE_MARGIN, width - OBSTACLE_MARGIN),
                uniform(OBSTACLE_MARGIN, height - OBSTACLE_MARGIN),
                uniform(obstacle_radius_range[0], obstacle_radius_range[1]),
            )
            if obstacle_placement_ok(candidate_obstacle, obstacles, cores, start, goal, geometry):
                obstacles.append(candidate_obstacle)
                if len(obstacles) == num_obstacles:
                    break

    initial_heading = uniform(0.0, TWO_PI)
    initial_speed = uniform(0.0, max_speed)
    return Scenario(
        start=start,
        goal=goal,
        initial_heading=initial_heading,
        initial_speed=initial_speed,
        cores=tuple(VortexCore(x, y, clockwise, gamma) for x, y, clockwise, gamma in cores),
        obstacles=tuple(Obstacle(x, y, r) for x, y, r in obstacles),
    )


# ----------------------------------------------------------------------------------------------------
# Field readers
# ----------------------------------------------------------------------------------------------------


def _number(value: Any, where: str, positive: bool = False, non_negative: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ScenarioError(f"{where} must be a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ScenarioError(f"{where} must be finite, got {value!r}")
    if abs(number) > MAX_SCENARIO_MAGNITUDE:
        raise ScenarioError(f"{where} must be at most {MAX_SCENARIO_MAGNITUDE:g} in magnitude, got {value!r}")
    if positive and number <= 0.0:
        raise ScenarioError(f"{where} must be > 0, got {value!r}")
    if non_negative and number < 0.0:
        raise ScenarioError(f"{where} must be >= 0, got {value!r}")
    return number


def _point(value: Any, where: str) -> tuple[float, float]:
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)) or len(value) != 2:
        raise ScenarioError(f"{where} must be a pair [x, y], got {value!r}")
    return (_number(value[0], f"{where}[0]"), _number(value[1], f"{where}[1]"))


def _flag(value: Any, where: str) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    raise ScenarioError(f"{where} must be true/false (or 0/1), got {value!r}")


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


# ----------------------------------------------------------------------------------------------------
# Names that moved
# ----------------------------------------------------------------------------------------------------

#: old name -> (module it moved to, name there); the suites need the environment, which imports this module
_MOVED = {"make_eval_suite": ("usv_nav.suite", "make_eval_suite")}
_warned: set[str] = set()


def __getattr__(name: str) -> Any:
    """``usv_nav.scenario.make_eval_suite`` keeps working for one release, with a ``DeprecationWarning`` (once)."""
    if name not in _MOVED:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module_name, new_name = _MOVED[name]
    if name not in _warned:
        _warned.add(name)
        warnings.warn(
            f"usv_nav.scenario.{name} moved to {module_name}.{new_name} (also usv_nav.{new_name}); the old path "
            "goes in the next release",
            DeprecationWarning,
            stacklevel=2,
        )
    # imported by name at call time: a module-level import would close the circle scenario -> env -> scenario
    return getattr(importlib.import_module(module_name), new_name)

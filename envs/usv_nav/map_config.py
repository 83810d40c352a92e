"""The map geometry of the navigation task in one value: :class:`MapConfig`.

The size of the sea, the number of vortex cores and obstacles and the rules that place them are read by the
scenario generator (:func:`usv_nav.scenario.generate_scenario`), its placement tests
(:func:`usv_nav.core.core_placement_ok`, :func:`usv_nav.core.obstacle_placement_ok`), the environment
(:class:`usv_nav.env.MarineNavEnv`) and the drawing (:func:`usv_nav.render.plot_scenario`). Each of them takes a
``map_config`` and, as before, the single keywords (``num_cores=8``, ``width=60.0``, ...): :func:`resolve_map_config`
turns either into one validated ``MapConfig``. This module depends on nothing else in ``usv_nav``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from usv_nav._arguments import check_count, check_range, check_real

__all__ = ["MAP_FIELDS", "OBSTACLE_MARGIN", "START_GOAL_MARGIN", "MapConfig", "resolve_map_config"]

#: Margin (m) between the map border and the start/goal draws of the original generator.
START_GOAL_MARGIN = 2.0
#: Margin (m) between the map border and the obstacle-centre draws of the original generator.
OBSTACLE_MARGIN = 5.0


@dataclass(frozen=True, slots=True)
class MapConfig:
    """The geometry of the map and the rules of the scenario generator (defaults: the paper preset).

    The arguments are checked and stored as plain Python numbers (ranges as tuples of two floats), so two
    configurations with the same values compare equal whatever types they were given in; a bad value raises
    ``ValueError`` naming the argument.

    :param num_cores: number of vortex cores to place (>= 0; fewer if they do not fit in 500 draws)
    :param num_obstacles: number of obstacles to place (>= 0; fewer if they do not fit in 500 draws)
    :param min_start_goal_distance: start and goal are redrawn until more than this apart (m, >= 0)
    :param width: map size in x (m, > 10 and > ``clearance_radius``); start/goal and obstacle draws keep 2 m and
        5 m from its edges
    :param height: map size in y (m, the same bounds)
    :param core_radius: radius of the vortex cores (m, > 0)
    :param core_edge_speed_range: range (low, high) of the cores' edge speed (m/s, 0 < low <= high)
    :param same_spin_max_relative_speed: placement rule ``v_rel_max`` for cores spinning the same way (m/s, > 0)
    :param opposite_spin_speed_ratio: placement rule ``p`` for cores spinning opposite ways (> 0)
    :param obstacle_radius_range: range (low, high) of obstacle radii (m, 0 < low <= high)
    :param clearance_radius: cores and obstacles keep this far (plus their radius) from start and goal (m, >= 0)
    """

    num_cores: int = 4
    num_obstacles: int = 6
    min_start_goal_distance: float = 30.0
    width: float = 50.0
    height: float = 50.0
    core_radius: float = 0.5
    core_edge_speed_range: tuple[float, float] = (5.0, 10.0)
    same_spin_max_relative_speed: float = 1.0
    opposite_spin_speed_ratio: float = 0.8
    obstacle_radius_range: tuple[float, float] = (1.0, 3.0)
    clearance_radius: float = 10.0

    def __post_init__(self) -> None:
        # the order of the checks is the environment's (the first bad argument is the one reported)
        checked = {
            "num_cores": check_count("num_cores", self.num_cores, minimum=0),
            "num_obstacles": check_count("num_obstacles", self.num_obstacles, minimum=0),
            "min_start_goal_distance": check_real("min_start_goal_distance", self.min_start_goal_distance, minimum=0.0),
            "core_radius": check_real("core_radius", self.core_radius, minimum=0.0, strict=True),
            "core_edge_speed_range": check_range("core_edge_speed_range", self.core_edge_speed_range),
            "same_spin_max_relative_speed": check_real(
                "same_spin_max_relative_speed", self.same_spin_max_relative_speed, minimum=0.0, strict=True
            ),
            "opposite_spin_speed_ratio": check_real(
                "opposite_spin_speed_ratio", self.opposite_spin_speed_ratio, minimum=0.0, strict=True
            ),
            "obstacle_radius_range": check_range("obstacle_radius_range", self.obstacle_radius_range),
            "clearance_radius": check_real("clearance_radius", self.clearance_radius, minimum=0.0),
        }
        smallest_map = max(2 * OBSTACLE_MARGIN, 2 * START_GOAL_MARGIN)
        checked["width"] = check_real("width", self.width, minimum=smallest_map, strict=True)
        checked["height"] = check_real("height", self.height, minimum=smallest_map, strict=True)
        for name in ("width", "height"):
            if checked[name] <= checked["clearance_radius"]:
                raise ValueError(
                    f"{name}={checked[name]!r} must be larger than clearance_radius={checked['clearance_radius']!r}: a map "
                    f"smaller than the clear zone around start and goal leaves no room for cores or obstacles"
                )
        for name, value in checked.items():
            object.__setattr__(self, name, value)  # frozen: the normalised value replaces the given one

    def replace(self, **changes: Any) -> MapConfig:
        """A copy with some fields changed (checked like a new one)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The fields as a JSON-ready dict (ranges as lists); ``MapConfig(**config.to_dict()) == config``."""
        return {name: list(value) if isinstance(value, tuple) else value for name, value in asdict(self).items()}


#: The names of :class:`MapConfig`'s fields, in order: the map keywords every place below accepts.
MAP_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(MapConfig))


def resolve_map_config(map_config: MapConfig | Mapping[str, Any] | None = None, **keywords: Any) -> MapConfig:
    """One ``MapConfig`` from a ``map_config`` and/or the single map keywords (``None`` meaning not given).

    Without ``map_config`` the keywords given build it (the others take the defaults). With both, each keyword
    given must agree with ``map_config``'s field: a disagreement raises ``ValueError`` naming both, rather than
    silently preferring one (``gymnasium.make("usv_nav/MarineNav-v0", map_config=...)`` also passes the preset's
    ``num_cores``, ``num_obstacles`` and ``min_start_goal_distance``).

    :param map_config: a :class:`MapConfig`, a mapping of its fields (e.g. read from JSON) or ``None``
    :param keywords: map fields (see :data:`MAP_FIELDS`); ``None`` values count as not given
    """
    unknown = sorted(set(keywords) - set(MAP_FIELDS))
    if unknown:
        raise TypeError(f"unknown map keyword(s) {unknown}; the map fields are {list(MAP_FIELDS)}")
    given = {name: value for name, value in keywords.items() if value is not None}
    if map_config is None:
        return MapConfig(**given)
    if isinstance(map_config, Mapping):
        bad = sorted(set(map_config) - set(MAP_FIELDS))
        if bad:
            raise ValueError(f"map_config has unknown field(s) {bad}; the map fields are {list(MAP_FIELDS)}")
        map_config = MapConfig(**map_config)
    elif not isinstance(map_config, MapConfig):
        raise ValueError(f"map_config={map_config!r} must be a usv_nav.MapConfig, a mapping of its fields or None")
    if given:
        wanted = map_config.replace(**given)
        for name in given:
            if getattr(wanted, name) != getattr(map_config, name):
                raise ValueError(
                    f"{name}={given[name]!r} disagrees with map_config.{name}={getattr(map_config, name)!r}: give the "
                    f"map either as map_config or as keywords (or make them agree)"
                )
    return map_config

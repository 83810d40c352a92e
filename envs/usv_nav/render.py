"""Drawing of scenarios and trajectories with matplotlib: the paper's trajectory figures and ``rgb_array`` frames.

:func:`plot_scenario` draws one scenario (flow field, vortex cores, obstacles, start, goal, optional sonar
beams) and any number of trajectories in distinct colours with a legend. :func:`render_rgb_array` is what
``MarineNavEnv(render_mode="rgb_array").render()`` returns. Figures are created without pyplot (no global
state, nothing left open); PNG files are written atomically. This module reads scenarios and the physics
(:mod:`usv_nav.scenario`, :mod:`usv_nav.core`) and never imports the environment, which imports it when it renders.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from usv_nav._atomic import atomic_output_path
from usv_nav.core import beam_angles, flow_field, sonar_scan
from usv_nav.map_config import MapConfig, resolve_map_config
from usv_nav.scenario import Scenario, as_scenario

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: Colours of successive trajectories (matplotlib's tab10 without the grey and the light green used for
#: the start marker)
TRAJECTORY_COLOURS = ("tab:red", "tab:blue", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")


def new_figure(size_inches: tuple[float, float] = (6.0, 6.0), dpi: int = 100) -> Figure:
    """A matplotlib ``Figure`` with an Agg canvas, made without pyplot."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=size_inches, dpi=dpi)
    FigureCanvasAgg(figure)
    return figure


def plot_scenario(
    scenario: Scenario | Mapping[str, Any],
    trajectories: Mapping[str, Any] | None = None,
    ax: Axes | None = None,
    flow: bool = True,
    sonar: bool | tuple[float, float, float] | None = None,
    *,
    width: float | None = None,
    height: float | None = None,
    core_radius: float | None = None,
    map_config: MapConfig | Mapping[str, Any] | None = None,
    goal_radius: float = 2.0,
    robot_radius: float = 0.8,
    sonar_range: float = 10.0,
    num_beams: int = 11,
    sonar_angle: float = 2 * math.pi / 3,
    vertical_beam_tolerance: float = 1e-3,
    flow_grid: int = 101,
    title: str | None = None,
    legend: bool = True,
    save_path: str | os.PathLike[str] | None = None,
    dpi: int = 150,
) -> Axes:
    """Draw a scenario and trajectories.

    :param scenario: a :class:`usv_nav.Scenario`, a dict in our JSON format or an original ``eval_config`` entry
    :param trajectories: ``{label: positions}``, each an array-like of shape ``(N, 2)`` (world x, y); drawn in
        distinct colours, in order, with the end point marked (a cross for the last position)
    :param ax: axes to draw on; a new figure (without pyplot) is made if ``None``
    :param flow: draw the flow speed as a background and the flow direction as arrows
    :param sonar: draw the sonar beams and their reflections: ``True`` from the start pose, or from a pose
        ``(x, y, heading)``; ``None``/``False`` for none
    :param width: map width (m), the area drawn (default: ``map_config``'s, 50)
    :param height: map height (m) (default: ``map_config``'s, 50)
    :param core_radius: vortex core radius (m) (default: ``map_config``'s, 0.5)
    :param map_config: the map (:class:`usv_nav.MapConfig`) instead of ``width``, ``height`` and ``core_radius``
        (given both, they must agree)
    :param goal_radius: radius of the goal region (m)
    :param robot_radius: robot collision radius (m), drawn at the sonar pose
    :param sonar_range: sonar range (m)
    :param num_beams: number of sonar beams
    :param sonar_angle: angular width of the sonar (rad)
    :param vertical_beam_tolerance: see :class:`usv_nav.env.MarineNavEnv`
    :param flow_grid: points per side of the flow-speed background
    :param title: axes title
    :param legend: draw a legend
    :param save_path: if given, the figure is saved there as PNG (atomically)
    :param dpi: resolution of the saved PNG
    :return: the axes drawn on (``ax.figure`` is the figure)
    """
    from matplotlib.patches import Circle

    geometry = resolve_map_config(map_config, width=width, height=height, core_radius=core_radius)
    width, height, core_radius = geometry.width, geometry.height, geometry.core_radius
    scenario = as_scenario(scenario)
    if ax is None:
        ax = new_figure().add_subplot(1, 1, 1)
    cores = [core.as_tuple() for core in scenario.cores]
    handles: list[Any] = []

    if flow:
        _draw_flow(ax, cores, width, height, core_radius, flow_grid)

    handles += _draw_cores_and_obstacles(ax, scenario, core_radius)

    ax.add_patch(Circle(scenario.goal, goal_radius, fill=False, ls="--", color="goldenrod", zorder=4))
    (goal_handle,) = ax.plot(*scenario.goal, marker="*", color="goldenrod", markersize=16, ls="", zorder=5, label="goal")
    (start_handle,) = ax.plot(*scenario.start, marker="o", color="limegreen", markersize=10, ls="", zorder=5, label="start")
    handles.extend([start_handle, goal_handle])

    if sonar:
        if sonar is True:
            pose = (scenario.start[0], scenario.start[1], scenario.initial_heading)
        else:
            pose = tuple(float(v) for v in sonar)  # type: ignore[union-attr]
            if len(pose) != 3:
                raise ValueError(f"sonar={sonar!r} must be True or a pose (x, y, heading)")
        handles.extend(
            _draw_sonar(
                ax,
                pose,
                [o.as_tuple() for o in scenario.obstacles],
                sonar_range,
                num_beams,
                sonar_angle,
                vertical_beam_tolerance,
                robot_radius,
            )
        )

    for i, (label, positions) in enumerate((trajectories or {}).items()):
        points = np.asarray(positions, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 2:
            raise ValueError(f"trajectories[{label!r}] must have shape (N, 2), got {points.shape}")
        colour = TRAJECTORY_COLOURS[i % len(TRAJECTORY_COLOURS)]
        (line,) = ax.plot(points[:, 0], points[:, 1], color=colour, lw=2, zorder=6, label=str(label))
        if len(points):
            ax.plot(points[-1, 0], points[-1, 1], marker="X", color=colour, markersize=9, zorder=7)
        handles.append(line)

    ax.set_xlim(0.0, width)
    ax.set_ylim(0.0, height)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title is not None:
        ax.set_title(title)
    if legend:
        # below the map, so that it hides nothing
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=3, fontsize=8, frameon=False)
    if save_path is not None:
        save_figure(ax.figure, save_path, dpi=dpi)
    return ax


def _draw_flow(ax: Axes, cores: list, width: float, height: float, core_radius: float, flow_grid: int) -> None:
    """The flow speed as a background (with its colour bar) and the flow direction as unit arrows."""
    xs = np.linspace(0.0, width, flow_grid)
    ys = np.linspace(0.0, height, flow_grid)
    grid_x, grid_y = np.meshgrid(xs, ys)
    velocity_x, velocity_y = flow_field(grid_x, grid_y, cores, core_radius)
    speed = np.hypot(velocity_x, velocity_y)
    image = ax.imshow(
        speed,
        origin="lower",
        extent=(0.0, width, 0.0, height),
        cmap="Blues",
        vmin=0.0,
        vmax=max(float(np.percentile(speed, 99)), 1e-9),
        alpha=0.6,
        zorder=0,
    )
    # arrows show the direction only (the background shows the speed): unit vectors on a coarse grid
    step = max(1, flow_grid // 20)
    arrow_x, arrow_y = velocity_x[::step, ::step], velocity_y[::step, ::step]
    length = np.hypot(arrow_x, arrow_y)
    length = np.where(length > 0.0, length, 1.0)
    ax.quiver(
        grid_x[::step, ::step],
        grid_y[::step, ::step],
        arrow_x / length,
        arrow_y / length,
        color="steelblue",
        alpha=0.6,
        zorder=1,
        width=0.0025,
        scale=45.0,
    )
    colourbar = ax.figure.colorbar(image, ax=ax, fraction=0.046, pad=0.04)
    colourbar.set_label("flow speed (m/s)")


def _draw_cores_and_obstacles(ax: Axes, scenario: Scenario, core_radius: float) -> list[Any]:
    """The vortex cores (colour and arrow by spin) and the obstacles; returns their legend handles."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    handles: list[Any] = []
    for core in scenario.cores:
        colour = "tab:red" if core.clockwise else "tab:green"
        ax.add_patch(Circle((core.x, core.y), core_radius, color=colour, alpha=0.8, zorder=2))
        ax.annotate(
            "\u21bb" if core.clockwise else "\u21ba",
            (core.x, core.y),
            color=colour,
            ha="center",
            va="center",
            fontsize=12,
            xytext=(0, 9),
            textcoords="offset points",
            zorder=2,
        )
    if scenario.cores:
        handles.append(Line2D([], [], marker="o", color="tab:red", ls="", label="vortex core (clockwise)"))
        handles.append(Line2D([], [], marker="o", color="tab:green", ls="", label="vortex core (counter-clockwise)"))

    for obstacle in scenario.obstacles:
        ax.add_patch(Circle((obstacle.x, obstacle.y), obstacle.radius, color="dimgray", zorder=3))
    if scenario.obstacles:
        handles.append(Line2D([], [], marker="o", color="dimgray", ls="", markersize=10, label="obstacle"))
    return handles


def _draw_sonar(
    ax: Axes,
    pose: tuple[float, float, float],
    obstacles: Sequence[tuple[float, float, float]],
    sonar_range: float,
    num_beams: int,
    sonar_angle: float,
    vertical_beam_tolerance: float,
    robot_radius: float,
) -> list[Any]:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    x, y, heading = pose
    relative = beam_angles(num_beams, sonar_angle)
    points, _ = sonar_scan(x, y, heading, obstacles, relative, sonar_range, vertical_beam_tolerance)
    cos_h, sin_h = math.cos(heading), math.sin(heading)
    hits_x, hits_y = [], []
    for i, angle in enumerate(relative):
        end_x = x + sonar_range * math.cos(heading + angle)
        end_y = y + sonar_range * math.sin(heading + angle)
        ax.plot([x, end_x], [y, end_y], color="darkorange", lw=0.6, alpha=0.6, zorder=4)
        px, py = points[2 * i], points[2 * i + 1]
        if px != 0.0 or py != 0.0:
            hits_x.append(x + cos_h * px - sin_h * py)
            hits_y.append(y + sin_h * px + cos_h * py)
    ax.plot(hits_x, hits_y, ls="", marker="o", color="red", markersize=4, zorder=8)
    ax.add_patch(Circle((x, y), robot_radius, fill=False, color="black", zorder=8))
    ax.arrow(x, y, 1.5 * cos_h, 1.5 * sin_h, head_width=0.5, color="black", zorder=8)
    return [
        Line2D([], [], color="darkorange", lw=1, label="sonar beams"),
        Line2D([], [], color="red", marker="o", ls="", markersize=4, label="sonar reflections"),
    ]


def save_figure(figure: Figure, path: str | os.PathLike[str], dpi: int = 150) -> Path:
    """Save a figure as PNG atomically (temporary file in the same folder, then ``os.replace``)."""
    path = Path(path)
    with atomic_output_path(path, prefix=f".{path.stem}.", suffix=".png") as temporary:
        figure.savefig(temporary, dpi=dpi, bbox_inches="tight", format="png")
    return path


def render_rgb_array(env: Any, size_pixels: int = 600) -> np.ndarray:
    """The current state of ``env`` as an RGB image (``uint8`` array of shape (H, W, 3)): scenario, flow,
    sonar from the current pose and the trajectory so far.

    :param env: a :class:`usv_nav.env.MarineNavEnv` after ``reset`` (read through its attributes: this module does
        not import the environment, which imports this one)
    :param size_pixels: width and height of the image
    """
    figure = new_figure(size_inches=(size_pixels / 100, size_pixels / 100), dpi=100)
    ax = figure.add_axes((0.08, 0.06, 0.8, 0.88))
    state = env.robot_state
    plot_scenario(
        env.scenario,
        trajectories={"trajectory": env.trajectory},
        ax=ax,
        flow=True,
        sonar=(state.x, state.y, state.theta),
        map_config=env.map_config,
        goal_radius=env.goal_radius,
        robot_radius=env.robot_radius,
        sonar_range=env.sonar_range,
        num_beams=env.num_beams,
        sonar_angle=env.sonar_angle,
        vertical_beam_tolerance=env.vertical_beam_tolerance,
        flow_grid=51,
        title=f"step {env.elapsed_steps}: {env.outcome}",
        legend=False,
    )
    figure.canvas.draw()
    image = np.asarray(figure.canvas.buffer_rgba())[..., :3].copy()
    figure.clear()
    return image

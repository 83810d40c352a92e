"""usv_nav.render: scenario/trajectory figures and rgb_array frames."""

import math

import numpy as np
import pytest
from usv_nav import MarineNavEnv, Obstacle, Scenario, VortexCore, plot_scenario
from usv_nav.render import TRAJECTORY_COLOURS, new_figure, save_figure

SCENARIO = Scenario(
    start=(5.0, 5.0),
    goal=(45.0, 45.0),
    initial_heading=math.pi / 4,
    initial_speed=1.0,
    cores=(VortexCore(20.0, 30.0, True, 25.0), VortexCore(35.0, 15.0, False, 20.0)),
    obstacles=(Obstacle(12.0, 12.0, 2.0), Obstacle(30.0, 30.0, 1.5)),
)


def test_plot_scenario_draws_everything_and_saves_png(tmp_path):
    trajectories = {
        "IQN": np.array([[5.0, 5.0], [20.0, 22.0], [44.0, 44.0]]),
        "DRIQN": [(5.0, 5.0), (25.0, 18.0), (45.0, 44.5)],
    }
    path = tmp_path / "figures" / "scenario.png"
    ax = plot_scenario(SCENARIO, trajectories=trajectories, sonar=True, title="test", save_path=path)
    labels = [text.get_text() for text in ax.get_legend().get_texts()]
    for label in ("IQN", "DRIQN", "start", "goal", "obstacle", "sonar beams", "sonar reflections"):
        assert label in labels
    lines = {line.get_label(): line for line in ax.get_lines()}
    assert lines["IQN"].get_color() == TRAJECTORY_COLOURS[0] and lines["DRIQN"].get_color() == TRAJECTORY_COLOURS[1]
    np.testing.assert_array_equal(lines["IQN"].get_xydata(), trajectories["IQN"])
    assert ax.get_title() == "test" and ax.get_xlim() == (0.0, 50.0)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
    assert sorted(p.name for p in path.parent.iterdir()) == ["scenario.png"]  # atomic: no temporary left


def test_plot_scenario_on_given_axes_without_flow_and_legend():
    figure = new_figure()
    ax = figure.add_subplot(1, 1, 1)
    assert plot_scenario(SCENARIO.to_dict(), ax=ax, flow=False, legend=False) is ax
    assert ax.get_legend() is None and len(ax.images) == 0
    with_flow = plot_scenario(SCENARIO, legend=False)
    assert len(with_flow.images) == 1  # the flow-speed background


def test_sonar_pose_draws_reflections():
    ax = plot_scenario(SCENARIO, flow=False, sonar=(12.0, 6.0, math.pi / 2))
    reflections = [line for line in ax.get_lines() if line.get_marker() == "o" and line.get_color() == "red"]
    assert len(reflections) == 1 and len(reflections[0].get_xdata()) >= 3  # beams that hit the obstacle ahead
    for x, y in reflections[0].get_xydata():
        assert math.hypot(x - 12.0, y - 12.0) == pytest.approx(2.0, abs=1e-9)  # on its surface


def test_plot_scenario_rejects_bad_input():
    with pytest.raises(ValueError, match=r"trajectories\['bad'\] must have shape \(N, 2\)"):
        plot_scenario(SCENARIO, trajectories={"bad": np.zeros((4, 3))}, flow=False)
    with pytest.raises(ValueError, match="sonar="):
        plot_scenario(SCENARIO, sonar=(1.0, 2.0), flow=False)


def test_rgb_array_render():
    env = MarineNavEnv(render_mode="rgb_array")
    env.reset(options={"scenario": SCENARIO})
    first = env.render()
    assert first.dtype == np.uint8 and first.shape == (600, 600, 3)
    for _ in range(5):
        env.step(7)
    second = env.render()
    assert second.shape == first.shape and np.any(second != first)  # the robot moved
    env.close()


def test_render_without_mode_warns_and_returns_none():
    env = MarineNavEnv()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_save_figure_creates_folder(tmp_path):
    figure = new_figure()
    figure.add_subplot(1, 1, 1).plot([0, 1], [0, 1])
    path = save_figure(figure, tmp_path / "a" / "b.png", dpi=50)
    assert path.exists() and path.read_bytes()[:4] == b"\x89PNG"

"""Draw docs/figures/simulator_scenarios.png: two scenarios with the flow field, sonar and planner trajectories.

Left: scenario ``env_2`` of the original ``eval_config.json`` (if ``../shared/reference/lin2023`` is there;
otherwise the second suite scenario). Right: the first scenario of ``make_eval_suite(seed=0)`` (paper preset).
On each, the APF and Bug planners of ``usv_nav.planners`` drive from the start (observations in float64, no
noise), and the sonar is drawn at the start pose. Deterministic, so a rerun draws the same picture:

    .venv/bin/python docs/figures/make_simulator_figure.py [--output docs/figures/simulator_scenarios.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from usv_nav import MarineNavEnv, Scenario, load_scenarios, make_eval_suite
from usv_nav.planners import APFPlanner, BugPlanner
from usv_nav.render import new_figure, plot_scenario, save_figure

HERE = Path(__file__).resolve().parent
REFERENCE = HERE.parents[1].parent / "shared" / "reference" / "lin2023" / "eval_config.json"


def drive(env: MarineNavEnv, scenario: Scenario, planner) -> tuple[np.ndarray, str, int]:
    """Positions (every sub-step) of one episode of ``planner`` from ``scenario``, its outcome and length."""
    env.reset(options={"scenario": scenario})
    positions = [scenario.start]
    outcome, length = "running", 0
    while outcome == "running":
        action = planner.act(env.observe(np.float64))
        _, _, _, _, info = env.step(action)
        positions.extend(env.last_substep_positions)
        outcome, length = info["outcome"], info["episode_step"]
    return np.asarray(positions), outcome, length


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--output", type=Path, default=HERE / "simulator_scenarios.png")
    args = parser.parse_args()

    suite = make_eval_suite(n_scenarios=2, seed=0)
    if REFERENCE.is_file():
        left = next(s for s in load_scenarios(REFERENCE) if s.name == "env_2")
        left_title = "original eval_config.json, env_2"
    else:
        left, left_title = suite[1], "make_eval_suite(seed=0)[1]"
    panels = [(left, left_title), (suite[0], "make_eval_suite(seed=0)[0] (paper preset)")]

    env = MarineNavEnv()
    figure = new_figure(size_inches=(15.0, 6.6), dpi=100)
    for index, (scenario, title) in enumerate(panels):
        ax = figure.add_subplot(1, 2, index + 1)
        trajectories = {}
        for name, planner in (("APF", APFPlanner()), ("Bug", BugPlanner())):
            positions, outcome, length = drive(env, scenario, planner)
            trajectories[f"{name}: {outcome}, {length} s"] = positions
        plot_scenario(scenario, trajectories=trajectories, ax=ax, flow=True, sonar=True, title=title)
    save_figure(figure, args.output, dpi=110)
    print(f"written {args.output}")


if __name__ == "__main__":
    main()

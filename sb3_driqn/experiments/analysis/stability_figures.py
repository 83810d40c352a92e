"""The figure of ``docs/iqn.md``'s stability section (issue 33 item 5): ``eval/value_bias`` over training, before
the fix and after it.

*Before* is the paper's settings (a hard target update every 10,000 steps). The only paper-settings IQN run that
logged the value bias over training is the stability pilot's control (``results/stability-pilot/control-seed100``:
seed 100, gaussian + poisson at 0.4, 4e5 steps, an evaluation every 25,000 steps on the pilot's own 30-scenario
suite under both conditions). Table 1's runs predate the diagnostic. *After* is the confirmation's arms at the same
level: IQN-soft and DRIQN-soft (the soft update), and DQN beside them, 5 seeds each, every 10,000 steps on the
15-scenario periodic suite. The suites differ, so the figure shows how the bias moves over training, not a paired
comparison; the figure says so in its labels.

Usage: ``python -m sb3_driqn.experiments.analysis.stability_figures results/stability-confirm
results/stability-pilot/control-seed100 --output docs/figures/stability-confirm/value_bias_before_after``.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from sb3_driqn.experiments.plots import read_greedy_evaluations, run_band
from sb3_driqn.experiments.presets import STABILITY_CONFIRM_METHODS, NoiseSetting

#: The confirmation's level that the pilot shares.
LEVEL = 0.4
#: The confirmation's evaluation grid, and the pilot's (their steps).
GRID_STEP = 10_000


def pilot_value_bias(pilot_run: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(steps, value_bias)`` of a stability-pilot run's ``evaluations.csv`` (columns ``timestep`` and
    ``value_bias``, greedy rows only).

    :raises FileNotFoundError: no ``evaluations.csv`` there
    :raises ValueError: the file has no ``timestep`` or ``value_bias`` column
    """
    path = Path(pilot_run) / "evaluations.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist: give a run directory of benchmarks/stability_pilot.py")
    with path.open(newline="") as stream:
        rows = list(csv.DictReader(stream))
    if not rows or not {"timestep", "value_bias"} <= set(rows[0]):
        raise ValueError(f"{path} has no 'timestep' and 'value_bias' columns: it is not a stability-pilot log")
    pairs = sorted((float(row["timestep"]), float(row["value_bias"])) for row in rows if row["value_bias"] not in ("", None))
    steps, values = (np.asarray(column) for column in zip(*pairs)) if pairs else (np.zeros(0), np.zeros(0))
    return steps, values


def arm_value_bias(confirm_dir: Path, method: str, level: float = LEVEL) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each finished run's ``(steps, eval/value_bias)`` of one arm of the confirmation at ``level``."""
    setting = NoiseSetting(("gaussian", "poisson"), level)
    folder = Path(confirm_dir) / "runs" / method / setting.name
    return [read_greedy_evaluations(done.parent, "value_bias") for done in sorted(folder.glob("seed_*/done"))]


def value_bias_before_after(confirm_dir: Path, pilot_run: Path, path: Path, level: float = LEVEL) -> list[Path]:
    """Draw the figure (PNG and PDF at ``path``, without suffix): the pilot's paper-settings IQN run as one line,
    and per confirmation arm the mean over its runs with a band from the lowest to the highest run.

    :return: the files written
    :raises ValueError: an arm without finished runs at ``level``
    """
    import matplotlib.pyplot as plt

    from sb3_driqn.experiments.plots import save_figure

    figure, axis = plt.subplots(figsize=(7.5, 4.5))
    steps, values = pilot_value_bias(pilot_run)
    label = "IQN, paper settings (hard update): the pilot's seed 100, its own 30-scenario suite"
    axis.plot(steps, values, color="black", linestyle="--", marker="o", markersize=3, label=label)
    for index, method in enumerate(STABILITY_CONFIRM_METHODS):
        band = run_band(arm_value_bias(confirm_dir, method, level), GRID_STEP)
        if band is None:
            raise ValueError(
                f"no finished {method} run at level {level:g} under {confirm_dir}: the confirmation is incomplete"
            )
        grid, mean, low, high, n_runs = band
        axis.plot(grid, mean, color=f"C{index}", label=f"{method} ({n_runs} seeds, periodic suite)")
        axis.fill_between(grid, low, high, color=f"C{index}", alpha=0.15)
    axis.axhline(0.0, color="grey", linewidth=0.8)
    axis.axhspan(-20, 20, color="grey", alpha=0.08, label="the confirmation's target: within ±20")
    axis.set_xlabel("training steps")
    axis.set_ylabel("eval/value_bias (predicted − realised start value)")
    axis.set_title(f"Value bias over training, gaussian + poisson at {level:g}: before and after the soft update")
    axis.legend(fontsize="small", loc="upper left")
    figure.tight_layout()
    written = save_figure(figure, path)
    plt.close(figure)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("confirm_dir", type=Path, help="the confirmation's results directory (results/stability-confirm)")
    parser.add_argument(
        "pilot_run", type=Path, help="the pilot's paper-settings IQN run (results/stability-pilot/control-seed100)"
    )
    parser.add_argument("--output", type=Path, required=True, help="the figure's path without suffix")
    args = parser.parse_args(argv)
    try:
        written = value_bias_before_after(args.confirm_dir, args.pilot_run, args.output)
    except (FileNotFoundError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    for path in written:
        print(f"figure: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

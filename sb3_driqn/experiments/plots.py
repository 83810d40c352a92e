"""Figures of the paper: learning curves (SR, CR, FCR vs steps) and trajectory comparisons on a scenario.

- :func:`plot_learning_curves`: per method and strategy, each seed's curve smoothed by an exponential moving
  average (:func:`~sb3_driqn.navigation.metrics.exponential_moving_average`, span 25 evaluations by default), then
  the mean over seeds with a +-1 standard deviation band, over the raw evaluations (mean over seeds) drawn as
  faint points; one panel per metric, and a caption that says so (the smoothed curve lags and flattens the raw
  values: a late peak shows lower than the table's final value).
- :func:`plot_group_weights`: DRIQN's QP weights and group losses from ``progress.csv`` (rows logged at the
  same step are averaged into one point).
- :func:`plot_trajectories`: the scenario (vortex cores, obstacles, start, goal) with one path per method,
  each ending in a marker of its outcome, and a legend below the map that names every marker;
  :func:`compare_trajectories` runs the methods first.
- :func:`save_figure` writes PNG and PDF atomically.

The histories come from :class:`~sb3_driqn.navigation.callbacks.NavigationEvalCallback` (``evaluations.npz``, read
with :func:`~sb3_driqn.navigation.callbacks.load_evaluations`).
"""

from __future__ import annotations

import argparse
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from usv_nav.history import FrameHistory
from usv_nav.planners import make_planner

from sb3_driqn.common.io import atomic_output_path
from sb3_driqn.experiments.models import model_frame_stack
from sb3_driqn.experiments.stats import exponential_moving_average
from sb3_driqn.navigation.callbacks import EvaluationHistory, load_evaluations
from sb3_driqn.navigation.evaluation import NavigationEvaluation, evaluate_navigation, make_evaluation_env
from sb3_driqn.navigation.metrics import METRIC_NAMES
from sb3_driqn.navigation.strategies import PLANNER_LABELS
from sb3_driqn.navigation.suites import evaluation_suite

__all__ = [
    "METRIC_LABELS",
    "OUTCOME_MARKERS",
    "compare_trajectories",
    "learning_curve",
    "plot_group_weights",
    "plot_learning_curves",
    "plot_training_diagnostics",
    "read_greedy_evaluations",
    "run_band",
    "plot_trajectories",
    "save_figure",
]

METRIC_LABELS = {
    "SR": "Success rate",
    "CR": "Collision rate",
    "TR": "Timeout rate",
    "FCR": "Final cumulative reward",
    "AT": "Average time (s)",
    "AE": "Average energy",
}
#: Path colours: matplotlib's default cycle without its red and green (C3, C2), which mark the vortex cores.
TRAJECTORY_COLORS = ("C0", "C1", "C4", "C5", "C6", "C9", "C8", "C7")
#: Marker at the end of a path: diamond for success, cross for collision, square for timeout (the goal is a star).
OUTCOME_MARKERS = {"success": "D", "collision": "X", "timeout": "s"}


def save_figure(
    figure: Figure, path: str | os.PathLike, formats: Sequence[str] = ("png", "pdf"), dpi: int = 150
) -> list[Path]:
    """Save ``figure`` once per format (``path`` without suffix, or its suffix replaced), each file atomically.

    :return: the paths written
    """
    if not formats:
        raise ValueError("formats is empty: give at least one of 'png', 'pdf', 'svg'")
    stem = Path(path)
    if stem.suffix.lstrip(".") in {"png", "pdf", "svg", "jpg"}:
        stem = stem.with_suffix("")
    written = []
    for extension in formats:
        target = stem.with_name(f"{stem.name}.{extension.lstrip('.')}")
        with atomic_output_path(target) as temporary:
            figure.savefig(temporary, format=extension.lstrip("."), dpi=dpi, bbox_inches="tight")
        written.append(target)
    return written


def _as_history(run: EvaluationHistory | str | os.PathLike) -> EvaluationHistory:
    if isinstance(run, EvaluationHistory):
        return run
    path = Path(run)
    return load_evaluations(path / "evaluations.npz" if path.is_dir() else path)


def learning_curve(
    runs: Sequence[EvaluationHistory | str | os.PathLike], strategy: str, metric: str, span: float = 25.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Timesteps, mean and std over seeds of one metric's EMA-smoothed curve.

    Runs of different lengths are cut to the shortest (their timesteps must agree up to there).

    :param runs: one history (or ``evaluations.npz`` path, or its folder) per seed
    :param strategy: the strategy
    :param metric: the metric
    :param span: EMA span in evaluations (1: no smoothing)
    :return: ``(timesteps (T,), mean (T,), std (T,))`` (the sample std, ``ddof=1``; 0 for a single seed)
    """
    histories = [_as_history(run) for run in runs]
    if not histories:
        raise ValueError("runs is empty: give at least one evaluation history per method")
    length = min(len(history) for history in histories)
    if length == 0:
        raise ValueError("an evaluation history holds no evaluation yet")
    timesteps = np.asarray(histories[0].timesteps[:length])
    for history in histories[1:]:
        if not np.array_equal(np.asarray(history.timesteps[:length]), timesteps):
            raise ValueError("the runs were evaluated at different timesteps; use the same eval_freq for every seed")
    curves = np.stack([history.metric(strategy, metric)[:length] for history in histories])
    smoothed = exponential_moving_average(curves, span=span)
    with np.errstate(invalid="ignore"), _ignore_empty_slices():
        mean = np.nanmean(smoothed, axis=0)
        # the sample std (ddof=1), as every table and interval of the project; 0 for a single seed
        std = np.nanstd(smoothed, axis=0, ddof=1) if len(histories) > 1 else np.zeros_like(mean)
    return timesteps, mean, std


class _ignore_empty_slices:
    def __enter__(self) -> None:
        import warnings

        self._catcher = warnings.catch_warnings()
        self._catcher.__enter__()
        warnings.filterwarnings("ignore", message="Mean of empty slice")
        warnings.filterwarnings("ignore", message="Degrees of freedom <= 0")
        warnings.filterwarnings("ignore", message="All-NaN slice encountered")

    def __exit__(self, *exc: Any) -> None:
        self._catcher.__exit__(*exc)


def plot_learning_curves(
    runs: Mapping[str, Sequence[EvaluationHistory | str | os.PathLike]],
    metrics: Sequence[str] = ("SR", "CR", "FCR"),
    strategies: Sequence[str] | None = None,
    span: float = 25.0,
    path: str | os.PathLike | None = None,
    title: str | None = None,
    colors: Mapping[str, str] | None = None,
) -> Figure:
    """The paper's learning-curve figure: one panel per metric, one line (mean over seeds, +-1 std band) per
    method and strategy.

    :param runs: ``{method: [history or evaluations.npz path per seed]}``
    :param metrics: the panels
    :param strategies: which strategies to draw (``None``: every strategy each method was evaluated with)
    :param span: EMA span in evaluations
    :param path: if given, save PNG and PDF there (see :func:`save_figure`)
    :param title: figure title
    :param colors: optional colour per line label (``"IQN-greedy"``...)
    """
    if not runs:
        raise ValueError("runs is empty: give {method: [evaluation histories, one per seed]}")
    for metric in metrics:
        if metric not in METRIC_NAMES:
            raise ValueError(f"metric={metric!r} is not a summary metric; allowed: {', '.join(METRIC_NAMES)}")
    loaded = {method: [_as_history(run) for run in method_runs] for method, method_runs in runs.items()}
    # panels small enough that the text stays legible when the figure is shown at a page's width
    figure, axes = plt.subplots(1, len(metrics), figsize=(3.7 * len(metrics), 3.9), squeeze=False)
    cycle = plt.rcParams["axes.prop_cycle"].by_key().get("color", ["C0"])
    line = 0
    for method, histories in loaded.items():
        if not histories:
            raise ValueError(f"method {method!r} has no runs")
        method_strategies = histories[0].strategies if strategies is None else list(strategies)
        for strategy in method_strategies:
            label = f"{method}-{strategy}" if len(histories[0].strategies) > 1 or strategies is not None else method
            color = (colors or {}).get(label, cycle[line % len(cycle)])
            line += 1
            for axis, metric in zip(axes[0], metrics):
                timesteps, mean, std = learning_curve(histories, strategy, metric, span)
                if span != 1:  # the raw evaluations under the smoothed curve
                    _, raw, _ = learning_curve(histories, strategy, metric, 1.0)
                    axis.scatter(timesteps, raw, color=color, s=6, alpha=0.3, linewidths=0, zorder=1)
                axis.plot(timesteps, mean, color=color, linewidth=1.8, label=label, zorder=3)
                axis.fill_between(timesteps, mean - std, mean + std, color=color, alpha=0.2, linewidth=0, zorder=2)
    for axis, metric in zip(axes[0], metrics):
        axis.set_xlabel("Timesteps")
        axis.set_ylabel(METRIC_LABELS[metric])
        if metric in ("SR", "CR", "TR"):
            axis.set_ylim(-0.02, 1.02)
        axis.grid(alpha=0.3)
        axis.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
    seeds = sorted({len(histories) for histories in loaded.values()})
    seed_text = f"{seeds[0]} seed{'s' if seeds[0] > 1 else ''}" if len(seeds) == 1 else f"{seeds[0]}-{seeds[-1]} seeds"
    if span == 1:
        caption = f"Lines: mean over {seed_text} of the evaluations (not smoothed)"
    else:
        caption = (
            f"Lines: mean over {seed_text} of each seed's exponential moving average (span {span:g} evaluations)"
            "; points: the raw evaluations, mean over seeds"
        )
    if any(len(histories) > 1 for histories in loaded.values()):
        caption += "; bands: \u00b11 sample std over seeds"
    # the legend below the panels: inside one it hides curves
    return _finish_figure(figure, title, path, caption=caption, legend=axes[0][0].get_legend_handles_labels())


def _finish_figure(
    figure: Figure,
    title: str | None,
    path: str | os.PathLike | None,
    caption: str | None = None,
    legend: tuple[list[Any], list[str]] | None = None,
) -> Figure:
    """Title, tight layout, a legend (``(handles, labels)``, five to a row) and a caption under the panels, and
    the PNG and PDF files when ``path`` is given."""
    if title:
        figure.suptitle(title)
    height = figure.get_figheight()
    caption_height = 0.3 / height if caption else 0.0  # figure fractions
    legend_height = 0.0
    if legend is not None and legend[0]:
        handles, labels = legend
        legend_height = 0.28 * -(-len(labels) // 5) / height
        figure.legend(
            handles,
            labels,
            loc="lower center",
            bbox_to_anchor=(0.5, caption_height),
            ncol=min(len(labels), 5),
            fontsize="small",
            frameon=False,
        )
    figure.tight_layout(rect=(0.0, caption_height + legend_height, 1.0, 1.0))
    if caption:
        figure.text(0.5, 0.01, caption, ha="center", va="bottom", fontsize="small", color="0.3", wrap=True)
    if path is not None:
        save_figure(figure, path)
    return figure


def read_progress(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The columns of an SB3 ``progress.csv`` as float arrays (empty cells are NaN); given a run directory, its whole
    training log (:func:`read_run_progress`)."""
    import csv

    if Path(path).is_dir():
        return read_run_progress(path)
    with Path(path).open(newline="") as stream:
        rows = list(csv.DictReader(stream))
    if not rows:
        raise ValueError(f"{path} has no rows")
    columns = {}
    for key in rows[0]:
        try:
            columns[key] = np.array([float(row[key]) if row[key] not in ("", None) else np.nan for row in rows])
        except ValueError:
            continue  # a text column (qp_status)
    return columns


def read_run_progress(run_dir: str | os.PathLike) -> dict[str, np.ndarray]:
    """The whole training log of a run directory of ``sb3-driqn reproduce``, as float columns.

    A run resumed from a checkpoint at ``s`` steps keeps the interrupted process's log as
    ``progress-until-<s>.csv`` and starts ``progress.csv`` anew (SB3's CSV writer cannot append). The log is those
    files in order of ``s``, each cut to the rows after the previous segment's checkpoint and at or before its own
    (the interrupted process may have logged past the checkpoint it was resumed from, and those steps were redone),
    then ``progress.csv`` from the last checkpoint on. Rows without a step count stay with their segment. Columns
    missing from a segment are NaN there.
    """
    run_dir = Path(run_dir)
    earlier = sorted(
        (int(match.group(1)), path)
        for path in run_dir.glob("progress-until-*.csv")
        if (match := re.fullmatch(r"progress-until-(\d+)\.csv", path.name))
    )
    segments = [*earlier, (None, run_dir / "progress.csv")]
    pieces: list[dict[str, np.ndarray]] = []
    start = -np.inf
    for until, path in segments:
        if not path.is_file():
            raise FileNotFoundError(f"{path} does not exist: the run has no training log there")
        log = read_progress(path)
        steps = log.get("time/total_timesteps", np.full(len(next(iter(log.values()))), np.nan))
        end = np.inf if until is None else until
        keep = ~np.isfinite(steps) | ((steps > start) & (steps <= end))
        pieces.append({key: values[keep] for key, values in log.items()})
        start = end
    keys = list(dict.fromkeys(key for piece in pieces for key in piece))
    return {
        key: np.concatenate([piece.get(key, np.full(len(next(iter(piece.values()))), np.nan)) for piece in pieces])
        for key in keys
    }


#: The panels of :func:`plot_training_diagnostics`: ``(source, column, label)``; ``evaluations`` is the greedy rows
#: of a run's ``evaluations.csv``, ``progress`` its training log (:func:`read_run_progress`).
TRAINING_DIAGNOSTICS = (
    ("evaluations", "SR", "Greedy SR (periodic suite)"),
    ("evaluations", "value_bias", "eval/value_bias"),
    ("progress", "train/quantile_mean", "train/quantile_mean"),
    ("progress", "train/loss", "train/loss"),
)


def plot_training_diagnostics(
    runs: Mapping[str, Sequence[str | os.PathLike]],
    path: str | os.PathLike | None = None,
    title: str | None = None,
    panels: Sequence[tuple[str, str, str]] = TRAINING_DIAGNOSTICS,
    grid_step: int = 10_000,
) -> Figure:
    """What a run's training does to its values, per arm: one panel per diagnostic of :data:`TRAINING_DIAGNOSTICS`
    (the periodic greedy SR, ``eval/value_bias``, ``train/quantile_mean``, ``train/loss``), one line per arm: the
    mean over its runs, with a band from the lowest to the highest run. Each run's values are put on a common grid
    of ``grid_step`` steps by linear interpolation within its own range (no extrapolation); an arm whose runs never
    logged a diagnostic has no line in that panel (runs of older code have no ``value_bias``).

    :param runs: ``{arm: [run directory, ...]}`` (directories of ``sb3-driqn reproduce`` runs)
    :param path: if given, save PNG and PDF there (see :func:`save_figure`)
    :param title: figure title
    :param panels: ``(source, column, label)`` per panel, ``source`` ``"evaluations"`` or ``"progress"``
    :param grid_step: the common grid's step
    """
    if not runs or not all(runs.values()):
        raise ValueError("runs is empty: give {arm: [run directories, at least one]}")
    for source, _, _ in panels:
        if source not in ("evaluations", "progress"):
            raise ValueError(f"panel source {source!r} is not 'evaluations' or 'progress'")
    figure, axes = plt.subplots(1, len(panels), figsize=(3.7 * len(panels), 3.9), squeeze=False)
    cycle = plt.rcParams["axes.prop_cycle"].by_key().get("color", ["C0"])
    for index, (arm, run_dirs) in enumerate(runs.items()):
        color = cycle[index % len(cycle)]
        logs = [
            read_run_progress(run_dir) if any(source == "progress" for source, _, _ in panels) else {} for run_dir in run_dirs
        ]
        for axis, (source, column, _) in zip(axes[0], panels):
            series = []
            for run_dir, log in zip(run_dirs, logs):
                if source == "evaluations":
                    series.append(read_greedy_evaluations(run_dir, column))
                elif column in log and "time/total_timesteps" in log:
                    series.append(_one_value_per_step(log["time/total_timesteps"], log[column]))
            band = run_band(series, grid_step)
            if band is None:
                continue
            grid, mean, low, high, n_runs = band
            label = f"{arm} ({n_runs} run{'s' if n_runs > 1 else ''})"
            axis.plot(grid, mean, color=color, linewidth=1.6, label=label)
            axis.fill_between(grid, low, high, color=color, alpha=0.15, linewidth=0)
    handles: dict[str, Any] = {}
    for axis, (_, column, label) in zip(axes[0], panels):
        axis.set_xlabel("Timesteps")
        axis.set_ylabel(label)
        if column == "SR":
            axis.set_ylim(-0.02, 1.02)
        axis.grid(alpha=0.3)
        axis.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
        for handle, name in zip(*axis.get_legend_handles_labels()):
            handles.setdefault(name, handle)
    caption = "Lines: mean over an arm's runs, not smoothed; bands: from the lowest to the highest run"
    return _finish_figure(figure, title, path, caption=caption, legend=(list(handles.values()), list(handles)))


def run_band(
    series: Sequence[tuple[np.ndarray, np.ndarray]], grid_step: int = 10_000
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int] | None:
    """Several runs' ``(steps, values)`` on a common grid of ``grid_step`` steps (linear interpolation within each
    run's own range, no extrapolation): ``(grid, mean, lowest, highest, runs used)``, or ``None`` when no run has two
    points. What :func:`plot_training_diagnostics` draws per arm."""
    curves = []
    for steps, values in series:
        if len(steps) < 2:
            continue
        grid = np.arange(grid_step, steps.max() + 1, grid_step, dtype=float)
        curves.append(np.interp(grid, steps, values, left=np.nan, right=np.nan))
    if not curves:
        return None
    length = max(len(curve) for curve in curves)
    stacked = np.full((len(curves), length), np.nan)
    for row, curve in enumerate(curves):
        stacked[row, : len(curve)] = curve
    with _ignore_empty_slices(), np.errstate(invalid="ignore"):
        mean, low, high = np.nanmean(stacked, 0), np.nanmin(stacked, 0), np.nanmax(stacked, 0)
    return np.arange(1, length + 1, dtype=float) * grid_step, mean, low, high, len(curves)


def read_greedy_evaluations(run_dir: str | os.PathLike, column: str = "SR") -> tuple[np.ndarray, np.ndarray]:
    """``(timesteps, column)`` of the greedy rows of a run's ``evaluations.csv``, in order of steps (a stable sort:
    rows of one step keep their order); rows with an empty cell, or a file without the column, give nothing.

    :raises FileNotFoundError: the run has no ``evaluations.csv``
    """
    import csv

    path = Path(run_dir) / "evaluations.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist: the run has no periodic evaluations")
    steps, values = [], []
    with path.open(newline="") as stream:
        for row in csv.DictReader(stream):
            if row.get("strategy") == "greedy" and row.get(column) not in (None, ""):
                steps.append(float(row["timesteps"]))
                values.append(float(row[column]))
    steps_array, values_array = np.asarray(steps), np.asarray(values)
    order = np.argsort(steps_array, kind="stable")
    return steps_array[order], values_array[order]


def _one_value_per_step(steps: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The finite ``(step, value)`` pairs of a log column, sorted by step, rows of the same step averaged (SB3 can
    dump twice at one step, e.g. at an episode end and when training ends; a vertical segment would join them)."""
    keep = np.isfinite(values) & np.isfinite(steps)
    unique, inverse = np.unique(steps[keep], return_inverse=True)
    sums = np.bincount(inverse, weights=values[keep], minlength=len(unique))
    counts = np.bincount(inverse, minlength=len(unique))
    return unique, sums / np.maximum(counts, 1)


def plot_group_weights(
    runs: Sequence[str | os.PathLike],
    group_names: Sequence[str],
    span: float = 25.0,
    path: str | os.PathLike | None = None,
    title: str | None = None,
) -> Figure:
    """DRIQN's training log: the QP weight lambda_j and the loss f_j of each noise group against steps, one thin
    line per seed (EMA-smoothed over log rows; rows logged at the same step are first averaged into one) and the
    mean over seeds.

    :param runs: one ``progress.csv``, or one run directory (its whole log, resumed segments included), per seed
    :param group_names: the groups' names, in group order (e.g. the noise conditions)
    :param span: EMA span in log rows
    :param path: if given, save PNG and PDF there
    :param title: figure title
    """
    if not runs:
        raise ValueError("runs is empty: give one progress.csv per seed")
    logs = [read_progress(run) for run in runs]  # a directory: its whole log
    figure, axes = plt.subplots(1, 2, figsize=(10, 3.6), squeeze=False)
    cycle = plt.rcParams["axes.prop_cycle"].by_key().get("color", ["C0"])
    for panel, (axis, key, label) in enumerate(
        zip(axes[0], ("train/lambda_", "train/group_loss_"), ("QP weight $\\lambda_j$", "Group loss $f_j$"))
    ):
        for group, name in enumerate(group_names):
            color = cycle[group % len(cycle)]
            curves = []
            for log in logs:
                if f"{key}{group}" not in log:
                    raise ValueError(
                        f"a progress.csv has no column {key}{group}: is it a DRIQN run with {len(group_names)} groups?"
                    )
                steps, values = _one_value_per_step(log["time/total_timesteps"], log[f"{key}{group}"])
                smoothed = exponential_moving_average(values, span=span)
                axis.plot(steps, smoothed, color=color, alpha=0.3, linewidth=0.8)
                curves.append((steps, smoothed))
            grid = curves[0][0]
            mean = np.mean([np.interp(grid, xs, ys) for xs, ys in curves], axis=0)
            axis.plot(grid, mean, color=color, linewidth=2.0, label=name)
        axis.set_xlabel("Timesteps")
        axis.set_ylabel(label)
        if panel == 0:
            axis.set_ylim(-0.02, 1.02)
        axis.grid(alpha=0.3)
        axis.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
        axis.legend(loc="best", fontsize="small")
    caption = f"Thin lines: each seed's log, exponential moving average over {span:g} log rows; thick lines: mean over seeds"
    return _finish_figure(figure, title, path, caption=caption if span != 1 else None)


def _draw_scenario(axis: Axes, scenario: Any, goal_radius: float, width: float, height: float, flow: bool) -> None:
    """The scenario (flow field, cores, obstacles, start, goal), drawn by :func:`usv_nav.render.plot_scenario`."""
    from usv_nav.render import plot_scenario

    plot_scenario(scenario, ax=axis, flow=flow, legend=False, width=width, height=height, goal_radius=goal_radius)


def _scenario_handles(scenario: Any) -> list[Any]:
    """Legend entries of what :func:`usv_nav.render.plot_scenario` draws (its own legend is off here)."""
    from matplotlib.lines import Line2D
    from usv_nav.scenario import as_scenario

    scenario = as_scenario(scenario)
    handles = [
        Line2D([], [], marker="o", color="limegreen", ls="", markersize=8, label="start"),
        Line2D([], [], marker="*", color="goldenrod", ls="", markersize=12, label="goal (dashed: its radius)"),
    ]
    if scenario.obstacles:
        handles.append(Line2D([], [], marker="o", color="dimgray", ls="", markersize=9, label="obstacle"))
    if any(core.clockwise for core in scenario.cores):
        handles.append(Line2D([], [], marker="o", color="tab:red", ls="", label="vortex core (clockwise)"))
    if any(not core.clockwise for core in scenario.cores):
        handles.append(Line2D([], [], marker="o", color="tab:green", ls="", label="vortex core (counter-clockwise)"))
    return handles


def _outcome_handles(outcomes: set[str]) -> list[Any]:
    """Legend entries of the end-of-path markers that appear (in black: the colour is the path's)."""
    from matplotlib.lines import Line2D

    return [
        Line2D([], [], marker=marker, color="black", ls="", markersize=7, label=f"end: {outcome}")
        for outcome, marker in OUTCOME_MARKERS.items()
        if outcome in outcomes
    ]


def plot_trajectories(
    scenario: Any,
    trajectories: Mapping[str, np.ndarray | NavigationEvaluation | Any],
    outcomes: Mapping[str, str] | None = None,
    ax: Axes | None = None,
    path: str | os.PathLike | None = None,
    title: str | None = None,
    goal_radius: float = 2.0,
    width: float = 50.0,
    height: float = 50.0,
    colors: Mapping[str, str] | None = None,
    flow: bool = True,
) -> Figure:
    """One scenario with the path of each method (the paper's trajectory figures).

    :param scenario: the scenario (``usv_nav.Scenario``, dict, or original entry)
    :param trajectories: ``{method: positions (T, 2)}``, or an :class:`EpisodeRecord` with a trajectory, or a
        one-episode :class:`NavigationEvaluation`
    :param outcomes: ``{method: outcome}`` for the end markers (taken from records when given those)
    :param ax: draw into this axis (``None``: a new figure)
    :param path: if given, save PNG and PDF there
    :param title: axis title
    :param goal_radius: radius of the goal circle (m)
    :param width: map width (m)
    :param height: map height (m)
    :param colors: optional colour per method
    :param flow: draw the flow field (speed background and arrows)
    """
    if not trajectories:
        raise ValueError("trajectories is empty: give {method: positions (T, 2)}")
    outcomes = dict(outcomes or {})
    if ax is None:
        figure, ax = plt.subplots(figsize=(5.5, 5.5))
    else:
        figure = ax.figure
    _draw_scenario(ax, scenario, goal_radius, width, height, flow)
    cycle = TRAJECTORY_COLORS
    paths: list[Any] = []
    shown: set[str] = set()
    for position, (method, item) in enumerate(trajectories.items()):
        if isinstance(item, NavigationEvaluation):
            if len(item.episodes) != 1:
                raise ValueError(f"{method}: a NavigationEvaluation of {len(item.episodes)} episodes; give one episode")
            item = item.episodes[0]
        if hasattr(item, "trajectory"):
            if item.trajectory is None:
                raise ValueError(f"{method}: the episode has no trajectory; evaluate with return_trajectories=True")
            outcomes.setdefault(method, item.outcome)
            item = item.trajectory
        points = np.asarray(item, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 2 or len(points) == 0:
            raise ValueError(f"{method}: trajectory must have shape (T, 2), got {points.shape}")
        color = (colors or {}).get(method, cycle[position % len(cycle)])
        outcome = outcomes.get(method)
        label = method if outcome is None else f"{method} ({outcome})"
        (line,) = ax.plot(points[:, 0], points[:, 1], color=color, linewidth=1.8, label=label, zorder=6)
        paths.append(line)
        if outcome is not None:
            ax.plot(*points[-1], marker=OUTCOME_MARKERS.get(outcome, "o"), color=color, markersize=9, zorder=7)
            shown.add(outcome)
    ax.legend(
        handles=paths + _scenario_handles(scenario) + _outcome_handles(shown),
        loc="upper center",
        bbox_to_anchor=(0.5, -0.1),  # below the map, where it hides nothing
        ncol=2,
        fontsize="small",
        frameon=False,
    )
    if title:
        ax.set_title(title)
    if path is not None:
        save_figure(figure, path)
    return figure


def compare_trajectories(
    policies: Mapping[str, Any],
    scenario: Any,
    env_kwargs: Mapping[str, Any] | None = None,
    noise: Any = None,
    seed: int = 0,
    strategies: Mapping[str, str] | None = None,
    path: str | os.PathLike | None = None,
    title: str | None = None,
    ax: Axes | None = None,
) -> tuple[Figure, dict[str, NavigationEvaluation]]:
    """Run each policy once on ``scenario`` (same seed and noise for all) and plot the paths.

    A model trained on an observation history (its recorded ``frame_stack``, :func:`usv_nav.history.FrameHistory`)
    runs with the same history; with one seed the noise values at each step are the same for every policy.

    :param policies: ``{label: policy}`` (planners, SB3 models, IQN/DRIQN)
    :param scenario: the scenario
    :param env_kwargs: environment arguments
    :param noise: noise options (see :func:`~sb3_driqn.navigation.evaluation.noise_kwargs`)
    :param seed: the evaluation seed
    :param strategies: ``{label: strategy}`` for IQN-family policies (default greedy)
    :param path: if given, save PNG and PDF there
    :param title: axis title
    :param ax: draw into this axis
    :return: the figure and the evaluations
    """
    evaluations = {
        label: evaluate_navigation(
            policy,
            [scenario],
            strategy=(strategies or {}).get(label, "greedy"),
            seed=seed,
            return_trajectories=True,
            **_environment_arguments(policy, env_kwargs, noise),
        )
        for label, policy in policies.items()
    }
    width = float((env_kwargs or {}).get("width", 50.0))
    height = float((env_kwargs or {}).get("height", 50.0))
    goal_radius = float((env_kwargs or {}).get("goal_radius", 2.0))
    figure = plot_trajectories(
        scenario, evaluations, ax=ax, path=path, title=title, width=width, height=height, goal_radius=goal_radius
    )
    return figure, evaluations


def _environment_arguments(policy: Any, env_kwargs: Mapping[str, Any] | None, noise: Any) -> dict[str, Any]:
    """:func:`evaluate_navigation`'s environment arguments for ``policy``: ``env_kwargs`` and ``noise``, or for a
    model of more than one frame (:func:`~sb3_driqn.experiments.models.model_frame_stack`) a factory adding that
    history."""
    frames = model_frame_stack(policy) if hasattr(policy, "__dict__") else 1
    if frames <= 1:
        return {"env_kwargs": env_kwargs, "noise": noise}
    return {"env_factory": lambda: FrameHistory(make_evaluation_env(env_kwargs, noise), frames)}


def _documentation_figure(folder: Path, scenario_index: int = 3) -> list[Path]:
    """The docs figure: APF and Bug on one scenario of the default suite, without noise and under gaussian noise
    of variance 0.6."""
    scenario = evaluation_suite(15, seed=0)[scenario_index]
    figure, axes = plt.subplots(1, 2, figsize=(11, 5.5))
    planners = {label: make_planner(name) for name, label in PLANNER_LABELS.items()}
    compare_trajectories(planners, scenario, seed=0, ax=axes[0], title="no noise")
    # A one-scenario suite gets noise group 0 of the list: gaussian.
    compare_trajectories(
        planners,
        scenario,
        noise={"conditions": ["gaussian", "poisson"], "level": 0.6},
        seed=0,
        ax=axes[1],
        title="gaussian noise, variance 0.6 on all 26 values",
    )
    figure.tight_layout()
    return save_figure(figure, folder / "planner_trajectories")


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m sb3_driqn.experiments.plots``: learning curves from ``evaluations.npz`` files, or the docs figure."""
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument(
        "--runs",
        nargs="*",
        default=[],
        metavar="METHOD=PATH[,PATH...]",
        help="evaluations.npz files (or their folders) per method, one per seed",
    )
    parser.add_argument("--metrics", nargs="*", default=["SR", "CR", "FCR"])
    parser.add_argument("--span", type=float, default=25.0)
    parser.add_argument("--out", type=Path, required=True, help="output path without suffix (PNG and PDF are written)")
    parser.add_argument("--docs-figure", action="store_true", help="write the trajectory figure of docs/evaluation.md")
    arguments = parser.parse_args(argv)
    if arguments.docs_figure:
        for written in _documentation_figure(arguments.out):
            print(written)
        return
    runs: dict[str, list[str]] = {}
    for item in arguments.runs:
        method, separator, paths = item.partition("=")
        if not separator or not paths:
            parser.error(f"--runs entry {item!r} must look like METHOD=PATH[,PATH...]")
        runs[method] = paths.split(",")
    if not runs:
        parser.error("give --runs METHOD=PATH[,PATH...] (or --docs-figure)")
    figure = plot_learning_curves(runs, metrics=arguments.metrics, span=arguments.span)
    for written in save_figure(figure, arguments.out):
        print(written)


if __name__ == "__main__":
    main()

"""The results page of a reproduction sweep (``sb3-driqn report``): tables, confidence intervals, the paper's
numbers beside ours, figures, and how the runs were made.

:func:`write_report` reads the output directory of ``sb3-driqn reproduce`` (one noise setting of Table 1) and
writes one markdown page:

- the table in the paper's layout (mean +- sample std over seeds) of the final models on the evaluation suite, and
  on the held-out suite (every scenario under every noise condition, with the SR per condition and the
  worst-condition SR), and of the best checkpoints there; the paper's Table 1 column at the same level;
- SR per row with its Student-t 95% interval over seeds (:func:`~sb3_driqn.navigation.metrics.t_interval`; the
  percentile bootstrap :func:`~sb3_driqn.navigation.metrics.bootstrap_ci` is an option), for both suites, with the
  worst-condition SR and the sonar-reliance drop, beside the paper's SR;
- the SR per noise condition and the sonar reliance (clean vs sonar blanked) of every row on the held-out suite;
- paired comparisons of rows over seeds (:func:`paired_comparison`: the difference with its t-interval and the
  exact sign-flip p-value), as generated sentences;
- the figures: learning curves and trajectories (:func:`~sb3_driqn.experiments.reproduce.write_figures`), and for
  DRIQN the QP weights and group losses from the runs' ``progress.csv``
  (:func:`~sb3_driqn.experiments.plots.plot_group_weights`);
- the runs: seeds, steps, wall time per method, the command, the library versions and the machine.

A hand-written discussion (``notes``) is placed after the tables; the page says which parts are generated.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import warnings
from collections.abc import Collection, Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

from sb3_driqn.common.io import atomic_write_text
from sb3_driqn.experiments import plots
from sb3_driqn.experiments.models import PLANNERS, TRAINABLE_ALGOS, algorithm_class
from sb3_driqn.experiments.presets import METHODS, STRATEGIES, NoiseSetting, choose_setting, get_method, get_table
from sb3_driqn.experiments.protocol import (
    BEST_HELDOUT_FILE,
    BEST_HELDOUT_SONAR_FILE,
    best_checkpoint_heldout,
    best_heldout_records,
    evaluate_best_checkpoints,
    is_current_heldout_file,
    reevaluate_heldout,
    reevaluate_sonar_under_noise,
)
from sb3_driqn.experiments.reproduce import render_tables, row_summaries, table_columns, write_figures
from sb3_driqn.experiments.rundir import HELDOUT_EVALUATION_FILE, finished_runs, read_run_config
from sb3_driqn.experiments.stats import (
    INTERVALS,
    comparison_sentence,
    format_paired_difference,
    paired_comparison,
    sr_intervals,
    values_by_seed,
)
from sb3_driqn.experiments.sweep import cpu_model, load_results
from sb3_driqn.experiments.tables import load_paper_table, paper_table1_column, results_table, rows_from_summaries
from sb3_driqn.experiments.training import recorded_preset
from sb3_driqn.navigation.metrics import condition_sr_column, is_missing, summarize_by_noise_group
from sb3_driqn.navigation.strategies import PLANNER_LABELS

__all__ = [
    "BEST_HELDOUT_FILE",
    "BEST_HELDOUT_SONAR_FILE",
    "DEFAULT_COMPARISONS",
    "default_comparisons",
    "INTERVALS",
    "best_checkpoint_heldout",
    "comparison_sentence",
    "environment_description",
    "evaluate_best_checkpoints",
    "is_current_heldout_file",
    "paired_comparison",
    "reevaluate_heldout",
    "reevaluate_sonar_under_noise",
    "sr_by_condition",
    "sr_intervals",
    "values_by_seed",
    "write_report",
]

_PACKAGES = ("sb3-driqn", "stable-baselines3", "sb3-contrib", "torch", "gymnasium", "numpy", "cvxpy", "clarabel", "scipy")


def sr_by_condition(runs_dir: str | os.PathLike, table: int | str = 1) -> dict[str, dict[str, list[float]]]:
    """Per Table 1 row: the SR of each noise condition on the held-out suite, one value per seed (from the
    episodes of ``heldout_evaluation.json``). Equal SRs mean the groups are equally hard, and leave the DRO
    step little to trade between them."""

    spec = get_table(table)
    found: dict[str, dict[str, list[float]]] = {}
    for run_dir, _, result in sorted(finished_runs(Path(runs_dir)), key=lambda run: str(run[0])):
        path = run_dir / HELDOUT_EVALUATION_FILE
        if not path.is_file():
            continue
        for strategy, evaluation in json.loads(path.read_text()).items():
            method = get_method(result["method"])
            label = spec.row_label(method.name, strategy if method.algo not in PLANNERS else None)
            names = {episode["noise_group"]: episode["noise_condition"] for episode in evaluation["episodes"]}
            for group, summary in summarize_by_noise_group(evaluation["episodes"]).items():
                found.setdefault(label, {}).setdefault(str(names.get(group, group)), []).append(float(summary["SR"]))
    order = [spec.row_label(method, strategy) for method, strategy in spec.rows]
    return {label: found[label] for label in order if label in found}


def _rows_for(results: dict[str, Any], source: str, table: int | str = 1) -> dict[str, list[dict[str, Any]]]:
    """``{row label: [summary per seed]}`` of a table's rows (Table 1 by default) from the run records (one noise
    setting), by run id."""

    return row_summaries(get_table(table), dict(sorted(results.items())), source)


#: The comparisons of the results page: each DRIQN row against its IQN row, IQN against DQN, greedy vs adaptive.
DEFAULT_COMPARISONS = (
    ("DRIQN-greedy", "IQN-greedy"),
    ("DRIQN-adaptive", "IQN-adaptive"),
    ("IQN-greedy", "DQN-greedy"),
    ("DRIQN-greedy", "DQN-greedy"),
    ("IQN-greedy", "IQN-adaptive"),
)


def default_comparisons(spec: Any) -> tuple[tuple[str, str], ...]:
    """The paired comparisons a page shows by default: those of :data:`DEFAULT_COMPARISONS` whose rows Table 1 or 2
    has; for Table 3 DRIQN-W against DRIQN, greedy and adaptive; for a study every other trained method's greedy row
    against IQN's greedy row (its arms against its baseline)."""
    if spec.key is None and spec.number == 3:  # the subject against DRIQN, strategy by strategy
        return tuple((f"DRIQN-W-{strategy}", f"DRIQN-{strategy}") for strategy in STRATEGIES)
    if spec.key is None:
        labels = {spec.row_label(method, strategy) for method, strategy in spec.rows}
        return tuple(pair for pair in DEFAULT_COMPARISONS if set(pair) <= labels)
    baseline = spec.row_label("IQN", "greedy")
    rows = [spec.row_label(method, strategy) for method, strategy in spec.rows if strategy == "greedy"]
    if baseline not in rows:
        return ()
    return tuple((row, baseline) for row in rows if row != baseline)


def _number(value: float) -> str:
    """Two decimals, without a "-0.00"."""
    text = f"{value:.2f}"
    return "0.00" if text == "-0.00" else text


def _interval_text(interval: dict[str, Any] | None) -> str:
    if interval is None:
        return "n/a"
    if is_missing(interval["low"]):
        return f"{_number(interval['mean'])} (1 run)"
    return f"{_number(interval['mean'])} [{_number(interval['low'])}, {_number(interval['high'])}]"


def _mean_std_text(values: list[float]) -> str:
    if not values:
        return "n/a"
    if len(values) == 1:
        return _number(values[0])
    return f"{_number(float(np.mean(values)))} ± {_number(float(np.std(values, ddof=1)))}"


def environment_description() -> dict[str, Any]:
    """Python, the library versions and the machine (CPU model and count)."""
    versions = {}
    for package in _PACKAGES:
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = "not installed"
    return {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "versions": versions,
    }


def _run_times(
    runs: Sequence[tuple[Path, dict[str, Any], dict[str, Any]]],
) -> tuple[dict[str, list[float]], dict[str, int], dict[str, int]]:
    """Wall time (s) of each finished run made in one go, by method (from the sweep's ``status.json``), the number
    of runs per method that were resumed from a checkpoint (their ``status.json`` times only the last segment), and
    the machines the runs were made on (``"host (CPU)"``, or the host alone where a run did not record its CPU, with
    the number of runs: ``{machine: runs}``), of ``runs`` (:func:`finished_runs`)."""

    times: dict[str, list[float]] = {}
    resumed: dict[str, int] = {}
    machines: dict[str, int] = {}
    for run_dir, _, result in runs:
        try:
            status = json.loads((run_dir / "status.json").read_text())
        except (OSError, ValueError):
            continue
        if "elapsed_s" not in status:
            continue
        machine = str(status.get("host", "unknown host")) + (f" ({status['cpu']})" if status.get("cpu") else "")
        machines[machine] = machines.get(machine, 0) + 1
        if result.get("resumed_from") is not None:
            resumed[result["method"]] = resumed.get(result["method"], 0) + 1
        else:
            times.setdefault(result["method"], []).append(float(status["elapsed_s"]))
    return times, resumed, dict(sorted(machines.items()))


def paper_rows_for(
    spec: Any, setting: NoiseSetting, paper_results: str | os.PathLike | None = None
) -> dict[str, dict[str, Any]] | None:
    """The paper's numbers beside a page of table ``spec`` at ``setting``: ``{row label: {metric: value}}`` under
    our row labels (Table 2's greedy ``"DQN"`` is our ``"DQN-greedy"``), for the paper's rows alone; ``None`` for
    a study, and for a setting the paper's table does not have (Table 1 at a level it has no column for).

    :param spec: the table
    :param setting: the page's noise setting
    :param paper_results: a ``paper_results.json`` (default: the copy shipped in the package)
    """

    if spec.key is not None or not spec.paper_key or not setting.is_uniform:
        return None
    if spec.number == 1:
        found = paper_table1_column(setting.level, paper_results)
    elif setting in get_table(spec.number).settings:
        found = load_paper_table(paper_results, spec.paper_key)[0]
    else:
        found = None
    if found is None:
        return None
    labels = {spec.paper_label(method, strategy): spec.row_label(method, strategy) for method, strategy in spec.paper_rows}
    return {labels[key]: values for key, values in found.items() if key in labels}


def _figure_link(path: Path, page: Path) -> str:
    return os.path.relpath(path, page.parent).replace(os.sep, "/")


def write_report(
    results: str | os.PathLike,
    page: str | os.PathLike,
    figures_dir: str | os.PathLike,
    *,
    paper_results: str | os.PathLike | None = None,
    notes: str | os.PathLike | None = None,
    summary: str | os.PathLike | None = None,
    command: str | None = None,
    title: str = "Results",
    interval: str = "t",
    comparisons: Sequence[tuple[str, str]] | None = None,
    table: int | str = 1,
    level: float | None = None,
) -> Path:
    """Write the results page of the sweep in ``results`` (an output directory of ``sb3-driqn reproduce``).

    :param results: the sweep's output directory (with ``runs/``)
    :param page: the markdown file to write
    :param figures_dir: where the figures go (linked from the page by relative paths)
    :param paper_results: the paper's ``paper_results.json`` (default: the copy shipped in the package)
    :param notes: a markdown file with the discussion, inserted after the tables
    :param summary: a markdown file placed right under the title (the findings in short)
    :param command: the command that ran the sweep (shown on the page)
    :param title: the page's title
    :param interval: the interval of the means over seeds: ``"t"`` (Student-t 95%, the default) or
        ``"bootstrap"`` (percentile bootstrap, labelled as such: with few seeds it is not a 95% interval)
    :param comparisons: pairs of rows compared by their paired difference over seeds (rows without runs are left
        out); default: :func:`default_comparisons` (Tables 1 and 2: :data:`DEFAULT_COMPARISONS`; Table 3: DRIQN-W
        against DRIQN; a study: every arm's greedy row against IQN's)
    :param table: the table the runs make (1, 2, 3) or a study (``"dro-rare-hard"``): its rows, columns and
        comparisons; the paper's numbers are shown for its tables at a setting the paper has (Table 1 at 0.6, 0.4
        and 0.2, Table 2 at 0.5, Table 3 at 0.6). The page covers the runs of the table's methods alone, so that a
        directory may hold two tables' runs (Table 3's DRIQN-W beside Table 1 at 0.6)
    :param level: the noise level whose runs the page covers, for a directory with runs at several levels (one
        sweep of ``reproduce --levels 0.4 0.2``); ``None`` when the directory holds one noise setting
    :return: the page's path
    """
    if interval not in INTERVALS:
        raise ValueError(f"interval={interval!r} is not an interval; allowed: {', '.join(map(repr, INTERVALS))}")
    results, page, figures_dir = Path(results), Path(page), Path(figures_dir)
    runs_dir = results / "runs" if (results / "runs").is_dir() else results
    records = load_results(runs_dir)
    skipped = dict(records.skipped)  # damaged runs: named on the page, never left out in silence
    if not records:
        raise ValueError(f"no finished runs under {runs_dir}; run `sb3-driqn reproduce` first")
    setting = choose_setting((NoiseSetting.from_json(record["setting"]) for record in records.values()), runs_dir, level)
    spec = get_table(table)
    # the table's methods alone: a directory can hold the runs of two tables (Table 3 beside Table 1 at 0.6)
    methods = set(spec.methods)
    records = {
        run_id: record
        for run_id, record in records.items()
        if NoiseSetting.from_json(record["setting"]) == setting and record.get("method") in methods
    }
    if not records:
        raise ValueError(f"no finished runs of {spec.caption_name}'s methods ({', '.join(sorted(methods))}) under {runs_dir}")
    if comparisons is None:
        comparisons = default_comparisons(spec)
    suite_tables = render_tables([table], runs_dir, source="final", setting=setting)[table]["markdown"]
    has_heldout = any(record.get("heldout") for record in records.values())
    heldout_tables = (
        render_tables([table], runs_dir, source="heldout", setting=setting)[table]["markdown"] if has_heldout else None
    )
    paper_rows = paper_rows_for(spec, setting, paper_results)
    figures = _page_figures(runs_dir, figures_dir, setting, methods)
    best_records = best_heldout_records(runs_dir, setting, methods)

    lines = _header_section(title, summary, setting, records, interval) + _skipped_section(skipped, runs_dir)
    suite_size = _suite_size(runs_dir, setting, methods)
    lines += _table_sections(suite_tables, heldout_tables, best_records, paper_rows, spec, setting, table, suite_size)
    lines += _interval_section(records, best_records, has_heldout, paper_rows, interval, table)
    lines += _condition_section(records, best_records, setting, has_heldout, table)
    lines += _sonar_section(records, best_records, table)
    lines += _sonar_noise_section(records, table)
    lines += _comparison_section(records, best_records, has_heldout, comparisons, table)
    if notes is not None:
        lines += [Path(notes).read_text().rstrip(), ""]
    lines += ["## Figures", ""]
    for figure_path in figures:
        if figure_path.suffix == ".png":
            lines += [f"![{figure_path.stem}]({_figure_link(figure_path, page)})", ""]
    lines += _runs_section(runs_dir, setting, methods, command)
    atomic_write_text(page, "\n".join(lines))
    return page


def _page_figures(runs_dir: Path, figures_dir: Path, setting: NoiseSetting, methods: Collection[str]) -> list[Path]:
    """The page's figures: learning curves and trajectories (:func:`write_figures`), and the QP weights over training,
    one figure per method of the DRIQN family (their logs have ``train/lambda_<g>``)."""
    matplotlib.use("Agg")  # figures are written to files, never shown
    figures = write_figures(runs_dir, figures_dir, setting=setting, methods=methods)
    driqn_logs: dict[str, list[Path]] = {}
    for run_dir, _, result in finished_runs(runs_dir, setting, methods):
        method = result["method"]
        if METHODS[method].algo == "driqn" and (run_dir / "progress.csv").is_file():
            driqn_logs.setdefault(method, []).append(run_dir)  # the whole log, the segments of a resumed run included
    for method in (name for name in METHODS if name in driqn_logs):
        stem = "driqn" if method == "DRIQN" else method.lower().replace("-", "_")
        try:
            figure = plots.plot_group_weights(
                sorted(driqn_logs[method]),
                list(setting.conditions),
                title=f"{method}: QP weights and group losses, {setting.label}",
            )
        except ValueError as error:  # e.g. a short run that never saw the rare group: no lambda of it was logged
            warnings.warn(f"no QP-weights figure for {method}: {error}", RuntimeWarning, stacklevel=3)
            continue
        figures += plots.save_figure(figure, figures_dir / f"{stem}_group_weights_{setting.name}")
        plt.close(figure)
    return figures


def _skipped_section(skipped: dict[str, str], runs_dir: Path) -> list[str]:
    """A notice naming the finished runs left out because a file of theirs is damaged (nothing when none is)."""
    if not skipped:
        return []
    lines = [
        f"> **{len(skipped)} finished run(s) left out**: a file of theirs is damaged, so the tables below do not count "
        "them. `sb3-driqn reproduce` with the same arguments runs them again.",
        ">",
    ]
    for run_dir, reason in sorted(skipped.items()):
        name = Path(run_dir).relative_to(runs_dir) if Path(run_dir).is_relative_to(runs_dir) else run_dir
        lines.append(f"> - `{name}`: {reason}")
    return [*lines, ""]


def _header_section(
    title: str, summary: str | os.PathLike | None, setting: NoiseSetting, records: dict[str, Any], interval: str
) -> list[str]:
    """The title, the summary file, and the line saying the noise, the runs and what the numbers are."""
    lines = [f"# {title}", ""]
    if summary is not None:
        lines += [Path(summary).read_text().rstrip(), ""]
    return lines + [
        "<!-- generated by `sb3-driqn report`; the discussion comes from the notes file -->",
        "",
        f"Noise: {setting.label}. Runs: "
        + ", ".join(f"{method} {count}" for method, count in _count_by_method(records).items())
        + ". Tables are mean ± sample std over seeds (ddof = 1); intervals are "
        + ("Student-t 95% intervals of the mean over seeds." if interval == "t" else _BOOTSTRAP_NOTE),
        "",
    ]


def _suite_size(runs_dir: Path, setting: NoiseSetting, methods: Collection[str]) -> str:
    """The number of scenarios of the runs' evaluation suite, from their unit configs (``reproduce
    --eval-scenarios``): ``"3"``, or ``"3/15"`` when the runs differ; ``"15"`` (the presets') when none says."""
    sizes = sorted(
        {
            int(config["n_eval_scenarios"])
            for _, config, _ in finished_runs(runs_dir, setting, methods)
            if isinstance(config.get("n_eval_scenarios"), int)
        }
    )
    return "/".join(map(str, sizes)) if sizes else "15"


def _table_sections(
    suite_tables: str,
    heldout_tables: str | None,
    best_records: dict[str, Any],
    paper_rows: dict | None,
    spec: Any,
    setting: NoiseSetting,
    table: int | str,
    suite_size: str = "15",
) -> list[str]:
    """The tables: final models on the evaluation suite and on the held-out suite, best checkpoints on the held-out
    suite, and the paper's table (``suite_size``: the runs' number of scenarios in the evaluation suite)."""
    lines = [
        "## Final models on the evaluation suite",
        "",
        f"The {suite_size}-scenario suite of the periodic evaluations, each scenario under one fixed noise condition "
        "(round-robin), as during training.",
        "",
        suite_tables,
        "",
    ]
    if heldout_tables is not None:
        lines += ["## Final models on the held-out suite", "", _GRID_NOTE, "", heldout_tables, ""]
    if best_records:
        best_columns = table_columns(spec, "heldout")
        best_rows, _ = rows_from_summaries(
            {label: {None: found} for label, found in _rows_for(best_records, "best", table).items()}, best_columns
        )
        lines += [
            "## Best checkpoints on the held-out suite",
            "",
            "Each run's best checkpoint (the highest greedy SR on the evaluation suite during training), evaluated "
            "on the held-out suite, every scenario under every noise condition (mean ± sample std over seeds).",
            "",
            results_table(best_rows, columns=best_columns),
            "",
        ]
    if paper_rows is not None:
        lines += [
            f"## The paper's Table {spec.number}" + (f" at level {setting.level:g}" if spec.number == 1 else ""),
            "",
            "1.5e6 training steps, mean of 9 seeds (from `paper_results.json`; the paper gives no std).",
            "",
            results_table(paper_rows, show_std=False),
            "",
        ]
    return lines


def _runs_section(runs_dir: Path, setting: NoiseSetting, methods: Collection[str], command: str | None) -> list[str]:
    """How the runs were made: the command, the wall times per method, the machines, the versions."""
    environment = environment_description()
    runs = finished_runs(runs_dir, setting, methods)  # read once: a damaged run is named once
    times, resumed, machines = _run_times(runs)
    made_on = "; ".join(f"{machine}: {count} run{'s' * (count != 1)}" for machine, count in machines.items())
    lines = ["## How the runs were made", ""]
    if command:
        lines += ["```", command, "```", ""]
    lines += [
        "| Method | runs in one go | resumed runs | wall time per run in one go (s), mean [min, max] |",
        "|---|---|---|---|",
    ]
    for method in (name for name in METHODS if name in times or name in resumed):
        values = times.get(method, [])
        spread = f"{np.mean(values):.0f} [{min(values):.0f}, {max(values):.0f}]" if values else "n/a"
        lines.append(f"| {method} | {len(values)} | {resumed.get(method, 0)} | {spread} |")
    total = sum(sum(values) for values in times.values())
    return lines + [
        "",
        _hyperparameters_line(runs),
        "",
        f"Sum of the wall times of the runs made in one go: {total / 3600:.2f} h (each run includes its periodic and "
        "final evaluations). A run resumed from a checkpoint records the time of its last segment only, so resumed runs "
        "are left out of the times.",
        "",
        f"Runs made on: {made_on or 'no machine recorded'} (each run's host name, and its CPU where the run recorded"
        " it; runs made before the CPU was recorded show the host alone, and two machines can share a host name).",
        "",
        f"This page was written on: {environment['cpu']}, {environment['cpu_count']} CPUs, {environment['platform']}, "
        f"Python {environment['python']}.",
        "",
        "Versions where the page was written: "
        + ", ".join(f"{package} {version}" for package, version in environment["versions"].items())
        + ".",
        "",
    ]


def _hyperparameters_line(runs: Sequence[tuple[Path, dict[str, Any], dict[str, Any]]]) -> str:
    """Which packaged hyperparameter preset the learned ``runs`` (:func:`finished_runs`) read (their
    ``run_config.json``; a run that records none was made before the presets split and read what the paper preset
    holds), and each method's own changes."""
    presets: dict[str, dict[str, int]] = {}
    for run_dir, _, result in runs:
        if result["method"] not in METHODS or not METHODS[result["method"]].trained:
            continue
        try:
            config = read_run_config(run_dir)
            preset = (config.get("hyperparams_file") or recorded_preset(config)) if config else None
        except ValueError:
            continue  # a damaged run_config.json: the validation of the results names it
        if preset is None:
            continue
        counts = presets.setdefault(result["method"], {})
        counts[preset] = counts.get(preset, 0) + 1
    if not presets:
        return "Hyperparameters: no learned run records them."
    parts = []
    for method, counts in presets.items():
        changes = ", ".join(f"{key}={value!r}" for key, value in METHODS[method].algo_kwargs.items())
        read = " and ".join(f"{name} ({count} run{'s' * (count != 1)})" for name, count in sorted(counts.items()))
        parts.append(f"{method}: {read}" + (f", with {changes}" if changes else ""))
    return (
        "Hyperparameters, by the preset each run read (`paper`: `sb3_driqn/hyperparams/paper/`, the reproduction's; "
        "`default`: the product's defaults; a run made before the two split read what `paper` holds) and each "
        "method's own changes: " + "; ".join(parts) + "."
    )


_GRID_NOTE = (
    "Every held-out scenario under every noise condition (a paired scenario x condition grid, the noise of each pair "
    "fixed by the suite seed, the same for every method), so the per-condition SRs are not confounded with the "
    "scenarios. Worst-condition SR: per run the lowest of its per-condition SRs, then mean ± sample std over seeds."
)
_BOOTSTRAP_NOTE = (
    "percentile bootstrap intervals of the mean over seeds (nominal 95%; with 5 seeds such an interval covers the "
    "mean about 83% of the time, so it is not a 95% confidence interval)."
)


def _seed_phrase(intervals: Mapping[str, Mapping[str, Any]]) -> str:
    """ "5 seeds", "1 to 5 seeds" or "one seed" for the rows of an interval table (planners left out)."""
    counts = sorted({int(entry["n"]) for label, entry in intervals.items() if label not in PLANNER_LABELS.values()})
    if not counts:
        return "one run"
    if counts[0] == counts[-1]:
        return "one seed" if counts[0] == 1 else f"{counts[0]} seeds"
    return f"{counts[0]} to {counts[-1]} seeds"


def _interval_section(records, best_records, has_heldout, paper_rows, interval, table=1) -> list[str]:
    """The SR of every row with its interval over seeds, on the suite, the held-out suite (SR, worst-condition SR,
    sonar drop) and for the best checkpoints."""
    suite_sr = sr_intervals(records, "final", interval=interval, table=table)
    heldout_sr = sr_intervals(records, "heldout", interval=interval, table=table) if has_heldout else {}
    worst_sr = sr_intervals(records, "heldout", interval=interval, metric="SR_worst", table=table) if has_heldout else {}
    sonar_drop = (
        sr_intervals(records, "heldout_sonar", interval=interval, metric="SR_drop", table=table) if has_heldout else {}
    )
    best_sr = sr_intervals(best_records, "best", interval=interval, table=table) if best_records else {}
    name = "95% t-interval" if interval == "t" else "bootstrap interval"
    seeds = _seed_phrase(suite_sr)
    lines = [f"## Success rate with {'95% t-intervals' if interval == 't' else 'percentile bootstrap intervals'}", ""]
    if interval == "t":
        explanation = (
            f"Student-t interval of the mean over the seeds (sample std, ddof = 1), here over {seeds} per learned row. "
            "It says how much the choice of seeds moves the mean, not the spread of a single run."
        )
    else:
        explanation = "Percentile bootstrap of the mean over seeds (10,000 resamples), " + _BOOTSTRAP_NOTE
    lines += [
        explanation + " The planners are deterministic and were evaluated once (a suite's noise is fixed by its "
        "seed), so they have no interval: `(1 run)`. Sonar drop: SR with clean observations minus SR with the "
        "sonar blanked (every beam reads no reflection), held-out suite; near 0, the agent hardly uses its sonar.",
        "",
    ]
    header = f"| Row | SR per seed (suite) | SR suite, mean [{name}] |"
    rule = "|---|---|---|"
    if has_heldout:
        header += f" SR held-out [{name}] | worst-condition SR held-out [{name}] | sonar drop held-out [{name}] |"
        rule += "---|---|---|"
    if best_sr:
        header += f" SR held-out, best checkpoints [{name}] |"
        rule += "---|"
    if paper_rows is not None:
        header += " SR paper |"
        rule += "---|"
    lines += [header, rule]
    for label, entry in suite_sr.items():
        cells = [label, " ".join(f"{value:.2f}" for value in entry["values"]), _interval_text(entry)]
        if has_heldout:
            cells += [_interval_text(heldout_sr.get(label)), _interval_text(worst_sr.get(label))]
            cells.append(_interval_text(sonar_drop.get(label)))
        if best_sr:
            cells.append(_interval_text(best_sr.get(label)))
        if paper_rows is not None:
            value = (paper_rows.get(label) or {}).get("SR")
            cells.append("n/a" if value is None else f"{value:.2f}")
        lines.append("| " + " | ".join(cells) + " |")
    return [*lines, ""]


def _condition_section(records, best_records, setting, has_heldout, table=1) -> list[str]:
    """SR per noise condition and the worst-condition SR on the held-out grid, final models and best checkpoints."""
    if not has_heldout:
        return []

    columns = [condition_sr_column(condition) for condition in setting.conditions] + ["SR_worst"]
    sources = [("final models", records, "heldout")] + ([("best checkpoints", best_records, "best")] if best_records else [])
    lines = [
        "## Success rate by noise condition (held-out suite)",
        "",
        _GRID_NOTE,
        "",
        "| Row | models | " + " | ".join(list(setting.conditions) + ["worst condition"]) + " |",
        "|---|---|" + "---|" * len(columns),
    ]
    for what, source_records, source in sources:
        per_column = {column: values_by_seed(source_records, source, column, table) for column in columns}
        for label in values_by_seed(source_records, source, "SR", table):
            cells = [_mean_std_text(list(per_column[column].get(label, {}).values())) for column in columns]
            lines.append(f"| {label} | {what} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def _sonar_section(records, best_records, table=1) -> list[str]:
    """SR with clean observations, with the sonar blanked, and the drop, per row (final models, best checkpoints)."""
    sources = [("final models", records, "heldout_sonar")]
    if best_records:
        sources.append(("best checkpoints", best_records, "best_sonar"))
    if not any(values_by_seed(source_records, source, "SR_clean", table) for _, source_records, source in sources):
        return []
    lines = [
        "## Sonar reliance (held-out suite)",
        "",
        "Every held-out scenario twice: with clean observations (no noise) and with the sonar blanked (every beam "
        'reads "no reflection" (0, 0); velocity and goal clean). A drop near 0 means the agent navigates without '
        "its sonar, and then a robustness result on sonar noise says little. Mean ± sample std over seeds.",
        "",
        "| Row | models | SR clean | SR sonar blanked | drop (clean − blanked) |",
        "|---|---|---|---|---|",
    ]
    for what, source_records, source in sources:
        clean = values_by_seed(source_records, source, "SR_clean", table)
        blanked = values_by_seed(source_records, source, "SR_blanked", table)
        drop = values_by_seed(source_records, source, "SR_drop", table)
        for label in clean:
            cells = [_mean_std_text(list(values.get(label, {}).values())) for values in (clean, blanked, drop)]
            lines.append(f"| {label} | {what} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def _sonar_noise_section(records, table=1) -> list[str]:
    """The sonar reliance under the same noise of the final models, per row: the drop from each noise condition of
    the held-out grid to the same condition with the sonar blanked, the worst (smallest) of those drops, the drop
    over the whole grid, and the clean-vs-blanked drop as the named secondary (``result.json``'s
    ``heldout_sonar_noise``; empty when no run has it)."""
    source = "heldout_sonar_noise"
    conditions: list[str] = []
    for record in records.values():
        for entry in (record.get(source) or {}).values():
            conditions += [condition for condition in entry.get("SR_drop_by_condition", {}) if condition not in conditions]
    worst = values_by_seed(records, source, "SR_drop_worst", table)
    if not worst:
        return []
    metrics = [f"SR_drop[{condition}]" for condition in conditions] + ["SR_drop_worst", "SR_drop", "SR_drop_clean_vs_blanked"]
    header = [f"drop under {condition}" for condition in conditions]
    header += ["worst drop (primary)", "drop over the grid", "clean − blanked (secondary)"]
    lines = [
        "## Sonar reliance under the same noise (held-out suite)",
        "",
        "The held-out grid once more, every episode under its own noise condition with the sonar blanked on top "
        "(same scenarios, same noise on velocity and goal). Per condition the drop is SR under it minus SR under it "
        "with the sonar blanked; the worst drop is the smallest of those, how much the sonar matters at least under "
        "every condition. The clean-vs-blanked drop of the section above stays beside it as the secondary: clean "
        "observations are off the training distribution of an agent trained under noise. Final models, greedy and "
        "adaptive rows; mean ± sample std over seeds.",
        "",
        "| Row | runs | " + " | ".join(header) + " |",
        "|---|---|" + "---|" * len(header),
    ]
    values = [values_by_seed(records, source, metric, table) for metric in metrics]
    for label, seeds in worst.items():
        cells = [_mean_std_text(list(by_label.get(label, {}).values())) for by_label in values]
        lines.append(f"| {label} | {len(seeds)} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def _comparison_section(records, best_records, has_heldout, comparisons, table=1) -> list[str]:
    """Generated sentences of the paired comparisons over seeds."""
    cases = [("SR, final models on the evaluation suite", records, "final", "SR")]
    if has_heldout:
        cases += [
            ("SR, final models on the held-out suite", records, "heldout", "SR"),
            ("worst-condition SR, final models on the held-out suite", records, "heldout", "SR_worst"),
        ]
    if best_records:
        cases.append(("SR, best checkpoints on the held-out suite", best_records, "best", "SR"))
    paragraphs = []
    smallest_n = None
    for title, source_records, source, metric in cases:
        available = values_by_seed(source_records, source, metric, table)
        sentences = []
        for first, second in comparisons:
            if first in available and second in available and set(available[first]) & set(available[second]):
                comparison = paired_comparison(source_records, first, second, source, metric, table=table)
                smallest_n = comparison["n"] if smallest_n is None else min(smallest_n, comparison["n"])
                sentences.append(f"- {format_paired_difference(first, second, comparison)}")
        if sentences:
            paragraphs += [f"{title}:", "", *sentences, ""]
    if not paragraphs:
        return []
    if smallest_n == 1:
        floor = " With one pair there is no interval and no p-value below 1."
    else:
        floor = f" With {smallest_n} pairs the smallest possible p is 2/2^{smallest_n} = {2 / 2**smallest_n:.3f}."
    return [
        "## Paired comparisons over seeds",
        "",
        "Difference of the means (first row minus second), with the 95% Student-t interval of the per-seed "
        "differences (seed k of one row paired with seed k of the other) and the two-sided p-value of the exact "
        "sign-flip permutation test over those differences." + floor + " Whether two intervals overlap is not a test; "
        "these differences are.",
        "",
        *paragraphs,
    ]


def _count_by_method(records: dict[str, Any]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for method in METHODS:
        found = sum(1 for record in records.values() if record.get("method") == method)
        if found:
            counts[method] = found
    return counts


def main(argv: list[str] | None = None) -> int:
    """``python -m sb3_driqn.experiments.report reevaluate RUNS``: :func:`reevaluate_heldout` of a sweep directory;
    ``... sonar-under-noise RUNS``: :func:`reevaluate_sonar_under_noise` (both evaluation only and resumable, with one
    torch thread by default)."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m sb3_driqn.experiments.report", description=main.__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    reevaluate = commands.add_parser("reevaluate", help="re-evaluate every run on its held-out suite (current protocol)")
    reevaluate.add_argument("runs", type=Path, help="the sweep directory (<reproduce output>/runs)")
    reevaluate.add_argument("--n-envs", type=int, default=None, help="environments side by side (default: one per episode)")
    reevaluate.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    under_noise = commands.add_parser(
        "sonar-under-noise",
        help="the sonar reliance under the same noise of every run with a held-out grid (evaluation only, resumable)",
    )
    under_noise.add_argument("runs", type=Path, help="the sweep directory (<reproduce output>/runs)")
    under_noise.add_argument("--n-envs", type=int, default=None, help="environments side by side (default: one per episode)")
    under_noise.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    args = parser.parse_args(argv)
    if not args.runs.is_dir():
        parser.error(f"{args.runs} is not a directory")
    import torch

    torch.set_num_threads(args.threads)
    for algo in TRAINABLE_ALGOS:  # every algorithm imported once, at the start
        algorithm_class(algo)
    command = reevaluate_heldout if args.command == "reevaluate" else reevaluate_sonar_under_noise
    written = command(args.runs, args.n_envs, log=lambda line: print(line, flush=True))
    print(f"{len(written)} files written", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

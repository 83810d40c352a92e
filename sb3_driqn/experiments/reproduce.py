"""From a sweep to the paper's tables and figures: :func:`reproduce` runs (or resumes) the sweep of a table,
:func:`collect_table` turns the finished runs into the rows of a paper table, :func:`render_tables` writes them
(markdown and LaTeX), :func:`write_figures` the learning curves and trajectories.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.pyplot as plt
from tqdm.auto import tqdm

from sb3_driqn.common.io import atomic_write_text
from sb3_driqn.experiments import plots
from sb3_driqn.experiments.presets import METHODS, NoiseSetting, ProtocolPreset, TableSpec, build_units, get_table
from sb3_driqn.experiments.rundir import FINAL_EVALUATION_FILE, finished_runs
from sb3_driqn.experiments.scheduling import start_order
from sb3_driqn.experiments.sweep import SweepSummary, load_results, run_sweep
from sb3_driqn.experiments.tables import (
    results_table,
    rows_from_summaries,
    shows_improvement,
    split_row_name,
    table_legend,
)
from sb3_driqn.experiments.training import execute_run
from sb3_driqn.navigation.metrics import WORST_SR, condition_sr_column
from sb3_driqn.navigation.suites import evaluation_suite

__all__ = [
    "METHOD_ORDER",
    "TABLE_SOURCES",
    "ReproductionResult",
    "collect_table",
    "render_tables",
    "reproduce",
    "row_summaries",
    "setting_columns",
    "table_columns",
    "write_figures",
]

METHOD_ORDER = tuple(METHODS)
#: Where table cells come from: the final evaluation on the suite, or the one on the held-out suite.
TABLE_SOURCES = ("final", "heldout")


def row_summaries(
    spec: TableSpec, results: Mapping[str, Mapping[str, Any]], source: str, setting: NoiseSetting | None = None
) -> dict[str, list[dict[str, Any]]]:
    """``{row label: [summary per run]}`` of the table's rows that have runs, in the order of ``results``.

    :param spec: the table
    :param results: the run records (``run_id -> result.json`` contents)
    :param source: which evaluation of a record (``"final"``, ``"heldout"``, or another key holding summaries)
    :param setting: only the runs of this noise setting (``None``: every run)
    """
    rows: dict[str, list[dict[str, Any]]] = {}
    for method, strategy in spec.rows:
        found = [
            record[source][strategy or "none"]
            for record in results.values()
            if record.get("method") == method
            and (setting is None or NoiseSetting.from_json(record["setting"]) == setting)
            and (strategy or "none") in (record.get(source) or {})
        ]
        if found:
            rows[spec.row_label(method, strategy)] = found
    return rows


def setting_columns(settings: Sequence[NoiseSetting]) -> list[str | None]:
    """The sub-column of each setting in a table: none for a table of one setting; the level (``"0.6"``, Table 1's
    form) when every setting has one level and no two share it; else each setting's directory name (the settings of
    the DRO setting pilot differ in their conditions and have a level per condition)."""
    if len(settings) == 1:
        return [None]
    levels = [setting.level for setting in settings]
    if all(not isinstance(level, tuple) for level in levels) and len({f"{level:g}" for level in levels}) == len(levels):
        return [f"{level:g}" for level in levels]
    return [setting.name for setting in settings]


def collect_table(
    spec: TableSpec,
    results: Mapping[str, Mapping[str, Any]],
    source: str = "final",
    columns: Sequence[str] | None = None,
) -> tuple[dict, list[str] | None, dict]:
    """The rows of table ``spec`` from finished run records (``run_id -> result.json`` contents).

    :param spec: the table
    :param results: the run records
    :param source: ``"final"`` (the final evaluation on the suite) or ``"heldout"`` (on the held-out suite)
    :param columns: the columns (default: :func:`table_columns`: the table's, and on the held-out suite the SR per
        condition and the worst-condition SR)
    :return: ``(rows, levels, counts)``: rows and levels for :func:`sb3_driqn.experiments.tables.results_table`
        (mean and std over seeds), and the number of seeds behind each (row, level) cell
    """
    if source not in TABLE_SOURCES:
        raise ValueError(f"source={source!r} is not a table source; choose one of {list(TABLE_SOURCES)}")
    with_levels = len(spec.settings) > 1
    keys = setting_columns(spec.settings)
    summaries: dict[str, dict[str | None, list]] = {}
    counts: dict[str, dict[str | None, int]] = {}
    for label in (spec.row_label(method, strategy) for method, strategy in spec.rows):
        summaries[label] = {}
        counts[label] = {}
    for setting, level_key in zip(spec.settings, keys):
        found_by_row = row_summaries(spec, results, source, setting)
        for label in summaries:
            found = found_by_row.get(label, [])
            summaries[label][level_key] = found
            counts[label][level_key] = len(found)
    rows_with_data = {label: per_level for label, per_level in summaries.items() if any(per_level.values())}
    if not rows_with_data:
        what = "finished runs" if source == "final" else "finished runs with a held-out evaluation"
        table, command = (
            (f"table {spec.number}", f"--table {spec.number}") if spec.key is None else (spec.key, f"--study {spec.key}")
        )
        raise ValueError(f"no {what} for {table}; run `sb3-driqn reproduce {command}` first")
    # Levels without any run are left out; a row missing some of the other levels keeps undefined cells there.
    present = [level for level in summaries[next(iter(rows_with_data))] if any(p[level] for p in rows_with_data.values())]
    rows, _ = rows_from_summaries(
        {label: {level: found for level, found in per_level.items() if found} for label, per_level in rows_with_data.items()},
        table_columns(spec, source) if columns is None else columns,
    )
    if with_levels:
        for label, cells in rows.items():
            rows[label] = {column: {level: values.get(level) for level in present} for column, values in cells.items()}
    levels = present if with_levels else None
    counts = {label: {level: counts[label][level] for level in present} for label in rows_with_data}
    return rows, levels, counts


#: Tables that exist only to compare with one method: no such run, no table (Table 3 compares DRIQN with DRIQN-W).
_TABLE_SUBJECTS = {3: "DRIQN-W"}


def table_columns(spec: TableSpec, source: str = "final") -> tuple[str, ...]:
    """The columns of a table: the paper's (``spec.columns``); on the held-out suite, whose grid puts every scenario
    under every condition, the SR under each condition and the worst-condition SR follow the SR column."""
    if source != "heldout" or "SR" not in spec.columns:
        return tuple(spec.columns)
    conditions = list(dict.fromkeys(condition for setting in spec.settings for condition in setting.conditions))
    extra = [condition_sr_column(condition) for condition in conditions] + [WORST_SR]
    position = list(spec.columns).index("SR") + 1
    return (*spec.columns[:position], *extra, *spec.columns[position:])


def render_tables(
    numbers: Sequence[int],
    results_dir: str | os.PathLike,
    output_dir: str | os.PathLike | None = None,
    source: str = "final",
    setting: NoiseSetting | None = None,
    frame_stack: int = 1,
) -> dict[int, dict[str, str]]:
    """Render each table from the finished runs of a results directory, and write them to ``output_dir``.

    A table whose subject method has no run is left out (Table 3 without DRIQN-W runs). On the held-out suite the
    tables also have the SR per noise condition and the worst-condition SR (:func:`table_columns`).

    :param numbers: the tables (1, 2, 3)
    :param results_dir: the sweep directory (``<reproduce output>/runs``)
    :param output_dir: where ``table<N>.md`` and ``table<N>.tex`` go (``table<N>_heldout.*`` for the held-out
        source; ``None``: nothing written)
    :param source: ``"final"`` (the suite of the periodic evaluations) or ``"heldout"`` (the held-out suite)
    :param setting: the columns of this noise setting alone (one level of Table 1), from its runs; default: every
        setting of each table
    :param frame_stack: the tables of the learned methods on this many observations (``TableSpec.with_frame_stack``:
        their rows, and files ``table<N>-k<frames>.*``)
    :return: ``{table number: {"markdown": text, "latex": text, "text": plain text for a terminal}}`` for the
        tables that have finished runs
    :raises ValueError: when no requested table has any finished run
    """
    results = load_results(results_dir)
    texts: dict[int, dict[str, str]] = {}
    problems = []
    for number in numbers:
        spec = get_table(number).with_frame_stack(frame_stack)
        if setting is not None:
            spec = replace(spec, settings=(setting,))
        columns = table_columns(spec, source)
        try:
            rows, levels, counts = collect_table(spec, results, source, columns)
        except ValueError as error:
            problems.append(str(error))
            continue
        subject = _TABLE_SUBJECTS.get(spec.number)
        if subject is not None and not any(split_row_name(label)[0] == subject for label in rows):
            problems.append(f"no finished {subject} runs for table {spec.number} (it compares with {subject})")
            continue
        # the paper has the Improvement row in Table 1 only
        options = {"columns": columns, "levels": levels, "improvement": spec.number == 1}
        seeds = sorted({n for per_level in counts.values() for n in per_level.values() if n})
        suite = (
            ""
            if source == "final"
            else ", held-out suite (every scenario under every noise condition; worst-condition SR: the lowest of a run's "
            "per-condition SRs, averaged over seeds)"
        )
        caption = (
            f"{spec.caption_name}: {spec.title}{suite} (mean ± sample std over seeds, ddof = 1; runs per cell: "
            f"{', '.join(map(str, seeds))})"
        )
        with_improvement = shows_improvement(rows, options["improvement"])
        legend = table_legend(columns, improvement=with_improvement)
        markdown = f"{caption}\n\n" + results_table(rows, fmt="markdown", **options) + "\n" + legend
        latex_caption = caption.replace("±", r"$\pm$")
        latex = results_table(rows, fmt="latex", caption=latex_caption, label=f"tab:{spec.stem}", **options)
        text = (
            f"{caption}\n\n"
            + results_table(rows, fmt="text", **options)
            + "\n"
            + table_legend(columns, improvement=with_improvement, text=True)
        )
        texts[number] = {"markdown": markdown, "latex": latex, "text": text}
        if output_dir is not None:
            stem = spec.stem if source == "final" else f"{spec.stem}_heldout"
            atomic_write_text(Path(output_dir) / f"{stem}.md", markdown)
            atomic_write_text(Path(output_dir) / f"{stem}.tex", latex)
    if not texts:
        raise ValueError("; ".join(problems))
    return texts


@dataclass
class ReproductionResult:
    """What :func:`reproduce` produced.

    :param sweep: the sweep summary (finished, skipped, failed runs)
    :param tables: per table number, its ``markdown`` and ``latex`` text (tables without finished runs are missing)
    :param heldout_tables: the same from the held-out evaluations (empty without a held-out suite)
    :param figures: paths of the figures written
    :param output_dir: the output directory
    """

    sweep: SweepSummary
    tables: dict[int, dict[str, str]] = field(default_factory=dict)
    heldout_tables: dict[int, dict[str, str]] = field(default_factory=dict)
    figures: list[Path] = field(default_factory=list)
    output_dir: Path = Path(".")


def reproduce(
    tables: Sequence[int | str],
    preset: ProtocolPreset,
    output_dir: str | os.PathLike,
    *,
    methods: Sequence[str] | None = None,
    levels: Sequence[float] | None = None,
    backend: str = "local",
    workers: int = 1,
    ray_address: str | None = None,
    num_cpus_per_run: float = 1.0,
    progress: bool = True,
    figures: bool = True,
    order: str | None = None,
    frame_stack: int = 1,
    n_envs: int = 1,
) -> ReproductionResult:
    """Run (or resume) the sweep of ``tables`` (paper table numbers, or study names of
    :data:`~sb3_driqn.experiments.presets.STUDIES`) under ``preset``, then write the tables and the figures.

    Layout of ``output_dir``: ``runs/<method>/<setting>/seed_<k>/`` (one directory per run, see
    :mod:`sb3_driqn.experiments.sweep`), ``runs/sweep.json``, ``tables/table<N>.{md,tex}``,
    ``figures/*.png``; with a held-out suite (``preset.n_heldout_scenarios > 0``) also
    ``tables/table<N>_heldout.{md,tex}``. Re-running the same call skips the finished runs. ``frame_stack``: the
    learned methods on that many observations (their registered variants, e.g. ``IQN-k4``; tables
    ``table<N>-k<frames>``). ``n_envs``: training environments stepped side by side in each learned run (the same
    learning per environment step; :func:`~sb3_driqn.experiments.presets.build_units`).

    ``order`` is the order the units start in (:data:`~sb3_driqn.experiments.scheduling.ORDERS`); by default
    longest first when runs go in parallel (``workers > 1`` or Ray), which shortens the sweep, and seed-major when
    they go one by one, so that a sweep cut short leaves complete seeds.
    """
    output_dir = Path(output_dir)
    units = start_order(
        build_units(tables, preset, methods=methods, levels=levels, frame_stack=frame_stack, n_envs=n_envs),
        output_dir,
        order,
        parallel=backend == "ray" or workers > 1,
    )
    summary = run_sweep(
        units,
        execute_run,
        output_dir / "runs",
        backend=backend,
        workers=workers,
        ray_address=ray_address,
        num_cpus_per_run=num_cpus_per_run,
        progress=progress,
        description=f"reproduce ({preset.name})",
    )
    result = ReproductionResult(summary, output_dir=output_dir)
    try:
        result.tables = render_tables(tables, output_dir / "runs", output_dir / "tables", frame_stack=frame_stack)
    except ValueError:
        result.tables = {}
    if preset.n_heldout_scenarios > 0:
        try:
            result.heldout_tables = render_tables(
                tables, output_dir / "runs", output_dir / "tables", source="heldout", frame_stack=frame_stack
            )
        except ValueError:
            result.heldout_tables = {}
    if figures:
        result.figures = write_figures(output_dir / "runs", output_dir / "figures")
    return result


def write_figures(
    results_dir: str | os.PathLike,
    figures_dir: str | os.PathLike,
    *,
    scenario_index: int = 0,
    progress: bool = False,
    setting: NoiseSetting | None = None,
    methods: Collection[str] | None = None,
) -> list[Path]:
    """Per noise setting: the learning-curve figure (SR, CR, FCR; mean and std over seeds of the EMA-smoothed
    curves) of the trained methods, and the trajectories of every method and strategy on one scenario of the
    suite (seed 0 runs, final evaluation, with the scenario's noise). PNG and PDF, written atomically.

    :param results_dir: the sweep directory (``<reproduce output>/runs``)
    :param figures_dir: where the figures go
    :param scenario_index: which scenario of the suite the trajectory figure shows
    :param progress: show a progress bar over the figures
    :param setting: the figures of this noise setting alone (default: of every setting with runs)
    :param methods: the runs of these methods alone (default: of every method with runs), e.g. one table's
        methods when the directory also holds another table's
    :return: the paths written
    """
    matplotlib.use("Agg")  # figures are written to files, never shown
    results_dir, figures_dir = Path(results_dir), Path(figures_dir)
    by_setting: dict[NoiseSetting, list[tuple[Path, dict[str, Any], dict[str, Any]]]] = {}
    for run in finished_runs(results_dir, setting, methods):
        by_setting.setdefault(NoiseSetting.from_json(run[2]["setting"]), []).append(run)
    written: list[Path] = []
    for setting, runs in tqdm(
        sorted(by_setting.items(), key=lambda item: item[0].name), desc="figures", disable=not progress, file=sys.stderr
    ):
        curves: dict[str, list[Path]] = {}
        for run_dir, _, result in runs:
            if (run_dir / "evaluations.npz").is_file():
                curves.setdefault(result["method"], []).append(run_dir / "evaluations.npz")
        if curves:
            curves = {method: sorted(curves[method]) for method in METHOD_ORDER if method in curves}  # the tables' order
            figure = plots.plot_learning_curves(curves, title=f"Learning curves, {setting.label}")
            written += plots.save_figure(figure, figures_dir / f"learning_curves_{setting.name}")
            plt.close(figure)

        trajectories: dict[str, Any] = {}
        suite = None
        for run_dir, config, result in sorted(runs, key=lambda run: list(METHOD_ORDER).index(run[2]["method"])):
            if int(result.get("seed", 0)) != 0 or not (run_dir / FINAL_EVALUATION_FILE).is_file():
                continue
            if suite is None:
                suite = evaluation_suite(int(config["n_eval_scenarios"]), seed=int(config["eval_suite_seed"]))
            final = json.loads((run_dir / FINAL_EVALUATION_FILE).read_text())
            for strategy, evaluation in final.items():
                episode = evaluation["episodes"][scenario_index]
                label = result["method"] if strategy == "greedy" and len(final) == 1 else f"{result['method']}-{strategy}"
                trajectories[label] = episode["trajectory"]
                trajectories.setdefault("_outcomes", {})[label] = episode["outcome"]
        outcomes = trajectories.pop("_outcomes", {})
        if trajectories and suite is not None:
            figure = plots.plot_trajectories(
                suite[scenario_index],
                trajectories,
                outcomes=outcomes,
                title=f"Scenario {scenario_index} of the suite, {setting.label}",
            )
            written += plots.save_figure(figure, figures_dir / f"trajectories_{setting.name}")
            plt.close(figure)
    return written

"""Paper-style results tables (markdown, LaTeX, and plain text for terminals): mean +- std, best in bold, runner-up
underlined, Improvement row.

A table is a mapping ``row name -> column -> cell``. Row names follow the paper: ``"APF"``, ``"BA"``,
``"DQN-greedy"``, ``"IQN-adaptive"``, ``"DRIQN-greedy"``...; a ``-greedy``/``-adaptive`` suffix becomes the
Strategy column. A column holds one cell per noise level (a sequence aligned with ``levels``, or a mapping
``level -> cell``) or, without levels, one cell. A cell is a number, ``None``/NaN (undefined: printed
``"n/a"``), a ``(mean, std)`` pair or a mapping with ``"mean"`` and optionally ``"std"`` (as made by
:func:`rows_from_summaries` from per-seed summaries).

Marks and the Improvement row follow METHOD section 6: per column, **bold** is the best row (all ties);
underlined is the runner-up, the best row that is not DRIQN (when that row is itself the best, the next
distinct value is underlined instead). Improvement compares the best DRIQN row (either strategy) with the
runner-up: ``100 * (driqn - runner_up) / |runner_up|`` for SR and FCR, ``100 * (runner_up - driqn) /
|runner_up|`` for CR, TR, AT, AE, so positive always means DRIQN is better; positive values are bold.

Besides the paper's metrics a column may be the worst-condition SR ``"SR_worst"`` or the SR under one noise
condition ``"SR[<condition>]"`` (both higher-is-better). The plain-text format (``fmt="text"``, for terminals) has
no markup: the best row is marked ``*`` and the runner-up ``+``; :func:`table_legend` explains the marks, the
Improvement row, the units of AT and AE and ``n/a``.
"""

from __future__ import annotations

import json
import os
import textwrap
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from sb3_driqn.common.io import atomic_write_text
from sb3_driqn.navigation.metrics import METRIC_NAMES, WORST_SR, aggregate_summaries, higher_is_better, is_missing

__all__ = [
    "COLUMN_TITLES",
    "TABLE_FORMATS",
    "best_and_runner_up",
    "cell_mean",
    "column_title",
    "improvement_row",
    "load_paper_table",
    "paper_table1_column",
    "results_table",
    "rows_from_summaries",
    "save_results_table",
    "shows_improvement",
    "split_row_name",
    "table_legend",
]

#: Column titles of the paper's tables, with the direction arrow.
COLUMN_TITLES = {
    "SR": "Success Rate ↑",
    "CR": "Collision Rate ↓",
    "TR": "Timeout Rate ↓",
    "FCR": "Final Reward ↑",
    "AT": "Avg Time ↓",
    "AE": "Avg Energy ↓",
    WORST_SR: "Worst-condition SR ↑",
}
_SHORT_TITLES = {
    "SR": "SR ↑",
    "CR": "CR ↓",
    "TR": "TR ↓",
    "FCR": "FCR ↑",
    "AT": "AT (s) ↓",
    "AE": "AE ↓",
    WORST_SR: "SR worst ↑",
}
#: Output formats of :func:`results_table`: markdown and LaTeX for files, plain text for terminals.
TABLE_FORMATS = ("markdown", "latex", "text")
_LATEX_ARROWS = {"↑": r"$\uparrow$", "↓": r"$\downarrow$"}
_STRATEGY_SUFFIXES = ("greedy", "adaptive")


def column_title(column: str, short: bool = False) -> str:
    """The title of a column with its direction arrow: ``"Success Rate ↑"``, ``"SR gaussian ↑"`` for
    ``"SR[gaussian]"``; ``short``: the abbreviation (``"SR ↑"``, ``"AT (s) ↓"``), for terminals."""
    higher_is_better(column)  # an unknown column is a ValueError
    if short and column in _SHORT_TITLES:
        return _SHORT_TITLES[column]
    if column in COLUMN_TITLES:
        return COLUMN_TITLES[column]
    return f"SR {column[3:-1]} ↑"


def table_legend(columns: Sequence[str] = METRIC_NAMES, improvement: bool = True, text: bool = False) -> str:
    """What the marks, the Improvement row, the units and ``n/a`` of a table mean (a few lines of text).

    :param columns: the table's columns (only what they need is explained)
    :param improvement: the table has the Improvement row
    :param text: for the plain-text format (marks ``*`` and ``+`` instead of bold and underline; lines wrapped for
        a terminal); otherwise a markdown list
    """
    best, runner_up = ("*", "+") if text else ("bold", "underlined")
    lines = []
    if text:
        lines.append(
            "SR, CR, TR: success, collision and timeout rates; FCR: mean discounted return (final cumulative reward); "
            "AT, AE: average time and energy; ↑/↓: higher/lower is better; mean ± std over seeds."
        )
    lines.append(
        f"{best}: the best row of each column; {runner_up}: the runner-up, the best row that is not DRIQN "
        "(or the second best value when a non-DRIQN row is the best)."
    )
    if improvement:
        lines.append(
            "Improvement (%): per column, the best DRIQN row (either strategy) against the runner-up: "
            "100 x (DRIQN - runner-up) / |runner-up| for the success rates and the final reward, "
            "100 x (runner-up - DRIQN) / |runner-up| for CR, TR, AT and AE, so a positive value means DRIQN is better."
        )
    if "AT" in columns or "AE" in columns:
        lines.append(
            "AT: mean time of the successful episodes, in seconds (one action lasts 1 s). AE: mean energy of the "
            "successful episodes, sum over the actions of |a|/max|a| + |w|/max|w| (linear and angular acceleration, "
            "dimensionless)."
        )
    if WORST_SR in columns:
        lines.append("Worst-condition SR (SR worst): the lowest of the per-condition success rates of a run.")
    undefined = ["a std of a single run"]
    if "AT" in columns or "AE" in columns:
        undefined.insert(0, "AT and AE without a successful episode")
    if improvement:
        undefined.append("an Improvement against a runner-up of 0")
    lines.append(f"n/a: undefined ({'; '.join(undefined)}).")
    if not text:  # markdown: one bullet per entry
        return "\n".join(f"- {line}" for line in lines) + "\n"
    return "\n".join(textwrap.fill(line, width=118, subsequent_indent="  ") for line in lines) + "\n"


def split_row_name(row_name: str) -> tuple[str, str]:
    """``"IQN-greedy" -> ("IQN", "Greedy")``; ``"IQN-cvar0.3" -> ("IQN", "CVaR 0.3")`` (a fixed CVaR level, ``evaluate
    --cvar``); ``"APF" -> ("APF", "")`` (a row without a strategy)."""
    method, _, suffix = row_name.rpartition("-")
    if method and suffix.lower() in _STRATEGY_SUFFIXES:
        return method, suffix.capitalize()
    if method and suffix.startswith("cvar") and suffix[4:].replace(".", "", 1).isdigit():
        return method, f"CVaR {suffix[4:]}"
    return row_name, ""


def _default_is_driqn(row_name: str) -> bool:
    return split_row_name(row_name)[0].upper().startswith("DRIQN")


def cell_mean(cell: Any) -> float | None:
    """The mean of a cell (number, ``(mean, std)``, ``{"mean": ...}``); ``None`` when undefined."""
    if isinstance(cell, Mapping):
        cell = cell.get("mean")
    elif isinstance(cell, tuple | list):
        if len(cell) != 2:
            raise ValueError(f"a cell given as a sequence must be (mean, std), got {cell!r}")
        cell = cell[0]
    if is_missing(cell):
        return None
    return float(cell)


def _cell_std(cell: Any) -> float | None:
    if isinstance(cell, Mapping):
        std = cell.get("std")
    elif isinstance(cell, tuple | list):
        std = cell[1]
    else:
        return None
    return None if is_missing(std) else float(std)


def _column_cells(
    rows: Mapping[str, Mapping[str, Any]], column: str, levels: Sequence[str] | None
) -> list[tuple[str | None, dict[str, Any]]]:
    """``[(level, {row: cell})]`` for one column (one entry with level ``None`` when there are no levels)."""
    if levels is None:
        return [(None, {row: values.get(column) for row, values in rows.items()})]
    result = []
    for position, level in enumerate(levels):
        cells = {}
        for row, values in rows.items():
            per_level = values.get(column)
            if per_level is None:
                cells[row] = None
            elif isinstance(per_level, Mapping) and "mean" not in per_level:
                cells[row] = per_level.get(str(level), per_level.get(level))
            elif isinstance(per_level, Sequence) and not isinstance(per_level, str):
                if len(per_level) != len(levels):
                    raise ValueError(
                        f"row {row!r} column {column!r} has {len(per_level)} values for {len(levels)} levels {list(levels)}"
                    )
                cells[row] = per_level[position]
            else:
                raise ValueError(
                    f"row {row!r} column {column!r} must hold one value per level {list(levels)}, got {per_level!r}"
                )
        result.append((level, cells))
    return result


def best_and_runner_up(
    cells: Mapping[str, Any], column: str, is_driqn: Callable[[str], bool] = _default_is_driqn
) -> tuple[set[str], set[str], float | None, float | None]:
    """Rows to mark in one column: ``(bold rows, underlined rows, best DRIQN mean, runner-up mean)``.

    :param cells: ``{row name: cell}`` of one column (and level)
    :param column: the metric, for its direction
    :param is_driqn: which rows are DRIQN rows
    """
    sign = 1.0 if higher_is_better(column) else -1.0
    means = {row: cell_mean(cell) for row, cell in cells.items()}
    defined = {row: sign * mean for row, mean in means.items() if mean is not None}
    if not defined:
        return set(), set(), None, None
    best_score = max(defined.values())
    bold = {row for row, score in defined.items() if score == best_score}
    driqn_scores = [score for row, score in defined.items() if is_driqn(row)]
    other_scores = [score for row, score in defined.items() if not is_driqn(row)]
    best_driqn = sign * max(driqn_scores) if driqn_scores else None
    runner_up = sign * max(other_scores) if other_scores else None
    if other_scores and max(other_scores) != best_score:
        underline_score = max(other_scores)
    else:
        lower = [score for score in defined.values() if score < best_score]
        underline_score = max(lower) if lower else None
    underline = {row for row, score in defined.items() if underline_score is not None and score == underline_score}
    return bold, underline, best_driqn, runner_up


def _improvement(column: str, driqn: float | None, runner_up: float | None) -> float | None:
    if driqn is None or runner_up is None or runner_up == 0.0:
        return None
    if higher_is_better(column):
        return 100.0 * (driqn - runner_up) / abs(runner_up)
    return 100.0 * (runner_up - driqn) / abs(runner_up)


def improvement_row(
    rows: Mapping[str, Mapping[str, Any]],
    columns: Sequence[str] = METRIC_NAMES,
    levels: Sequence[str] | None = None,
    is_driqn: Callable[[str], bool] = _default_is_driqn,
) -> dict[str, dict[str | None, float | None]]:
    """The Improvement row (percent) per column and level: ``{column: {level: value or None}}``.

    ``None`` where there is no DRIQN row, no other row, or the runner-up is 0 (the ratio is undefined).
    """
    result: dict[str, dict[str | None, float | None]] = {}
    for column in columns:
        result[column] = {}
        for level, cells in _column_cells(rows, column, levels):
            _, _, best_driqn, runner_up = best_and_runner_up(cells, column, is_driqn)
            result[column][level] = _improvement(column, best_driqn, runner_up)
    return result


def rows_from_summaries(
    runs: Mapping[str, Mapping[str | None, Sequence[Mapping[str, Any]] | Mapping[str, Any]]],
    columns: Sequence[str] = METRIC_NAMES,
) -> tuple[dict[str, dict[str, Any]], list[str] | None]:
    """Table rows (mean and std over runs) from per-run summaries of :func:`~sb3_driqn.navigation.metrics.summarize_episodes`.

    :param runs: ``{row name: {level: [summary per seed] or one summary}}``; use the level key ``None`` for a
        table without levels
    :param columns: the metrics to take
    :return: ``(rows, levels)`` for :func:`results_table` (``levels`` is ``None`` for a table without levels)
    """
    level_keys: list[str | None] = []
    for per_level in runs.values():
        for level in per_level:
            if level not in level_keys:
                level_keys.append(level)
    without_levels = level_keys == [None]
    if None in level_keys and not without_levels:
        raise ValueError("mix of level None and named levels; use None only for a table without levels")
    rows: dict[str, dict[str, Any]] = {}
    for row, per_level in runs.items():
        rows[row] = {column: ({} if not without_levels else None) for column in columns}
        for level, summaries in per_level.items():
            summaries = [summaries] if isinstance(summaries, Mapping) else list(summaries)
            aggregated = aggregate_summaries(summaries, columns)
            for column in columns:
                cell = {"mean": aggregated[column]["mean"], "std": aggregated[column]["std"] if len(summaries) > 1 else None}
                if without_levels:
                    rows[row][column] = cell
                else:
                    rows[row][column][str(level)] = cell
    return rows, (None if without_levels else [str(level) for level in level_keys])


def _paper_results(path: str | os.PathLike | None) -> dict[str, Any]:
    """The contents of a ``paper_results.json`` (``None``: the copy shipped in the package)."""
    if path is None:
        from importlib import resources

        return json.loads(resources.files("sb3_driqn").joinpath("data/paper_results.json").read_text())
    return json.loads(Path(path).read_text())


def load_paper_table(
    path: str | os.PathLike | None, table: str = "table1_overall_by_noise_level"
) -> tuple[dict, list[str] | None]:
    """Read one table of ``paper_results.json`` (``None``: the shipped copy) as ``(rows, levels)`` for
    :func:`results_table`."""
    data = _paper_results(path)
    if table not in data:
        tables = [key for key in data if key.startswith("table")]
        raise ValueError(f"table={table!r} not in {path}; available: {tables}")
    entry = data[table]
    return entry["rows"], entry.get("levels")


def paper_table1_column(level: float | str, path: str | os.PathLike | None = None) -> dict[str, dict[str, Any]] | None:
    """The paper's Table 1 values at one noise level, ``{row: {metric: value}}`` for :func:`results_table`
    (``show_std=False``); ``None`` when the paper has no such level.

    :param level: the noise level (``0.6`` or ``"0.6"``)
    :param path: a ``paper_results.json`` (default: the copy shipped in the package)
    """
    table = _paper_results(path)["table1_overall_by_noise_level"]
    key = f"{float(level):g}"
    if key not in table["levels"]:
        return None
    index = table["levels"].index(key)
    return {row: {column: values[index] for column, values in cells.items()} for row, cells in table["rows"].items()}


def _format_value(value: float | None, digits: int, missing: str) -> str:
    return missing if value is None else f"{value:.{digits}f}"


def _format_cell(cell: Any, digits: int, missing: str, show_std: bool, latex: bool) -> str:
    mean = cell_mean(cell)
    if mean is None:
        return missing
    text = f"{mean:.{digits}f}"
    std = _cell_std(cell)
    if show_std and std is not None:
        text += (r" $\pm$ " if latex else " ± ") + f"{std:.{digits}f}"
    return text


def _mark(text: str, bold: bool, underline: bool, fmt: str) -> str:
    """Bold and underline in ``fmt``: LaTeX, markdown, ``"text"`` (``*`` and ``+`` after the value) or ``"plain"``
    (no mark)."""
    if fmt == "plain":
        return text
    if fmt == "text":
        return text + ("*" if bold else "") + ("+" if underline else "")
    if fmt == "latex":
        if underline:
            text = rf"\underline{{{text}}}"
        if bold:
            text = rf"\textbf{{{text}}}"
        return text
    if underline:
        text = f"<u>{text}</u>"
    if bold:
        text = f"**{text}**"
    return text


def shows_improvement(
    rows: Mapping[str, Any], improvement: bool = True, is_driqn: Callable[[str], bool] = _default_is_driqn
) -> bool:
    """Whether :func:`results_table` draws the Improvement row: asked for, and there are DRIQN rows and other rows."""
    return bool(improvement) and any(is_driqn(row) for row in rows) and any(not is_driqn(row) for row in rows)


def results_table(
    rows: Mapping[str, Mapping[str, Any]],
    columns: Sequence[str] = METRIC_NAMES,
    levels: Sequence[str] | None = None,
    fmt: str = "markdown",
    digits: int = 2,
    show_std: bool = True,
    improvement: bool = True,
    is_driqn: Callable[[str], bool] = _default_is_driqn,
    missing: str = "n/a",
    caption: str | None = None,
    label: str | None = None,
) -> str:
    """Render a results table in the paper's layout (Method, Strategy, then each metric per noise level).

    :param rows: ``{row name: {column: cells}}`` (see the module docstring)
    :param columns: the metric columns, in order (the paper's metrics, ``"SR_worst"``, ``"SR[<condition>]"``)
    :param levels: the noise levels (sub-columns), or ``None`` for one value per metric
    :param fmt: ``"markdown"`` or ``"latex"`` (for files), ``"text"`` (plain aligned columns for a terminal: no
        markup, the best row marked ``*`` and the runner-up ``+``)
    :param digits: decimals
    :param show_std: print ``mean ± std`` where a std is given
    :param improvement: add the Improvement (%) row (needs DRIQN rows and other rows)
    :param is_driqn: which rows count as DRIQN (default: the method name starts with ``DRIQN``)
    :param missing: the text of an undefined value
    :param caption: LaTeX caption (LaTeX only)
    :param label: LaTeX label (LaTeX only)
    """
    if fmt not in TABLE_FORMATS:
        raise ValueError(f"fmt={fmt!r} is not a table format; allowed: {', '.join(map(repr, TABLE_FORMATS))}")
    if not rows:
        raise ValueError("rows is empty: a table needs at least one row")
    for column in columns:
        higher_is_better(column)  # an unknown column is a ValueError
    latex = fmt == "latex"
    levels = None if levels is None else [str(level) for level in levels]
    sub_columns = [None] if levels is None else levels

    texts: dict[str, list[str]] = {row: [] for row in rows}
    improvements: list[str] = []
    for column in columns:
        for _level, cells in _column_cells(rows, column, levels):
            bold, underline, best_driqn, runner_up = best_and_runner_up(cells, column, is_driqn)
            for row, cell in cells.items():
                text = _format_cell(cell, digits, missing, show_std, latex)
                texts[row].append(_mark(text, row in bold, row in underline, fmt) if text != missing else text)
            value = _improvement(column, best_driqn, runner_up)
            value_text = _format_value(value, digits, missing)
            improvements.append(_mark(value_text, value is not None and value > 0, False, fmt if fmt != "text" else "plain"))

    has_improvement = shows_improvement(rows, improvement, is_driqn)
    if latex:
        return _latex_table(rows, columns, sub_columns, texts, improvements if has_improvement else None, caption, label)
    if fmt == "text":
        return _text_table(rows, columns, sub_columns, texts, improvements if has_improvement else None)
    return _markdown_table(rows, columns, sub_columns, texts, improvements if has_improvement else None)


def _text_table(rows, columns, sub_columns, texts, improvements) -> str:
    """Plain columns for a terminal: the header, a rule, one line per row, the Improvement row under a rule."""
    header = ["Method", "Strategy"]
    for column in columns:
        for level in sub_columns:
            header.append(column_title(column, short=True) + ("" if level is None else f" ({level})"))
    body = []
    for row in rows:
        method, strategy = split_row_name(row)
        body.append([method, strategy or "-"] + texts[row])
    footer = [["Improvement (%)", ""] + improvements] if improvements is not None else []
    widths = [max(len(line[position]) for line in [header, *body, *footer]) for position in range(len(header))]

    def render(cells: list[str]) -> str:
        left = [cell.ljust(width) for cell, width in zip(cells[:2], widths[:2])]
        right = [cell.rjust(width) for cell, width in zip(cells[2:], widths[2:])]
        return "  ".join(left + right).rstrip()

    rule = "  ".join("-" * width for width in widths)
    lines = [render(header), rule, *(render(cells) for cells in body)]
    if footer:
        lines += [rule, render(footer[0])]
    return "\n".join(lines) + "\n"


def _markdown_table(rows, columns, sub_columns, texts, improvements) -> str:
    header = ["Method", "Strategy"]
    for column in columns:
        for level in sub_columns:
            header.append(column_title(column) + ("" if level is None else f" ({level})"))
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join([":---", ":---"] + ["---:"] * (len(header) - 2)) + "|"]
    for row in rows:
        method, strategy = split_row_name(row)
        lines.append("| " + " | ".join([method, strategy or "–"] + texts[row]) + " |")
    if improvements is not None:
        lines.append("| " + " | ".join(["**Improvement (%)**", ""] + improvements) + " |")
    return "\n".join(lines) + "\n"


def _latex_escape(text: str) -> str:
    for character in ("&", "%", "_", "#"):
        text = text.replace(character, "\\" + character)
    return text


def _latex_table(rows, columns, sub_columns, texts, improvements, caption, label) -> str:
    per_metric = len(sub_columns)
    spec = "ll|" + "|".join("c" * per_metric for _ in columns)
    lines = [r"\begin{table*}[t]", r"\centering", rf"\begin{{tabular}}{{{spec}}}", r"\toprule"]
    titles = []
    for position, column in enumerate(columns):
        title = _latex_escape(column_title(column))
        for arrow, replacement in _LATEX_ARROWS.items():
            title = title.replace(arrow, replacement)
        name, _, arrow = title.rpartition(" ")
        separator = "c|" if position < len(columns) - 1 else "c"
        titles.append(rf"\multicolumn{{{per_metric}}}{{{separator}}}{{\textbf{{{name}}} {arrow}}}")
    if sub_columns == [None]:
        lines.append(r"\textbf{Method} & \textbf{Strategy} & " + " & ".join(titles) + r" \\")
    else:
        lines.append(r"\multirow{2}{*}{\textbf{Method}} & \multirow{2}{*}{\textbf{Strategy}} & " + " & ".join(titles) + r" \\")
        lines.append(rf"\cmidrule(lr){{3-{2 + per_metric * len(columns)}}}")
        level_cells = [rf"\textbf{{{_latex_escape(level)}}}" for _ in columns for level in sub_columns]
        lines.append("& & " + " & ".join(level_cells) + r" \\")
    lines.append(r"\midrule")
    previous_method = None
    for row in rows:
        method, strategy = split_row_name(row)
        if previous_method is not None and method != previous_method:
            lines.append(r"\midrule")
        method_cell = _latex_escape(method) if method != previous_method else ""
        lines.append(" & ".join([method_cell, strategy or "--"] + texts[row]) + r" \\")
        previous_method = method
    if improvements is not None:
        lines.append(r"\midrule")
        lines.append(r"\multicolumn{2}{c|}{\textbf{Improvement (\%)}} & " + " & ".join(improvements) + r" \\")
    lines.append(r"\bottomrule")
    lines.append(r"\end{tabular}")
    if caption:
        lines.append(rf"\caption{{{caption}}}")
    if label:
        lines.append(rf"\label{{{label}}}")
    lines.append(r"\end{table*}")
    return "\n".join(lines) + "\n"


def save_results_table(path: str | os.PathLike, *args: Any, **kwargs: Any) -> Path:
    """Render :func:`results_table` (format from the suffix: ``.tex`` LaTeX, else markdown) and write it atomically."""
    path = Path(path)
    kwargs.setdefault("fmt", "latex" if path.suffix == ".tex" else "markdown")
    return atomic_write_text(path, results_table(*args, **kwargs))

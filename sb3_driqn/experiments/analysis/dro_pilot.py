"""The analysis of the DRO setting pilot (issue 35 item 1), written with its plan (``results/dro-study-3/PILOT.md``)
before any pilot run existed: it finds a noise setting whose groups really differ, for the third DRO study.

The pilot trains one learner (one of ``sb3_driqn.experiments.presets.DRO_PILOT_METHODS``, the one the stability
confirmation and the perception study adopt) on each candidate setting C1-C4 (``DRO_PILOT_SETTINGS``), and evaluates
each final model on the pilot's own grid (100 scenarios from ``DRO_PILOT_SUITE_SEED``, each under both conditions of
its setting; the runs store it where other studies store the held-out suite, ``result.json["heldout"]``, and their
``unit.json`` names the grid, which is checked). The held-out suite is never used.

Per candidate and run (greedy, final model, pilot grid): the SR of each group (condition) and the **gap**, the SR of
the easier group minus the SR of the harder one. Which group is the harder is decided per candidate, once, by the
mean over its runs (the lower mean SR), so a run in which the other group did worse has a negative gap. Per
candidate: the mean gap, each run's gap and the harder group's mean SR.

**Choice rule**: a candidate **passes** when its mean gap is at least 0.15, every run's gap is at least 0.10 (with
the same group harder) and the harder group's mean SR is at least 0.2 (there is something to win, and it is not
hopeless). Among the passing candidates the one with the largest mean gap is chosen; ties go to the earlier of
C1..C4. The thresholds are compared with a tolerance of 1e-9, so that an SR difference of 0.70 − 0.55 counts as
0.15. If none passes, the finding is one line, ``no candidate keeps a gap of 0.15: ...``, with the numbers.

Usage: ``python -m sb3_driqn.experiments.analysis.dro_pilot results/dro-study-3/pilot`` writes ``analysis.json`` and
``analysis.md`` there and prints the result. It refuses an incomplete pilot (a candidate without a finished run of
each seed, 2000 and 2001) with one line naming what is missing unless ``--allow-incomplete``, which marks the output
``"complete": false`` and chooses nothing. Damaged runs and runs that are not the pilot's are named, never dropped
in silence.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sb3_driqn.experiments.analysis.shared import finite_mean, write_analysis
from sb3_driqn.experiments.analysis.shared import number_or_na as _number
from sb3_driqn.experiments.presets import DRO_PILOT_METHODS, DRO_PILOT_SETTINGS, DRO_PILOT_SUITE, NoiseSetting
from sb3_driqn.experiments.sweep import RunFileError, load_results, read_unit_file

STUDY = "dro-pilot"
#: The candidates by their names in the plan, C1..C4 (the order breaks ties).
CANDIDATES: dict[str, NoiseSetting] = {f"C{index}": setting for index, setting in enumerate(DRO_PILOT_SETTINGS, start=1)}
#: The pilot's seeds (``reproduce --seeds 2 --first-seed 2000``): no earlier run used them.
SEEDS = (2000, 2001)
STRATEGY = "greedy"
MIN_MEAN_GAP = 0.15
MIN_RUN_GAP = 0.10
MIN_HARDER_SR = 0.2
#: Tolerance of the threshold comparisons (SRs are counts over 100 episodes; 0.70 - 0.55 is 0.1499999... in floats).
TOLERANCE = 1e-9


def _at_least(value: float, threshold: float) -> bool:
    return math.isfinite(value) and value >= threshold - TOLERANCE


def candidate_of(setting: NoiseSetting) -> str | None:
    """The candidate (``"C1"``..) whose setting ``setting`` is, or ``None``."""
    return next((key for key, candidate in CANDIDATES.items() if candidate == setting), None)


def validate_record(record: Any) -> None:
    """Refuse (``ValueError``, one line) a pilot run's ``result.json`` that lacks what the analysis reads: the method,
    the setting, the seed and the greedy SR of each of its setting's conditions on the grid."""
    if not isinstance(record, dict):
        raise ValueError("holds no run record")
    for key in ("method", "setting", "seed"):
        if key not in record:
            raise ValueError(f"has no {key!r}")
    try:
        setting = NoiseSetting.from_json(record["setting"])
    except (KeyError, TypeError, ValueError) as error:
        raise ValueError(f"has a 'setting' that is not a noise setting ({error})") from None
    if candidate_of(setting) is None:
        return  # not a pilot run: named as such by the analysis, nothing more to check
    by_condition = ((record.get("heldout") or {}).get(STRATEGY) or {}).get("SR_by_condition")
    if not isinstance(by_condition, dict):
        raise ValueError(f"has no grid evaluation (heldout.{STRATEGY}.SR_by_condition)")
    for condition in setting.conditions:
        value = by_condition.get(condition)
        if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 <= value <= 1.0:
            raise ValueError(f"has no SR in [0, 1] for the condition {condition!r} on the grid (found {value!r})")


def check_grid(config: dict[str, Any]) -> None:
    """Refuse (``ValueError``) a run whose ``unit.json`` does not put its final model on the pilot's grid."""
    n_scenarios, seed = DRO_PILOT_SUITE
    found = (config.get("n_heldout_scenarios"), config.get("heldout_suite_seed"))
    if found != (n_scenarios, seed):
        raise ValueError(
            f"evaluated its final model on {found[0]} scenarios from seed {found[1]}, not on the pilot's grid "
            f"({n_scenarios} scenarios from seed {seed})"
        )


def run_metrics(record: dict[str, Any], setting: NoiseSetting) -> dict[str, Any]:
    """The per-run numbers: the grid's SR per group (condition), its overall SR, and the group harder in this run."""
    grid = record["heldout"][STRATEGY]
    by_group = {condition: float(grid["SR_by_condition"][condition]) for condition in setting.conditions}
    return {
        "seed": int(record["seed"]),
        "SR_by_group": by_group,
        "SR": float(grid.get("SR", math.nan)),
        "harder_group_of_run": min(by_group, key=by_group.get),
    }


def candidate_summary(setting: NoiseSetting, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The candidate's harder group (the lower mean SR over its runs), each run's gap against it, and the rule."""
    groups = setting.conditions
    means = {group: finite_mean([run["SR_by_group"][group] for run in runs]) for group in groups}
    if runs:
        harder = min(groups, key=lambda group: means[group])  # equal means: the first; its gap is 0 and fails
        easier = max((group for group in groups if group != harder), key=lambda group: means[group])
    else:
        harder = easier = None
    for run in runs:
        run["gap"] = run["SR_by_group"][easier] - run["SR_by_group"][harder]
    gaps = [run["gap"] for run in runs]
    mean_gap = finite_mean(gaps)
    harder_mean = means[harder] if harder is not None else math.nan
    checks = {
        f"mean gap >= {MIN_MEAN_GAP:.2f}": bool(runs) and _at_least(mean_gap, MIN_MEAN_GAP),
        f"every run's gap >= {MIN_RUN_GAP:.2f}": bool(runs) and all(_at_least(gap, MIN_RUN_GAP) for gap in gaps),
        "the same group harder in every run": bool(runs) and all(run["harder_group_of_run"] == harder for run in runs),
        f"harder group's mean SR >= {MIN_HARDER_SR:.2f}": bool(runs) and _at_least(harder_mean, MIN_HARDER_SR),
    }
    return {
        "n_runs": len(runs),
        "seeds": [run["seed"] for run in runs],
        "SR_mean_by_group": means,
        "harder_group": harder,
        "easier_group": easier,
        "harder_SR_mean": harder_mean,
        "mean_gap": mean_gap,
        "run_gaps": gaps,
        "checks": checks,
        # a run with the other group harder has a gap <= 0, so every_run_gap implies same_group_harder
        "passes": all(checks.values()),
    }


def choose(candidates: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The registered choice among the candidates' summaries (in C1..C4 order): the passing one with the largest
    mean gap, the earlier on a tie; or the finding that none passes."""
    passing = [key for key, entry in candidates.items() if entry["summary"]["passes"]]
    chosen = None
    for key in passing:  # in C1..C4 order: a later candidate must beat the best so far by more than the tolerance
        if chosen is None or candidates[key]["summary"]["mean_gap"] > candidates[chosen]["summary"]["mean_gap"] + TOLERANCE:
            chosen = key
    finding = None
    if chosen is None:
        finding = f"no candidate keeps a gap of {MIN_MEAN_GAP:g}: " + "; ".join(
            _candidate_numbers(key, entry) for key, entry in candidates.items()
        )
    return {"passing": passing, "chosen": chosen, "finding": finding}


def _candidate_numbers(key: str, entry: dict[str, Any]) -> str:
    summary = entry["summary"]
    if not summary["n_runs"]:
        return f"{key} {entry['name']}: no runs"
    gaps = ", ".join(_number(gap) for gap in summary["run_gaps"])
    failed = [name for name, held in summary["checks"].items() if not held]
    return (
        f"{key} {entry['name']} mean gap {_number(summary['mean_gap'])} (runs {gaps}), harder {summary['harder_group']} "
        f"at {_number(summary['harder_SR_mean'])}" + (f", fails {', '.join(failed)}" if failed else "")
    )


def _learner_of(found: set[str], learner: str | None, where: Path) -> str:
    if learner is not None:
        if learner not in DRO_PILOT_METHODS:
            raise ValueError(f"learner={learner!r} is not one of the pilot's learners {list(DRO_PILOT_METHODS)}")
        return learner
    if not found:
        raise ValueError(f"no finished runs of the pilot's learners {list(DRO_PILOT_METHODS)} under {where}")
    if len(found) > 1:
        raise ValueError(f"{where} holds runs of several learners {sorted(found)}; the pilot runs one: name it with --learner")
    return found.pop()


def analyze(
    results_dir: Path, learner: str | None = None, seeds: Sequence[int] = SEEDS, allow_incomplete: bool = False
) -> dict[str, Any]:
    """The pilot's analysis from the finished runs of ``results_dir/runs``.

    :param results_dir: the pilot's output directory of ``sb3-driqn reproduce`` (``results/dro-study-3/pilot``)
    :param learner: the learner whose runs are analysed (default: the only one the directory holds)
    :param seeds: the seeds every candidate must have
    :param allow_incomplete: analyse with runs missing (marked ``"complete": false``; chooses nothing)
    :raises ValueError: no pilot runs, runs of several learners and no ``learner``, or (unless ``allow_incomplete``)
        a candidate without a finished run of every seed
    """
    results_dir = Path(results_dir)
    runs_dir = results_dir / "runs"
    records = load_results(runs_dir, validate=validate_record) if runs_dir.is_dir() else {}
    skipped = dict(getattr(records, "skipped", {}))
    ignored: dict[str, str] = {}
    pilot: dict[str, tuple[str, str, dict[str, Any]]] = {}  # run id -> (candidate, method, record)
    for run_id, record in sorted(records.items()):
        candidate = candidate_of(NoiseSetting.from_json(record["setting"]))
        if candidate is None or record["method"] not in DRO_PILOT_METHODS:
            ignored[run_id] = "not a pilot run (its method or setting is none of the pilot's)"
            continue
        try:
            check_grid(read_unit_file(runs_dir / run_id)["config"])
        except RunFileError as error:  # names its file
            skipped[str(runs_dir / run_id)] = str(error)
            continue
        except ValueError as error:
            skipped[str(runs_dir / run_id)] = f"{runs_dir / run_id / 'unit.json'}: {error}"
            continue
        pilot[run_id] = (candidate, record["method"], record)
    damaged = f"; skipped: {'; '.join(skipped.values())}" if skipped else ""
    try:
        learner = _learner_of({method for _, method, _ in pilot.values()}, learner, runs_dir)
    except ValueError as error:
        raise ValueError(f"{error}{damaged}") from None
    candidates: dict[str, dict[str, Any]] = {}
    missing: dict[str, list[int]] = {}
    for key, setting in CANDIDATES.items():
        runs = [
            run_metrics(record, setting)
            for candidate, method, record in pilot.values()
            if candidate == key and method == learner and int(record["seed"]) in seeds
        ]
        runs.sort(key=lambda run: run["seed"])
        for run_id, (candidate, method, record) in pilot.items():
            if candidate == key and method == learner and int(record["seed"]) not in seeds:
                ignored[run_id] = f"seed {record['seed']} is not one of the pilot's {list(seeds)}"
        absent = [seed for seed in seeds if seed not in {run["seed"] for run in runs}]
        if absent:
            missing[f"{key} {setting.name}"] = absent
        candidates[key] = {
            "name": setting.name,
            "label": setting.label,
            "setting": setting.to_json(),
            "runs": runs,
            "summary": candidate_summary(setting, runs),
        }
    for run_id, (_, method, _) in pilot.items():
        if method != learner:
            ignored[run_id] = f"a run of {method}, not of the learner analysed ({learner})"
    if missing and not allow_incomplete:
        parts = [f"{key}: seeds {absent}" for key, absent in missing.items()]
        raise ValueError(
            f"the pilot is incomplete: finished {learner} runs missing for {', '.join(parts)}{damaged}; wait for the "
            "sweep, or pass --allow-incomplete for a partial analysis that chooses nothing"
        )
    choice = choose(candidates) if not missing else {"passing": [], "chosen": None, "finding": None}
    return {
        "study": STUDY,
        "learner": learner,
        "complete": not missing,
        "missing": missing,
        "skipped": skipped,
        "ignored": ignored,
        "seeds": list(seeds),
        "grid": {"n_scenarios": DRO_PILOT_SUITE[0], "seed": DRO_PILOT_SUITE[1], "strategy": STRATEGY},
        "rule": {
            "min_mean_gap": MIN_MEAN_GAP,
            "min_run_gap": MIN_RUN_GAP,
            "min_harder_sr": MIN_HARDER_SR,
            "tolerance": TOLERANCE,
        },
        "candidates": candidates,
        "choice": choice,
    }


def markdown_tables(analysis: dict[str, Any]) -> str:
    title = "# DRO setting pilot: analysis"
    if not analysis["complete"]:
        title += f" (INCOMPLETE: runs missing {analysis['missing']})"
    grid = analysis["grid"]
    lines = [
        title,
        "",
        "Made by `python -m sb3_driqn.experiments.analysis.dro_pilot` as `results/dro-study-3/PILOT.md` says. Learner:",
        f"`{analysis['learner']}`, seeds {', '.join(map(str, analysis['seeds']))}; {grid['strategy']}, final models, "
        f"the pilot's grid ({grid['n_scenarios']} scenarios from seed {grid['seed']}, each under both conditions).",
        "Gap: SR of the easier group − SR of the harder group, the harder group decided per candidate by the mean over",
        f"its runs. Passes: mean gap ≥ {MIN_MEAN_GAP:.2f}, every run's gap ≥ {MIN_RUN_GAP:.2f} with the same group "
        f"harder, harder group's mean SR ≥ {MIN_HARDER_SR:.2f}.",
        "",
        "| candidate | setting | runs | mean SR per group | harder group | its mean SR | mean gap | run gaps | passes |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for key, entry in analysis["candidates"].items():
        summary = entry["summary"]
        means = ", ".join(f"{group} {_number(value)}" for group, value in summary["SR_mean_by_group"].items())
        failed = [name for name, held in summary["checks"].items() if not held]
        verdict = "yes" if summary["passes"] else "no" + (f" ({', '.join(failed)})" if summary["n_runs"] else "")
        lines.append(
            f"| {key} | {entry['name']}: {entry['label']} | {summary['n_runs']} | {means} | "
            f"{summary['harder_group'] or 'n/a'} | {_number(summary['harder_SR_mean'])} | {_number(summary['mean_gap'])} | "
            f"{', '.join(_number(gap) for gap in summary['run_gaps']) or 'n/a'} | {verdict} |"
        )
    lines += [
        "",
        "| candidate | seed | SR per group | overall SR | harder in this run | gap |",
        "|---|---|---|---|---|---|",
    ]
    for key, entry in analysis["candidates"].items():
        for run in entry["runs"]:
            groups = ", ".join(f"{group} {_number(value)}" for group, value in run["SR_by_group"].items())
            lines.append(
                f"| {key} | {run['seed']} | {groups} | {_number(run['SR'])} | {run['harder_group_of_run']} | "
                f"{_number(run['gap'])} |"
            )
    lines += ["", *(f"- {line}" for line in sentences(analysis))]
    return "\n".join(lines) + "\n"


def sentences(analysis: dict[str, Any]) -> list[str]:
    """The result in lines: the choice (or the finding that none passes), then what was skipped or ignored."""
    lines = []
    choice = analysis["choice"]
    if not analysis["complete"]:
        lines.append(f"PARTIAL analysis: runs missing {analysis['missing']}; nothing is chosen.")
    elif choice["chosen"] is not None:
        key = choice["chosen"]
        entry = analysis["candidates"][key]
        lines.append(
            f"Passing candidates: {', '.join(choice['passing'])}; chosen by the rule: {key} {entry['name']} "
            f"({entry['label']}), mean gap {_number(entry['summary']['mean_gap'])}, harder group "
            f"{entry['summary']['harder_group']}."
        )
    else:
        lines.append(choice["finding"])
    for reason in analysis["skipped"].values():
        lines.append(f"Skipped (damaged, or not on the pilot's grid): {reason}")
    for run_id, reason in analysis["ignored"].items():
        lines.append(f"Ignored: {run_id}: {reason}")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results_dir", type=Path, help="the pilot's results directory (results/dro-study-3/pilot)")
    parser.add_argument("--learner", choices=DRO_PILOT_METHODS, help="the learner analysed (default: the only one there)")
    parser.add_argument("--allow-incomplete", action="store_true", help="analyse with runs missing (partial, chooses nothing)")
    args = parser.parse_args(argv)
    try:
        analysis = analyze(args.results_dir, learner=args.learner, allow_incomplete=args.allow_incomplete)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    write_analysis(args.results_dir / "analysis", analysis, markdown_tables(analysis), sentences(analysis))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The pre-registered learning check of ``n_envs`` (issue 37 item 1), written with its registration
(``results/n-envs-check/PREREGISTRATION.md``) before any of its runs existed.

IQN trained on 4 environments side by side (the same gradient steps per environment step) against IQN on one, 5
seeds each at gaussian + poisson 0.6, the held-out grid. The arm is ``IQN-soft`` if the stability confirmation
adopted the soft target update (then the one-environment runs are the confirmation's), else ``IQN``; the analysis
reads it from the runs.

Per run: the greedy held-out SR (the mean over the grid) of the final model and of the best checkpoint (evaluated
on the grid here when its file is missing, with the function every report uses). **The rule**: the learning is
shown to be the same only when the Welch 95% interval of (4 environments − 1) lies within ±0.10 for the final model
**and** for the best checkpoint; otherwise it could not be shown, which is not a difference either. The training
speed (``steps_per_second`` of ``result.json``) is reported beside it, descriptive: the two arms did not run side by
side.

Usage: ``python -m sb3_driqn.experiments.analysis.n_envs_check results/n-envs-check [--one RUNS] [--four RUNS]``
writes ``analysis.json`` and ``analysis.md`` there.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from sb3_driqn.experiments.analysis.shared import number_or_na as _number
from sb3_driqn.experiments.analysis.shared import write_analysis
from sb3_driqn.experiments.presets import N_ENVS_CHECK_METHODS, STUDIES
from sb3_driqn.experiments.rundir import finished_runs
from sb3_driqn.experiments.stats import format_signed, welch_difference

STUDY = "n-envs-gp0.6"
N_SEEDS = 5
MARGIN = 0.10
N_ENVS = 4
#: Where the one-environment runs are, per arm, relative to the repository root (IQN-soft: the confirmation's).
ONE_ENV_RUNS = {"IQN-soft": Path("results/stability-confirm/runs"), "IQN": Path("results/n-envs-check/n1/runs")}


def _runs(runs_dir: Path, evaluate_best: bool) -> dict[str, list[dict[str, Any]]]:
    """Per arm of the check, the runs of the study's setting under ``runs_dir``: seed, ``n_envs``, final and best
    held-out SR, steps per second."""
    from sb3_driqn.experiments.protocol import BEST_HELDOUT_FILE, best_checkpoint_heldout, is_current_heldout_file

    setting = STUDIES[STUDY].settings[0]
    by_arm: dict[str, list[dict[str, Any]]] = {}
    for run_dir, config, result in finished_runs(Path(runs_dir), setting, N_ENVS_CHECK_METHODS):
        best = math.nan
        if (run_dir / "best_model.zip").is_file() and (evaluate_best or is_current_heldout_file(run_dir / BEST_HELDOUT_FILE)):
            best = float(best_checkpoint_heldout(run_dir, config, result)["greedy"]["SR"])
        by_arm.setdefault(result["method"], []).append(
            {
                "seed": int(result["seed"]),
                "n_envs": int(config.get("n_envs", 1)),
                "SR_final": float(result["heldout"]["greedy"]["SR"]),
                "SR_best": best,
                "steps_per_second": float(result.get("steps_per_second", math.nan)),
            }
        )
    return by_arm


def _within(comparison: dict[str, Any] | None) -> bool:
    return (
        comparison is not None
        and math.isfinite(comparison["low"])
        and math.isfinite(comparison["high"])
        and -MARGIN <= comparison["low"]
        and comparison["high"] <= MARGIN
    )


def analyze(
    results_dir: Path,
    one_env_runs: Path | None = None,
    four_env_runs: Path | None = None,
    n_seeds: int = N_SEEDS,
    evaluate_best: bool = True,
) -> dict[str, Any]:
    """The registered check: the 4-environment runs (default ``<results_dir>/n4/runs``) against the one-environment
    runs of the same arm (default :data:`ONE_ENV_RUNS` of the arm found there).

    :raises ValueError: no 4-environment runs, runs of both arms, runs with the wrong ``n_envs``, or fewer than
        ``n_seeds`` runs on either side
    """
    four_env_runs = Path(four_env_runs) if four_env_runs is not None else Path(results_dir) / "n4" / "runs"
    four = _runs(four_env_runs, evaluate_best)
    if len(four) != 1:
        raise ValueError(f"{four_env_runs} must hold the runs of one arm of {N_ENVS_CHECK_METHODS}; it holds {sorted(four)}")
    ((arm, four_runs),) = four.items()
    one_env_runs = Path(one_env_runs) if one_env_runs is not None else ONE_ENV_RUNS[arm]
    one_runs = _runs(one_env_runs, evaluate_best).get(arm, [])
    wrong = [run["seed"] for run in four_runs if run["n_envs"] != N_ENVS] + [
        run["seed"] for run in one_runs if run["n_envs"] != 1
    ]
    if wrong:
        raise ValueError(f"runs of seeds {wrong} have the wrong n_envs (4 under {four_env_runs}, 1 under {one_env_runs})")
    if len(four_runs) < n_seeds or len(one_runs) < n_seeds:
        raise ValueError(
            f"the check needs {n_seeds} runs a side: {len(four_runs)} with 4 environments, {len(one_runs)} with one; "
            "wait for the sweep"
        )
    comparisons = {}
    for metric in ("SR_final", "SR_best"):
        values = [[run[metric] for run in side] for side in (four_runs, one_runs)]
        finite = all(math.isfinite(value) for side in values for value in side)
        comparisons[metric] = welch_difference(*values) if finite else None
    speed = [float(np.mean([run["steps_per_second"] for run in side])) for side in (four_runs, one_runs)]
    return {
        "study": STUDY,
        "arm": arm,
        "one_env_runs": str(one_env_runs),
        "four_env_runs": str(four_env_runs),
        "margin": MARGIN,
        "runs": {"4": four_runs, "1": one_runs},
        "comparisons": comparisons,
        "same": _within(comparisons["SR_final"]) and _within(comparisons["SR_best"]),
        "steps_per_second_mean": {"4": speed[0], "1": speed[1]},
    }


def markdown_tables(analysis: dict[str, Any]) -> str:
    lines = [
        f"# n_envs learning check: analysis ({analysis['arm']})",
        "",
        "Made by `python -m sb3_driqn.experiments.analysis.n_envs_check` as `PREREGISTRATION.md` says. Greedy held-out",
        "SR (mean over the grid), final model and best checkpoint.",
        "",
        "| n_envs | seed | final SR | best-checkpoint SR | steps/s |",
        "|---|---|---|---|---|",
    ]
    for side in ("1", "4"):
        for run in analysis["runs"][side]:
            lines.append(
                f"| {side} | {run['seed']} | {_number(run['SR_final'])} | {_number(run['SR_best'])} | "
                f"{_number(run['steps_per_second'], 0)} |"
            )
    lines += ["", "4 environments − 1 (Welch 95% interval, permutation p over runs):", ""]
    for metric, comparison in analysis["comparisons"].items():
        if comparison is None:
            lines.append(f"- {metric}: not computed (a best checkpoint has no held-out evaluation)")
        else:
            lines.append(
                f"- {metric}: {format_signed(comparison['mean'])} [{_number(comparison['low'])}, "
                f"{_number(comparison['high'])}], p = {_number(comparison['p_value'], 3)}"
            )
    speed = analysis["steps_per_second_mean"]
    lines += [
        "",
        f"Same learning shown (both intervals within ±{analysis['margin']:g}): {'yes' if analysis['same'] else 'no'}.",
        f"Mean training speed: {_number(speed['4'], 0)} steps/s with 4 environments, {_number(speed['1'], 0)} with one"
        " (not side by side: descriptive).",
    ]
    return "\n".join(lines) + "\n"


def sentences(analysis: dict[str, Any]) -> list[str]:
    verdict = "shown to be the same" if analysis["same"] else "not shown to be the same (which is not a difference)"
    return [f"{analysis['arm']} with 4 environments against one: learning {verdict} by the registered ±0.10 rule."]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results_dir", type=Path, help="the check's results directory (results/n-envs-check)")
    parser.add_argument("--one", type=Path, help="the one-environment runs (default: by arm, see ONE_ENV_RUNS)")
    parser.add_argument("--four", type=Path, help="the 4-environment runs (default: RESULTS_DIR/n4/runs)")
    parser.add_argument("--no-evaluate", action="store_true", help="do not evaluate best checkpoints (their files must exist)")
    args = parser.parse_args(argv)
    try:
        analysis = analyze(args.results_dir, args.one, args.four, evaluate_best=not args.no_evaluate)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    write_analysis(args.results_dir / "analysis", analysis, markdown_tables(analysis), sentences(analysis))
    return 0


if __name__ == "__main__":
    sys.exit(main())

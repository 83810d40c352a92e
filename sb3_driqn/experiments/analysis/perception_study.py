"""The pre-registered analysis of the perception study (issue 34 item 3), written with its registration
(``results/perception-study/PREREGISTRATION.md``) before any of its runs existed.

The study trains IQN on the current frame (k = 1) and on the last 4 frames (k = 4), and DQN on the last 4, in two
settings: A, gaussian + poisson at 0.6 (``results/perception-study/gp0.6``) and B, the four noise types at 0.5
(``.../four0.5``). It runs on the stable settings (``IQN-soft``, ``IQN-soft-k4``, ``DQN-k4``) or on the paper's
(``IQN``, ``IQN-k4``, ``DQN-k4``), as the stability confirmation's adoption rule decides; the analysis finds which
variant a directory holds from its runs, and refuses a mix.

Per run (greedy, final model, held-out grid): the worst-condition SR (primary), the mean SR, fallen (SR < 0.3), the
sonar reliance under the same noise (``SR_drop_worst``, the smallest drop over the conditions; the drop per
condition) and the clean-vs-blanked drop (named secondary).

**Primary**, per setting: IQN k = 4 − IQN k = 1 in worst-condition SR, Welch's 95% t-interval and the two-sided
permutation test over runs, with Holm's adjustment over the two settings; the paired difference by seed as
secondary. **Reading rule**: history wins when A's interval lies entirely above 0 and B's does not lie entirely
below 0. **Goal** (setting A): every IQN k = 4 seed reaches a worst-condition SR of at least 0.85 with an
``SR_drop_worst`` of at least 0.2.

Usage: ``python -m sb3_driqn.experiments.analysis.perception_study results/perception-study`` writes
``analysis.json`` and ``analysis.md`` there; ``--trajectories PATH`` also draws the docs page's trajectory figure
(:func:`trajectory_figure`, fixed before any run: nothing in it is chosen from the outcomes). It refuses an
incomplete study (an arm with fewer than 5 finished runs in a setting) unless ``--allow-incomplete``, which marks the
output ``"complete": false`` and decides nothing.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from sb3_driqn.experiments.analysis.shared import (
    difference_text,
    finite_mean,
    welch_and_paired,
    write_analysis,
)
from sb3_driqn.experiments.analysis.shared import number_or_na as _number
from sb3_driqn.experiments.presets import PERCEPTION_STABLE_STUDY_METHODS, PERCEPTION_STUDY_METHODS, NoiseSetting
from sb3_driqn.experiments.sweep import load_results

#: The settings' subdirectories of the study's results directory, in the registration's order (A, then B).
SETTINGS = {"A": "gp0.6", "B": "four0.5"}
#: The arms of each variant: (IQN k = 1, IQN k = 4, DQN k = 4).
VARIANTS = {"stable": PERCEPTION_STABLE_STUDY_METHODS, "paper": PERCEPTION_STUDY_METHODS}
N_SEEDS = 5
FALLEN_SR = 0.3
GOAL_SR = 0.85
GOAL_DROP = 0.2
#: The trajectory figure of the docs page, fixed before any run: setting A's first seed, and scenario 3 of the
#: periodic evaluation suite (the suite the runs were evaluated on during training, never the held-out grid).
FIGURE_SEED = 1000
FIGURE_SCENARIO = 3


def run_metrics(record: dict[str, Any]) -> dict[str, Any]:
    """The registered per-run metrics from a run's ``result.json``."""
    grid = record["heldout"]["greedy"]
    noise = (record.get("heldout_sonar_noise") or {}).get("greedy") or {}
    clean = (record.get("heldout_sonar") or {}).get("greedy") or {}
    return {
        "seed": int(record["seed"]),
        "SR_worst": float(grid["SR_worst"]),
        "SR": float(grid["SR"]),
        "fallen": bool(grid["SR"] < FALLEN_SR),
        "SR_drop_worst": float(noise.get("SR_drop_worst", math.nan)),
        "SR_drop_by_condition": dict(noise.get("SR_drop_by_condition", {})),
        "SR_drop_clean_vs_blanked": float(clean.get("SR_drop", math.nan)),
    }


def arm_summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        "n_runs": len(runs),
        "seeds": [run["seed"] for run in runs],
        "SR_worst_mean": finite_mean([run["SR_worst"] for run in runs]),
        "SR_worst_min": min((run["SR_worst"] for run in runs), default=math.nan),
        "SR_mean": finite_mean([run["SR"] for run in runs]),
        "fallen": sum(run["fallen"] for run in runs),
        "SR_drop_worst_mean": finite_mean([run["SR_drop_worst"] for run in runs]),
        "SR_drop_clean_vs_blanked_mean": finite_mean([run["SR_drop_clean_vs_blanked"] for run in runs]),
    }


def holm(p_values: dict[str, float]) -> dict[str, float]:
    """Holm's step-down adjustment of the p-values (NaN stays NaN and is not counted)."""
    finite = sorted((p, key) for key, p in p_values.items() if math.isfinite(p))
    adjusted: dict[str, float] = {key: math.nan for key in p_values}
    running = 0.0
    for rank, (p, key) in enumerate(finite):
        running = max(running, min(1.0, (len(finite) - rank) * p))
        adjusted[key] = running
    return adjusted


def _variant_of(methods: set[str], where: Path) -> str:
    matching = [name for name, arms in VARIANTS.items() if methods <= set(arms)]
    if not methods:
        raise ValueError(f"no finished runs of the study's arms under {where}")
    if not matching:
        raise ValueError(
            f"{where} holds runs of {sorted(methods)}, which are not one variant's arms "
            f"({'; '.join(f'{name}: {list(arms)}' for name, arms in VARIANTS.items())})"
        )
    return matching[0]


def analyze(results_dir: Path, n_seeds: int = N_SEEDS, allow_incomplete: bool = False) -> dict[str, Any]:
    """The registered analysis of the study in ``results_dir`` (``gp0.6/runs`` and ``four0.5/runs``).

    :raises ValueError: a setting without runs, runs of both variants, or (unless ``allow_incomplete``) an arm with
        fewer than ``n_seeds`` finished runs
    """
    results_dir = Path(results_dir)
    settings: dict[str, dict[str, Any]] = {}
    variants = set()
    missing: dict[str, int] = {}
    for key, folder in SETTINGS.items():
        runs_dir = results_dir / folder / "runs"
        records = load_results(runs_dir) if runs_dir.is_dir() else {}
        by_method: dict[str, list[dict[str, Any]]] = {}
        for _, record in sorted(records.items()):
            by_method.setdefault(record.get("method"), []).append(run_metrics(record))
        variant = _variant_of(set(by_method), runs_dir)
        variants.add(variant)
        arms = VARIANTS[variant]
        for arm in arms:
            if len(by_method.get(arm, [])) < n_seeds:
                missing[f"{arm} in {folder}"] = n_seeds - len(by_method.get(arm, []))
        one, four, dqn = (by_method.get(arm, []) for arm in arms)
        settings[key] = {
            "folder": folder,
            "arms": {arm: {"summary": arm_summary(by_method.get(arm, [])), "runs": by_method.get(arm, [])} for arm in arms},
            "primary": welch_and_paired(four, one, "SR_worst"),
            "DQN_k4_vs_IQN_k4": welch_and_paired(dqn, four, "SR_worst"),
        }
    if len(variants) > 1:
        raise ValueError(f"the settings hold different variants ({sorted(variants)}); the registration runs one")
    if missing and not allow_incomplete:
        raise ValueError(
            f"the study is incomplete (runs missing: {missing}); wait for the sweeps, or pass --allow-incomplete for a "
            "partial analysis"
        )
    variant = variants.pop()
    p_values = {key: (entry["primary"] or {}).get("welch", {}).get("p_value", math.nan) for key, entry in settings.items()}
    for key, adjusted in holm(p_values).items():
        settings[key]["primary_holm_p"] = adjusted
    decision: dict[str, Any] = {}
    if not missing:
        a, b = settings["A"]["primary"]["welch"], settings["B"]["primary"]["welch"]
        four_runs = settings["A"]["arms"][VARIANTS[variant][1]]["runs"]
        decision = {
            "A_interval_above_0": bool(math.isfinite(a["low"]) and a["low"] > 0),
            "B_interval_below_0": bool(math.isfinite(b["high"]) and b["high"] < 0),
            "goal_seeds": {
                run["seed"]: bool(run["SR_worst"] >= GOAL_SR and run["SR_drop_worst"] >= GOAL_DROP) for run in four_runs
            },
        }
        decision["history_wins"] = decision["A_interval_above_0"] and not decision["B_interval_below_0"]
        decision["goal_met"] = bool(four_runs) and all(decision["goal_seeds"].values())
    return {
        "study": "perception",
        "variant": variant,
        "arms": list(VARIANTS[variant]),
        "complete": not missing,
        "missing": missing,
        "rule": {"fallen_sr": FALLEN_SR, "goal_sr": GOAL_SR, "goal_drop": GOAL_DROP},
        "settings": settings,
        "decision": decision,
    }


def markdown_tables(analysis: dict[str, Any]) -> str:
    title = f"# Perception study: analysis ({analysis['variant']} settings)"
    if not analysis["complete"]:
        title += f" (INCOMPLETE: {analysis['missing']})"
    lines = [
        title,
        "",
        "Made by `python -m sb3_driqn.experiments.analysis.perception_study` as `PREREGISTRATION.md` says. Greedy,",
        "final models, the held-out grid (100 scenarios, each under every condition of its setting).",
        "",
        "| setting | arm | runs | worst-condition SR, mean | lowest seed | mean SR | fallen | "
        "sonar drop under noise (worst) | clean − blanked |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for key, entry in analysis["settings"].items():
        for arm, arm_entry in entry["arms"].items():
            summary = arm_entry["summary"]
            lines.append(
                f"| {key} ({entry['folder']}) | {arm} | {summary['n_runs']} | {_number(summary['SR_worst_mean'])} | "
                f"{_number(summary['SR_worst_min'])} | {_number(summary['SR_mean'])} | {summary['fallen']} | "
                f"{_number(summary['SR_drop_worst_mean'])} | {_number(summary['SR_drop_clean_vs_blanked_mean'])} |"
            )
    lines += ["", "| setting | arm | seed | worst-condition SR | mean SR | fallen | sonar drop, worst | clean − blanked |"]
    lines += ["|---|---|---|---|---|---|---|---|"]
    for key, entry in analysis["settings"].items():
        for arm, arm_entry in entry["arms"].items():
            for run in arm_entry["runs"]:
                lines.append(
                    f"| {key} | {arm} | {run['seed']} | {_number(run['SR_worst'])} | {_number(run['SR'])} | "
                    f"{'yes' if run['fallen'] else 'no'} | {_number(run['SR_drop_worst'])} | "
                    f"{_number(run['SR_drop_clean_vs_blanked'])} |"
                )
    k1, k4, dqn = analysis["arms"]
    lines += ["", f"Primary, {k4} − {k1} in worst-condition SR (Holm over the two settings):", ""]
    for key, entry in analysis["settings"].items():
        lines.append(f"- {key}: {difference_text(entry['primary'])}; Holm-adjusted p = {_number(entry['primary_holm_p'], 3)}")
    lines += ["", f"{dqn} − {k4} (descriptive):", ""]
    for key, entry in analysis["settings"].items():
        lines.append(f"- {key}: {difference_text(entry['DQN_k4_vs_IQN_k4'])}")
    decision = analysis["decision"]
    if decision:
        lines += [
            "",
            f"History wins (A above 0, B not below 0): {'yes' if decision['history_wins'] else 'no'}. "
            f"Goal (every {k4} seed in A: worst-condition SR ≥ {GOAL_SR} and sonar drop under noise ≥ {GOAL_DROP}): "
            f"{'met' if decision['goal_met'] else 'not met'} "
            f"({sum(decision['goal_seeds'].values())} of {len(decision['goal_seeds'])} seeds).",
        ]
    return "\n".join(lines) + "\n"


def sentences(analysis: dict[str, Any]) -> list[str]:
    if not analysis["complete"]:
        return [f"PARTIAL analysis: runs missing {analysis['missing']}; nothing is decided."]
    decision = analysis["decision"]
    return [
        f"Variant: {analysis['variant']} settings. History wins by the registered rule: "
        f"{'yes' if decision['history_wins'] else 'no'}. Goal: {'met' if decision['goal_met'] else 'not met'}."
    ]


def trajectory_figure(
    results_dir: Path, path: Path, seed: int = FIGURE_SEED, scenario_index: int = FIGURE_SCENARIO
) -> list[Path]:
    """The docs page's trajectories: setting A's final IQN models of one seed, on the current frame and on the last
    4 frames, on one scenario of the runs' periodic evaluation suite, one panel per condition of the setting; both
    models see the same noise values at every step (one evaluation seed, the environments' common random numbers).

    :param results_dir: the study's results directory (``results/perception-study``)
    :param path: the figure's path without suffix (PNG and PDF are written)
    :param seed: the training seed whose models are drawn
    :param scenario_index: the scenario of the periodic suite
    :return: the files written
    :raises ValueError: no finished run of an IQN arm with that seed, or a scenario index outside the suite
    """
    import matplotlib.pyplot as plt

    from sb3_driqn.experiments.models import load_model
    from sb3_driqn.experiments.plots import compare_trajectories, save_figure
    from sb3_driqn.navigation.suites import evaluation_suite

    runs_dir = Path(results_dir) / SETTINGS["A"] / "runs"
    records = load_results(runs_dir) if runs_dir.is_dir() else {}
    variant = _variant_of({record.get("method") for record in records.values()}, runs_dir)
    models, run_ids = {}, {}
    for arm, frames in zip(VARIANTS[variant][:2], ("current frame", "last 4 frames")):
        found = [run_id for run_id, record in sorted(records.items()) if (record.get("method"), record["seed"]) == (arm, seed)]
        if not found:
            raise ValueError(f"no finished {arm} run of seed {seed} under {runs_dir}; the figure needs both IQN arms")
        models[f"{arm}, {frames}"] = load_model(runs_dir / found[0] / "model.zip")
        run_ids[arm] = found[0]
    config = json.loads((runs_dir / run_ids[VARIANTS[variant][0]] / "run_config.json").read_text())
    n_scenarios, suite_seed = int(config["n_eval_scenarios"]), int(config["eval_suite_seed"])
    if not 0 <= scenario_index < n_scenarios:
        raise ValueError(f"scenario_index={scenario_index} is outside the {n_scenarios}-scenario periodic suite")
    scenario = evaluation_suite(n_scenarios, seed=suite_seed)[scenario_index]
    setting = NoiseSetting.from_json(records[run_ids[VARIANTS[variant][0]]]["setting"])
    figure, axes = plt.subplots(1, len(setting.conditions), figsize=(5.5 * len(setting.conditions), 6.0), squeeze=False)
    for ax, condition, level in zip(axes[0], setting.conditions, setting.levels):
        compare_trajectories(
            models,
            scenario,
            noise={"conditions": [condition], "level": level},
            seed=suite_seed,
            ax=ax,
            title=f"{condition} noise at {level:g}",
        )
    figure.suptitle(f"Seed {seed}, scenario {scenario_index} of the periodic suite (seed {suite_seed}), greedy")
    figure.tight_layout()
    written = save_figure(figure, path)
    plt.close(figure)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results_dir", type=Path, help="the study's results directory (results/perception-study)")
    parser.add_argument("--allow-incomplete", action="store_true", help="analyse with runs missing (partial, decides nothing)")
    parser.add_argument(
        "--trajectories", type=Path, metavar="PATH", help="also draw the docs page's trajectory figure (PATH without suffix)"
    )
    args = parser.parse_args(argv)
    try:
        analysis = analyze(args.results_dir, allow_incomplete=args.allow_incomplete)
        written = trajectory_figure(args.results_dir, args.trajectories) if args.trajectories is not None else []
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    write_analysis(args.results_dir / "analysis", analysis, markdown_tables(analysis), sentences(analysis))
    for path in written:
        print(f"figure: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

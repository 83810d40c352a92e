"""Exploratory numbers of Table 2 (four noise types at 0.5), beside its registered analysis: not tests.

Written on 2026-12-20 with the sweep under way and none of its trained outcomes read; run after
``python -m sb3_driqn.experiments.analysis.table_analysis ... --table 2``. It describes the runs; the page labels what
it gives as exploratory.

- **Do the four groups differ?** Per DRIQN run, from its training log (every segment of a resumed run): each
  group's mean loss over training and over its second half (``train/group_loss_<g>``), the QP weight ``lambda_<g>``
  of each group over the same spans, and which group had the highest loss how often.
- **Late training**, as on the Table 1 pages: per trained run, over its last 10 periodic evaluations (greedy, the
  15-scenario suite), the SR's standard deviation, the share of evaluations with SR < 0.3, the mean change between
  consecutive evaluations, and the mean SR from 200,000 to 300,000 steps; means per method.
- **Best checkpoints against final models**, when ``report reevaluate`` has evaluated them: greedy held-out SR and
  worst-condition SR per seed, and the paired differences DRIQN - IQN and best - final.

Usage: ``python -m sb3_driqn.experiments.analysis.table2_exploratory results/table2-level0.5-5e5`` writes
``exploratory.json`` into the results directory and prints a summary.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from sb3_driqn.common.io import atomic_write_json, to_jsonable
from sb3_driqn.experiments.plots import read_greedy_evaluations, read_run_progress
from sb3_driqn.experiments.protocol import BEST_HELDOUT_FILE
from sb3_driqn.experiments.stats import paired_difference
from sb3_driqn.experiments.sweep import load_results

TRAINED = ("DQN", "IQN", "DRIQN")


def _finite_mean(values: np.ndarray) -> float:
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else math.nan


def group_statistics(run_dir: Path, conditions: list[str]) -> dict[str, Any]:
    """Each group's loss and QP weight over training and its second half, and how often it had the highest loss."""

    log = read_run_progress(run_dir)
    steps = log["time/total_timesteps"]
    late = steps > np.nanmax(steps) / 2
    result: dict[str, Any] = {}
    losses = []
    for index, condition in enumerate(conditions):
        loss = log.get(f"train/group_loss_{index}", np.full_like(steps, np.nan))
        weight = log.get(f"train/lambda_{index}", np.full_like(steps, np.nan))
        losses.append(loss)
        result[condition] = {
            "loss": _finite_mean(loss),
            "loss_second_half": _finite_mean(loss[late]),
            "lambda": _finite_mean(weight),
            "lambda_second_half": _finite_mean(weight[late]),
        }
    stacked = np.vstack(losses)
    logged = np.isfinite(stacked).all(axis=0)
    highest = np.argmax(stacked[:, logged], axis=0)
    for index, condition in enumerate(conditions):
        result[condition]["highest_loss_share"] = float(np.mean(highest == index)) if logged.any() else math.nan
    return result


def greedy_evaluations(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """Steps and SR of the run's periodic greedy evaluations, in order."""
    return read_greedy_evaluations(run_dir, "SR")


def late_training(run_dir: Path) -> dict[str, float]:
    steps, sr = greedy_evaluations(run_dir)
    last = sr[-10:]
    middle = sr[(steps >= 200_000) & (steps <= 300_000)]
    return {
        "sr_std_last10": float(np.std(last)),
        "share_below_0.3_last10": float(np.mean(last < 0.3)),
        "mean_change_last10": float(np.mean(np.abs(np.diff(last)))),
        "mean_sr_200k_300k": float(middle.mean()) if middle.size else math.nan,
        "max_sr": float(sr.max()),
    }


def _heldout(record: dict[str, Any], source: str) -> dict[str, float] | None:
    entry = (record.get(source) or {}).get("greedy")
    if not entry:
        return None
    return {"SR": float(entry["SR"]), "SR_worst": float(entry["SR_worst"])}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", type=Path, help="the Table 2 output directory of sb3-driqn reproduce")
    args = parser.parse_args(argv)
    runs = args.results / "runs"
    if not runs.is_dir():
        parser.error(f"{runs} is not a directory")

    records = {run_id: record for run_id, record in load_results(runs).items() if record}
    settings = {json.dumps(record["setting"], sort_keys=True) for record in records.values()}
    if len(settings) != 1:
        parser.error(f"{runs} holds {len(settings)} noise settings; this script reads a directory of one (Table 2's)")
    output: dict[str, Any] = {"groups": {}, "late_training": {}, "best_checkpoint": {}}
    best: dict[str, dict[int, dict[str, float]]] = {}
    final: dict[str, dict[int, dict[str, float]]] = {}
    for run_id, record in sorted(records.items()):
        method, seed = record["method"], int(record["seed"])
        if method not in TRAINED:
            continue
        run_dir = runs / run_id
        conditions = list(record["setting"]["conditions"])
        if method == "DRIQN":
            output["groups"][run_id] = group_statistics(run_dir, conditions)
        output["late_training"][run_id] = late_training(run_dir)
        found_final = _heldout(record, "heldout")
        if found_final:
            final.setdefault(method, {})[seed] = found_final
        best_file = run_dir / BEST_HELDOUT_FILE
        if best_file.is_file():
            summary = json.loads(best_file.read_text())["greedy"]["summary"]
            best.setdefault(method, {})[seed] = {"SR": float(summary["SR"]), "SR_worst": float(summary["SR_worst"])}
    output["late_training_means"] = {
        method: {
            key: float(np.mean([v[key] for run_id, v in output["late_training"].items() if run_id.startswith(method + "/")]))
            for key in ("sr_std_last10", "share_below_0.3_last10", "mean_change_last10", "mean_sr_200k_300k", "max_sr")
        }
        for method in TRAINED
        if any(run_id.startswith(method + "/") for run_id in output["late_training"])
    }
    conditions_seen = sorted({c for groups in output["groups"].values() for c in groups})
    output["group_means"] = {
        condition: {
            key: float(np.mean([groups[condition][key] for groups in output["groups"].values()]))
            for key in ("loss", "loss_second_half", "lambda", "lambda_second_half", "highest_loss_share")
        }
        for condition in conditions_seen
    }

    def paired(first: dict[int, dict[str, float]], second: dict[int, dict[str, float]], metric: str) -> dict | None:
        if len(set(first) & set(second)) < 2:
            return None
        return paired_difference({s: v[metric] for s, v in first.items()}, {s: v[metric] for s, v in second.items()})

    for method in TRAINED:
        if method not in best:
            continue
        output["best_checkpoint"][method] = {
            "best": {str(seed): values for seed, values in sorted(best[method].items())},
            "final": {str(seed): values for seed, values in sorted(final.get(method, {}).items())},
            "best_minus_final": {m: paired(best[method], final.get(method, {}), m) for m in ("SR", "SR_worst")},
        }
    if "DRIQN" in best and "IQN" in best:
        output["best_checkpoint"]["DRIQN_minus_IQN"] = {m: paired(best["DRIQN"], best["IQN"], m) for m in ("SR", "SR_worst")}

    atomic_write_json(args.results / "exploratory.json", to_jsonable(output))
    for condition, row in output["group_means"].items():
        print(f"{condition:>16}: " + ", ".join(f"{k} {v:.3f}" for k, v in row.items()))
    for method, row in output["late_training_means"].items():
        print(f"{method:>6} late training: " + ", ".join(f"{k} {v:.3f}" for k, v in row.items()))
    print(json.dumps(to_jsonable(output["best_checkpoint"]), indent=1)[:4000])
    print(f"written: {args.results / 'exploratory.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

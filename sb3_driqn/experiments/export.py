"""Export a sweep's best checkpoints as the package's shipped models (``sb3_driqn/models/``, read by
:mod:`sb3_driqn.pretrained`): per method the run whose best checkpoint scored highest on the evaluation suite (never
the held-out suite), which is then evaluated on the held-out suite for the manifest.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from sb3_driqn.common.io import atomic_output_path, atomic_write_json, sha256_file
from sb3_driqn.experiments.models import model_frame_stack
from sb3_driqn.experiments.presets import NoiseSetting, choose_setting, get_method
from sb3_driqn.experiments.protocol import best_checkpoint_heldout
from sb3_driqn.experiments.rundir import finished_runs
from sb3_driqn.iqn.iqn import read_model_data
from sb3_driqn.pretrained import MANIFEST_FILE, MODELS_DIR

__all__ = ["export_best_models"]


def _selection_key(best: Mapping[str, Any], seed: int) -> tuple:
    """Order of best checkpoints: higher SR, then lower CR, then higher FCR; the lower seed wins a tie."""
    summary = best["summary"]

    def number(metric: str, default: float) -> float:
        value = summary.get(metric)
        return default if value is None else float(value)

    return (number("SR", 0.0), -number("CR", 1.0), number("FCR", -1e300), -seed)


def export_best_models(
    runs_dir: str | os.PathLike,
    output_dir: str | os.PathLike = MODELS_DIR,
    *,
    methods: Sequence[str] = ("DQN", "IQN", "DRIQN"),
    command: str = "",
    heldout: bool = True,
    n_envs: int = 5,
    level: float | None = None,
) -> dict[str, dict[str, Any]]:
    """Copy, per method, the best checkpoint of a sweep into ``output_dir`` and write its manifest.

    Among the finished runs of ``method`` under ``runs_dir`` of one noise setting (the methods' only one, or the one
    at ``level``), the run whose ``best_model.json`` scores highest on the evaluation suite is chosen
    (:func:`_selection_key`); its ``best_model.zip`` is copied as ``<algo>_<setting>.zip`` and evaluated on the
    run's held-out suite (each strategy), so the manifest has a score the selection never saw
    (:func:`~sb3_driqn.experiments.protocol.best_checkpoint_heldout`: the run's ``best_heldout_evaluation.json``,
    made when missing).

    :param runs_dir: ``<reproduce output>/runs``
    :param output_dir: the models folder (default: the package's)
    :param methods: the methods to export
    :param command: the sweep command, stored in the manifest
    :param heldout: add the checkpoint's scores on the run's held-out suite (when the run has one)
    :param n_envs: environments stepped side by side in the evaluation
    :param level: the noise level whose runs are exported, for a directory with runs at several levels (the
        stability confirmation's 0.6 and 0.4); ``None`` when the methods' runs have one noise setting
    :return: the manifest entries written
    :raises ValueError: several noise settings and no ``level``, or a method without a finished run there
    """
    runs_dir, output_dir = Path(runs_dir), Path(output_dir)
    finished = [run for run in finished_runs(runs_dir) if run[2]["method"] in methods]
    if not finished:
        raise ValueError(f"no finished run of {', '.join(methods)} under {runs_dir}; run the sweep first")
    chosen = choose_setting((NoiseSetting.from_json(result["setting"]) for _, _, result in finished), runs_dir, level)
    entries: dict[str, dict[str, Any]] = {}
    for method in methods:
        candidates = []
        for run_dir, config, result in finished:
            if result["method"] != method or not (run_dir / "best_model.json").is_file():
                continue
            if NoiseSetting.from_json(result["setting"]) != chosen:
                continue
            best = json.loads((run_dir / "best_model.json").read_text())
            candidates.append((_selection_key(best, int(result["seed"])), run_dir, config, result, best))
        if not candidates:
            raise ValueError(
                f"no finished {method} run of {chosen.name} with a best_model.json under {runs_dir}; run the sweep first"
            )
        _, run_dir, config, result, best = max(candidates, key=lambda candidate: candidate[0])
        algo = get_method(method).algo
        run_config = json.loads((run_dir / "run_config.json").read_text())
        name = f"{algo}_{'+'.join(result['setting']['conditions'])}-{result['setting']['level']:g}".replace("+", "_")
        output_dir.mkdir(parents=True, exist_ok=True)
        with atomic_output_path(output_dir / f"{name}.zip") as temporary:
            shutil.copyfile(run_dir / "best_model.zip", temporary)
        entry: dict[str, Any] = {
            "file": f"{name}.zip",
            "sha256": sha256_file(output_dir / f"{name}.zip"),
            "algo": algo,
            "method": method,
            "env_id": result["env_id"],
            "env_kwargs": result["env_kwargs"],
            "seed": int(result["seed"]),
            "total_timesteps": int(result["total_timesteps"]),
            "checkpoint_timesteps": int(best["timesteps"]),
            # the observation history it needs (its model.zip records it too): the evaluations rebuild it
            "frame_stack": model_frame_stack(read_model_data(run_dir / "best_model.zip")),
            "selected_by": (
                f"highest {best['metric']} ({best['strategy']}) among the best checkpoints of {len(candidates)} seed(s) "
                f"on the {config['n_eval_scenarios']}-scenario evaluation suite (seed {config['eval_suite_seed']})"
            ),
            "suite": {
                "seed": int(config["eval_suite_seed"]),
                "n_scenarios": int(config["n_eval_scenarios"]),
                "strategy": best["strategy"],
                "summary": best["summary"],
            },
            "hyperparams": run_config.get("hyperparams", {}),
            "command": command,
            "source_run": str(run_dir.relative_to(runs_dir)),
        }
        if heldout and int(config.get("n_heldout_scenarios", 0)) > 0:
            entry["heldout"] = {
                "seed": int(config["heldout_suite_seed"]),
                "n_scenarios": int(config["n_heldout_scenarios"]),
                "summaries": best_checkpoint_heldout(run_dir, config, result, n_envs),
            }
        entries[algo] = entry
    atomic_write_json(
        output_dir / MANIFEST_FILE,
        {
            "description": "Best checkpoints of a sb3-driqn reproduction sweep; see docs/results.md",
            "models": entries,
        },
    )
    return entries
